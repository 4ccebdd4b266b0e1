"""A reader for Point Cloud Data files (PCL's PCD, version 0.7), ``DATA ascii`` and ``DATA binary``.

The header is text, one ``KEY values`` line each: VERSION, FIELDS, SIZE, TYPE (F float, I signed,
U unsigned), COUNT, WIDTH, HEIGHT, VIEWPOINT, POINTS, DATA. Binary data is little-endian,
point-interleaved (row-major, one record per point). ``binary_compressed`` (LZF) is refused with an
InputError that says so. Points are returned in the file's sensor frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusion.core.errors import InputError

_TYPES = {("F", 4): "<f4", ("F", 8): "<f8", ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
          ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8"}
_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


@dataclass(frozen=True)
class PointCloud:
    """A PCD file's points: ``fields`` maps each field name to an (N,) or (N, COUNT) array."""

    fields: dict[str, np.ndarray]
    viewpoint: tuple[float, ...]

    def __len__(self) -> int:
        return len(next(iter(self.fields.values()))) if self.fields else 0

    def xyz(self) -> np.ndarray:
        """(N, 3) float64 x, y, z (sensor frame, m); rows with a non-finite coordinate removed."""
        pts = np.stack([self.fields[k].astype(np.float64) for k in ("x", "y", "z")], axis=1)
        return pts[np.all(np.isfinite(pts), axis=1)]


def read_pcd(path: str | Path) -> PointCloud:
    """Read a PCD v0.7 file (ascii or binary). InputError names the file, the header line and the
    key when the header is malformed or the data is shorter than the header says."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "PCD file not found")
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    line_no = 0
    while "DATA" not in header:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise InputError(path, "header ends before its DATA line; expected a PCD v0.7 header", line=line_no + 1)
        line_no += 1
        text = raw[pos:end].decode("ascii", errors="replace").strip()
        pos = end + 1
        if not text or text.startswith("#"):
            continue
        key, *vals = text.split()
        if key not in _KEYS:
            raise InputError(path, f"unknown header key {key!r}; expected one of {', '.join(_KEYS)}",
                             line=line_no, field=key)
        header[key] = vals
    names = header.get("FIELDS", [])
    if not names:
        raise InputError(path, "no FIELDS in the header", field="FIELDS")
    sizes = _ints(path, header, "SIZE", len(names))
    types = header.get("TYPE", [])
    if len(types) != len(names):
        raise InputError(path, f"{len(types)} TYPE entries for {len(names)} fields", field="TYPE")
    counts = _ints(path, header, "COUNT", len(names)) if "COUNT" in header else [1] * len(names)
    width = _ints(path, header, "WIDTH", 1)[0]
    height = _ints(path, header, "HEIGHT", 1)[0] if "HEIGHT" in header else 1
    n = _ints(path, header, "POINTS", 1)[0] if "POINTS" in header else width * height
    if n != width * height:
        raise InputError(path, f"POINTS {n} differs from WIDTH*HEIGHT = {width * height}", field="POINTS")
    vp = tuple(float(v) for v in header.get("VIEWPOINT", ["0", "0", "0", "1", "0", "0", "0"]))
    dtype_fields = []
    names = [f"_pad{k}" if name == "_" else name for k, name in enumerate(names)]
    for name, size, typ, cnt in zip(names, sizes, types, counts, strict=True):
        code = _TYPES.get((typ.upper(), size))
        if code is None:
            raise InputError(path, f"field {name!r}: TYPE {typ} with SIZE {size} is not a PCD type", field="TYPE")
        dtype_fields.append((name, code, (cnt,)) if cnt > 1 else (name, code))
    dtype = np.dtype(dtype_fields)
    mode = header["DATA"][0].lower() if header["DATA"] else ""
    if mode == "binary":
        need = n * dtype.itemsize
        if len(raw) - pos < need:
            raise InputError(path, f"binary data has {len(raw) - pos} bytes; the header needs {need} "
                             f"({n} points x {dtype.itemsize} bytes)", field="DATA")
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
    elif mode == "ascii":
        rec = _read_ascii(path, raw[pos:], dtype, n, line_no)
    else:
        raise InputError(path, f"DATA {mode!r} is not supported; expected ascii or binary", field="DATA")
    fields = {name: np.array(rec[name]) for name in names if not name.startswith("_pad")}
    return PointCloud(fields, vp)


def _ints(path: Path, header: dict[str, list[str]], key: str, n: int) -> list[int]:
    vals = header.get(key)
    if vals is None or len(vals) != n:
        raise InputError(path, f"expected {n} integer(s), got {vals}", field=key)
    try:
        return [int(v) for v in vals]
    except ValueError:
        raise InputError(path, f"expected integers, got {vals}", field=key) from None


def _read_ascii(path: Path, body: bytes, dtype: np.dtype, n: int, header_lines: int) -> np.ndarray:
    rec = np.zeros(n, dtype=dtype)
    flat_width = sum(int(np.prod(dtype[k].shape)) if dtype[k].shape else 1 for k in dtype.names or ())
    rows = [ln for ln in body.decode("ascii", errors="replace").splitlines() if ln.strip()]
    if len(rows) < n:
        raise InputError(path, f"{len(rows)} data rows; the header says POINTS {n}", field="DATA")
    try:
        table = np.array([r.split() for r in rows[:n]], dtype=np.float64)
    except ValueError:
        bad = next(k for k, r in enumerate(rows[:n]) if len(r.split()) != flat_width or not _numeric(r))
        raise InputError(path, f"expected {flat_width} numbers per row", line=header_lines + 1 + bad) from None
    if table.shape[1] != flat_width:
        raise InputError(path, f"rows have {table.shape[1]} values; the header says {flat_width}",
                         line=header_lines + 1)
    col = 0
    for name in dtype.names or ():
        w = int(np.prod(dtype[name].shape)) if dtype[name].shape else 1
        rec[name] = table[:, col:col + w].reshape(rec[name].shape)
        col += w
    return rec


def _numeric(row: str) -> bool:
    try:
        [float(v) for v in row.split()]
    except ValueError:
        return False
    return True
