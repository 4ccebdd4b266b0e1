"""Sequence folders, version 1 (docs/sequence-format.md): the loader and the writer.

``load_sequence(path)`` validates everything that can be validated without decoding every image
and raises :class:`~fusion.core.errors.InputError` naming the file, line/column and expectation.
Images and LiDAR scans are read lazily, one at a time (``seq.read_image(i)``), so memory stays flat.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.config import GpsConfig
from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.core.messages import pydantic_message, show
from fusion.core.raster import Orthophoto
from fusion.core.types import GpsFix
from fusion.core.yamlload import load_yaml, yaml_problem
from fusion.io.aerial import find_aerial, read_orthophoto, write_orthophoto
from fusion.io.csvtable import CsvTable, atomic_write_bytes, atomic_write_text, read_csv, write_csv
from fusion.io.outdir import staged_folder
from fusion.io.validate import (
    MAX_IMAGE_PX,
    Integer,
    Number,
    check_finite,
    check_intrinsics,
    check_mount,
    check_range,
    check_rigid_transform,
    time_unit,
)

FORMAT = "skyfix-sequence/1"


# ---------------------------------------------------------------------------------------------
# sequence.yaml
# ---------------------------------------------------------------------------------------------
#: what a sequence without an orthophoto is told
NO_ORTHOPHOTO = "no orthophoto: expected aerial.tif, aerial.vrt, a folder aerial/ of GeoTIFF tiles, or aerial.png + aerial.json"

class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _CameraYaml(_Strict):
    width: Integer
    height: Integer
    fx: Number | None = None
    fy: Number | None = None
    cx: Number | None = None
    cy: Number | None = None
    hfov_deg: Number | None = None
    distortion: list[Number] | None = None
    height_m: Number
    pitch_deg: Number | None = None
    roll_deg: Number | None = None

    @model_validator(mode="after")
    def _check(self) -> _CameraYaml:
        pin = [self.fx, self.fy, self.cx, self.cy]
        if self.hfov_deg is None and any(v is None for v in pin):
            raise ValueError("give either fx, fy, cx, cy or hfov_deg")
        if self.hfov_deg is not None and any(v is not None for v in pin):
            raise ValueError("give either fx, fy, cx, cy or hfov_deg, not both")
        if self.distortion is not None and len(self.distortion) not in (4, 5):
            raise ValueError(f"distortion needs 4 or 5 numbers (k1 k2 p1 p2 [k3]), got {len(self.distortion)}")
        return self


def _check_camera(path: Path, c: _CameraYaml, lever_arm_m: list[float]) -> None:
    """The ranges of sequence.yaml's camera values (types and finiteness are the model's)."""
    if c.hfov_deg is not None:
        for key, n in (("width", c.width), ("height", c.height)):
            check_range(path, "camera." + key, n, 0, MAX_IMAGE_PX, "pixels", open_lo=True)
        check_range(path, "camera.hfov_deg", c.hfov_deg, 0.5, 179.0, "degrees of horizontal field of view")
    else:  # the image size is checked with the intrinsics
        check_intrinsics(path, c.width, c.height, float(c.fx), float(c.fy), float(c.cx),  # type: ignore[arg-type]
                         float(c.cy))  # type: ignore[arg-type]
    check_finite(path, "camera.distortion", c.distortion or [])
    check_mount(path, c.height_m, c.pitch_deg, c.roll_deg, lever_arm_m)


class _GpsYaml(_Strict):
    lever_arm_m: list[Number] = [0.0, 0.0, 0.0]

    @model_validator(mode="after")
    def _check(self) -> _GpsYaml:
        if len(self.lever_arm_m) != 3:
            raise ValueError("lever_arm_m needs 3 numbers (x forward, y left, z up)")
        return self


class _LidarYaml(_Strict):
    format: str = "kitti-bin"
    T_body_from_lidar: list[Number] | list[list[Number]] | None = None

    @model_validator(mode="after")
    def _check(self) -> _LidarYaml:
        if self.format != "kitti-bin":
            raise ValueError(f"lidar.format must be 'kitti-bin', got {self.format!r}")
        if self.T_body_from_lidar is not None and np.asarray(self.T_body_from_lidar, dtype=float).size != 16:
            raise ValueError("T_body_from_lidar needs 16 numbers (4x4 row-major)")
        return self


class _SequenceYaml(_Strict):
    format: str
    name: str = ""
    crs: str | None = None
    camera: _CameraYaml
    gps: _GpsYaml | None = None
    lidar: _LidarYaml | None = None


@dataclass(frozen=True)
class LidarMeta:
    """LiDAR scans: KITTI ``.bin`` (float32 x, y, z, intensity), ``T_body_from_lidar`` 4x4."""

    format: str = "kitti-bin"
    T_body_from_lidar: np.ndarray = field(default_factory=lambda: np.eye(4))


@dataclass(frozen=True)
class SequenceMeta:
    """What sequence.yaml says. ``crs`` is None when the folder leaves it to the first GPS fix."""

    name: str
    camera: CameraMount
    crs: str | None = None
    lidar: LidarMeta | None = None
    format: str = FORMAT


def parse_sequence_yaml(path: Path) -> SequenceMeta:
    if not path.exists():
        raise InputError(path, "file not found (every sequence needs sequence.yaml)")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        why = e.strerror if isinstance(e, OSError) else f"not UTF-8 text, byte {e.start}"
        raise InputError(path, f"cannot read ({why})") from None
    try:
        data = load_yaml(text)
    except yaml.YAMLError as e:
        problem, line = yaml_problem(e)
        raise InputError(path, f"not valid YAML ({problem})", line=line) from None
    if not isinstance(data, dict):
        raise InputError(path, "expected a mapping with 'format' and 'camera'")
    fmt = data.get("format")
    if fmt is None:
        raise InputError(path, f"missing key; expected format: {FORMAT}", field="format")
    if fmt != FORMAT:
        raise InputError(path, f"unsupported format {fmt!r}; this skyfix reads {FORMAT!r}", field="format")
    try:
        y = _SequenceYaml.model_validate(data)
    except ValidationError as e:
        raise InputError(path, pydantic_message(e)) from None
    c = y.camera
    _check_camera(path, c, list(y.gps.lever_arm_m) if y.gps else [0.0, 0.0, 0.0])
    dist = tuple((list(c.distortion or []) + [0.0] * 5)[:5])
    if c.hfov_deg is not None:
        intr = Intrinsics.from_hfov(c.width, c.height, c.hfov_deg, dist)
    else:
        intr = Intrinsics(c.width, c.height, float(c.fx), float(c.fy), float(c.cx), float(c.cy),  # type: ignore[arg-type]
                          dist)  # type: ignore[arg-type]
    lever = tuple(y.gps.lever_arm_m) if y.gps else (0.0, 0.0, 0.0)
    mount = CameraMount(intr, c.height_m, c.pitch_deg, c.roll_deg, lever)  # type: ignore[arg-type]
    lidar = None
    if y.lidar is not None:
        T = np.eye(4) if y.lidar.T_body_from_lidar is None else np.asarray(y.lidar.T_body_from_lidar,
                                                                             dtype=np.float64).reshape(4, 4)
        check_rigid_transform(path, "lidar.T_body_from_lidar", T)
        lidar = LidarMeta(y.lidar.format, T)
    if y.crs is not None:
        try:
            WorkingFrame(y.crs)
        except ValueError as e:
            raise InputError(path, str(e), field="crs") from None
    return SequenceMeta(y.name, mount, y.crs, lidar, fmt)


def sequence_yaml_text(meta: SequenceMeta) -> str:
    intr = meta.camera.intrinsics
    cam: dict[str, Any] = {"width": intr.width, "height": intr.height, "fx": intr.fx, "fy": intr.fy,
                           "cx": intr.cx, "cy": intr.cy, "distortion": [float(d) for d in intr.distortion],
                           "height_m": meta.camera.height_m, "pitch_deg": meta.camera.pitch_deg,
                           "roll_deg": meta.camera.roll_deg}
    out: dict[str, Any] = {"format": FORMAT, "name": meta.name}
    if meta.crs:
        out["crs"] = meta.crs
    out["camera"] = cam
    out["gps"] = {"lever_arm_m": [float(v) for v in meta.camera.lever_arm_m]}
    if meta.lidar is not None:
        out["lidar"] = {"format": meta.lidar.format,
                        "T_body_from_lidar": [float(v) for v in np.asarray(meta.lidar.T_body_from_lidar).ravel()]}
    return yaml.safe_dump(out, sort_keys=False)


# ---------------------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------------------
@dataclass
class Frames:
    """frames.csv: ids, times (s), image paths and optional LiDAR paths (relative to the folder)."""

    frame: np.ndarray
    t: np.ndarray
    image: list[str]
    lidar: list[str] | None = None

    def __len__(self) -> int:
        return len(self.frame)


@dataclass
class GpsTrack:
    """gps.csv in WGS84 and, after loading, in the working CRS (``x``, ``y`` metres)."""

    t: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray | None = None
    sigma_h_m: np.ndarray | None = None
    x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.t)

    def fixes(self, cfg: GpsConfig | None = None) -> list[GpsFix]:
        """The track as :class:`GpsFix` records with the sigma the back end should use."""
        cfg = cfg or GpsConfig()
        out = []
        for k in range(len(self.t)):
            rep = float("nan") if self.sigma_h_m is None else float(self.sigma_h_m[k])
            sig = rep if (cfg.use_reported_sigma and np.isfinite(rep) and rep > 0) else cfg.sigma_m
            sig = float(np.clip(sig, cfg.min_sigma_m, cfg.max_sigma_m))
            out.append(GpsFix(float(self.t[k]), float(self.x[k]), float(self.y[k]), sig, rep))
        return out


@dataclass
class Reference:
    """Ground truth positions in the working CRS (evaluation only); ``crs`` names it where known."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    crs: str | None = None


def _check_times(table: CsvTable, t: np.ndarray, *, strict: bool = True) -> None:
    for k, v in enumerate(t):
        unit = time_unit(v)
        if unit is not None:
            raise InputError(table.path, f"time {show(v)} looks like {unit}; expected seconds",
                             line=table.lines[k], field="t")
    d = np.diff(t)
    bad = np.nonzero(d <= 0 if strict else d < 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        what = "duplicated" if d[k - 1] == 0 else "out of order"
        raise InputError(table.path, f"time {show(t[k])} is {what} (previous row has {show(t[k - 1])}); "
                         "expected strictly increasing times", line=table.lines[k], field="t")


def read_frames_csv(path: Path) -> Frames:
    table = read_csv(path, required=("frame", "t"))
    fid = table.ints("frame")
    t = table.floats("t")
    _check_times(table, t)
    d = np.diff(fid)
    if np.any(d <= 0):
        k = int(np.nonzero(d <= 0)[0][0]) + 1
        raise InputError(path, f"frame id {fid[k]} is not greater than the previous {fid[k - 1]}; expected "
                         "unique increasing ids", line=table.lines[k], field="frame")
    if table.has("image"):
        images = table.strings("image")
        images = [s if s else f"images/{f:06d}.png" for s, f in zip(images, fid, strict=True)]
    else:
        images = [f"images/{f:06d}.png" for f in fid]
    lidar = table.strings("lidar") if table.has("lidar") else None
    return Frames(fid, t, images, lidar)


def _lat_lon(table: CsvTable) -> tuple[np.ndarray, np.ndarray]:
    """The ``lat`` and ``lon`` columns in WGS84 degrees, range-checked (pyproj fails on the rest)."""
    lat, lon = table.floats("lat"), table.floats("lon")
    for name, v, lim in (("lat", lat, 90.0), ("lon", lon, 180.0)):
        bad = np.nonzero(np.abs(v) > lim)[0]
        if len(bad):
            k = int(bad[0])
            raise InputError(table.path, f"{show(v[k])} is not a WGS84 {'latitude' if name == 'lat' else 'longitude'} "
                             f"in degrees (|{name}| <= {lim:g})", line=table.lines[k], field=name)
    return lat, lon


def read_gps_csv(path: Path) -> GpsTrack:
    table = read_csv(path, required=("t", "lat", "lon"))
    t = table.floats("t")
    _check_times(table, t)
    lat, lon = _lat_lon(table)
    alt = table.floats("alt", optional_empty=True) if table.has("alt") else None
    sig = table.floats("sigma_h", optional_empty=True) if table.has("sigma_h") else None
    if sig is not None:
        bad = np.nonzero(sig <= 0)[0]
        if len(bad):
            k = int(bad[0])
            raise InputError(path, f"expected a positive accuracy in metres, got {show(sig[k])}",
                             line=table.lines[k], field="sigma_h")
    return GpsTrack(t, lat, lon, alt, sig)


def read_reference_csv(path: Path, working: WorkingFrame | None = None) -> Reference:
    """reference.csv: ``t,easting,northing`` (metres in the working CRS) or ``t,lat,lon`` (WGS84,
    converted once into ``working``; without one, into the UTM zone of the first row, named in
    ``Reference.crs``). The one parser of this file: evaluation reads it through here too."""
    table = read_csv(path, required=("t",))
    t = table.floats("t")
    _check_times(table, t)
    crs = None if working is None else working.name
    if table.has("easting") and table.has("northing"):
        return Reference(t, table.floats("easting"), table.floats("northing"), crs)
    if table.has("lat") and table.has("lon"):
        lat, lon = _lat_lon(table)
        if working is None:
            working = WorkingFrame.utm_for(float(lon[0]), float(lat[0]))
        x, y = working.to_xy(lon, lat)
        return Reference(t, x, y, working.name)
    raise InputError(path, f"expected columns t,lat,lon or t,easting,northing; the header has "
                     f"{', '.join(table.header)}", line=1)


# ---------------------------------------------------------------------------------------------
# the sequence
# ---------------------------------------------------------------------------------------------
@dataclass
class Sequence:
    """A loaded sequence folder. Positions are in ``working`` (metres)."""

    root: Path
    meta: SequenceMeta
    frames: Frames
    gps: GpsTrack
    working: WorkingFrame
    reference: Reference | None = None
    aerial_path: Path | None = None

    @property
    def camera(self) -> CameraMount:
        return self.meta.camera

    def __len__(self) -> int:
        return len(self.frames)

    def image_path(self, i: int) -> Path:
        return self.root / self.frames.image[i]

    def read_image(self, i: int) -> np.ndarray:
        """Frame ``i`` (row index) as HxWx3 uint8 BGR; InputError naming the file when unreadable
        or of another size than sequence.yaml says."""
        p = self.image_path(i)
        raw = _read_bytes(p, f"image of frame {int(self.frames.frame[i])}")
        img = cv2.imdecode(raw, cv2.IMREAD_COLOR) if raw.size else None
        if img is None:
            raise InputError(p, f"image of frame {int(self.frames.frame[i])} is not a readable PNG/JPEG"
                             + (" (zero bytes)" if raw.size == 0 else ""))
        intr = self.camera.intrinsics
        if img.shape[1] != intr.width or img.shape[0] != intr.height:
            raise InputError(p, f"image is {img.shape[1]}x{img.shape[0]}; sequence.yaml says "
                             f"{intr.width}x{intr.height}")
        return img

    def lidar_path(self, i: int) -> Path | None:
        if self.frames.lidar is None or not self.frames.lidar[i]:
            return None
        return self.root / self.frames.lidar[i]

    def read_lidar(self, i: int) -> np.ndarray | None:
        """Frame ``i``'s scan as (N, 4) float32 x, y, z, intensity in the LiDAR frame, or None."""
        p = self.lidar_path(i)
        return None if p is None else read_kitti_bin(p)

    def read_aerial(self) -> Orthophoto:
        """The orthophoto in the working CRS (reprojected once if the file uses another CRS)."""
        if self.aerial_path is None:
            raise InputError(self.root, NO_ORTHOPHOTO)
        ortho = read_orthophoto(self.aerial_path)
        if not self.working.same_as(ortho.georef.crs):
            from fusion.io.reproject import reproject_orthophoto

            ortho = reproject_orthophoto(ortho, self.working)
        return ortho


def read_kitti_bin(path: Path) -> np.ndarray:
    """A KITTI Velodyne scan: float32 x, y, z, intensity; InputError when the length is not 16*N."""
    path = Path(path)
    raw = _read_bytes(path, "LiDAR scan")
    if raw.size % 16 != 0:
        raise InputError(path, f"{raw.size} bytes is not a multiple of 16; expected float32 x, y, z, intensity "
                         "per point")
    return raw.view(np.float32).reshape(-1, 4)


def _read_bytes(path: Path, what: str) -> np.ndarray:
    """A file's bytes as uint8; InputError naming it when missing, a folder or unreadable."""
    if not path.exists():
        raise InputError(path, f"{what} not found")
    if path.is_dir():
        raise InputError(path, f"{what} is a folder; expected a file")
    try:
        return np.fromfile(path, dtype=np.uint8)
    except OSError as e:
        raise InputError(path, f"{what}: cannot read ({e.strerror})") from None


def load_sequence(path: str | Path, *, require_gps: bool = True) -> Sequence:
    """Load and validate a v1 sequence folder."""
    root = Path(path)
    if not root.is_dir():
        raise InputError(root, "not a folder; expected a sequence folder with sequence.yaml")
    meta = parse_sequence_yaml(root / "sequence.yaml")
    frames = read_frames_csv(root / "frames.csv")
    gps_path = root / "gps.csv"
    if gps_path.exists():
        gps = read_gps_csv(gps_path)
    elif require_gps:
        raise InputError(gps_path, "file not found (every sequence needs its GNSS track)")
    else:
        gps = GpsTrack(np.zeros(0), np.zeros(0), np.zeros(0))
    if meta.crs:
        working = WorkingFrame(meta.crs)
    elif len(gps):
        working = WorkingFrame.utm_for(float(gps.lon_deg[0]), float(gps.lat_deg[0]))
    else:
        raise InputError(root / "sequence.yaml", "no 'crs' and no GPS fix to take the UTM zone from", field="crs")
    if len(gps):
        gps.x, gps.y = working.to_xy(gps.lon_deg, gps.lat_deg)
        _check_clock_overlap(root, frames, gps)
    if meta.lidar is None and frames.lidar is not None and any(frames.lidar):
        meta = SequenceMeta(meta.name, meta.camera, meta.crs, LidarMeta(), meta.format)
    ref_path = root / "reference.csv"
    reference = read_reference_csv(ref_path, working) if ref_path.exists() else None
    return Sequence(root, meta, frames, gps, working, reference, find_aerial(root))


def _check_clock_overlap(root: Path, frames: Frames, gps: GpsTrack) -> None:
    f0, f1 = float(frames.t[0]), float(frames.t[-1])
    g0, g1 = float(gps.t[0]), float(gps.t[-1])
    span = max(f1 - f0, g1 - g0, 1.0)
    if g1 < f0 - span or g0 > f1 + span:
        raise InputError(root / "gps.csv", f"GPS times [{g0:.3f}, {g1:.3f}] s do not overlap the frames' "
                         f"[{f0:.3f}, {f1:.3f}] s; expected the same clock (seconds)", field="t")


# ---------------------------------------------------------------------------------------------
# the writer
# ---------------------------------------------------------------------------------------------
def write_sequence_yaml(root: Path, meta: SequenceMeta) -> None:
    atomic_write_text(Path(root) / "sequence.yaml", sequence_yaml_text(meta))


def write_frames_csv(root: Path, frames: Frames) -> None:
    header = ["frame", "t", "image"] + (["lidar"] if frames.lidar is not None else [])
    rows = []
    for k in range(len(frames)):
        r: list[object] = [int(frames.frame[k]), float(frames.t[k]), frames.image[k]]
        if frames.lidar is not None:
            r.append(frames.lidar[k])
        rows.append(r)
    write_csv(Path(root) / "frames.csv", header, rows)


def write_gps_csv(root: Path, gps: GpsTrack) -> None:
    header = ["t", "lat", "lon"] + (["alt"] if gps.alt_m is not None else []) + (
        ["sigma_h"] if gps.sigma_h_m is not None else [])
    rows = []
    for k in range(len(gps)):
        r: list[object] = [float(gps.t[k]), float(gps.lat_deg[k]), float(gps.lon_deg[k])]
        if gps.alt_m is not None:
            r.append(float(gps.alt_m[k]))
        if gps.sigma_h_m is not None:
            r.append(float(gps.sigma_h_m[k]))
        rows.append(r)
    write_csv(Path(root) / "gps.csv", header, rows)


def write_reference_csv(root: Path, ref: Reference) -> None:
    write_csv(Path(root) / "reference.csv", ["t", "easting", "northing"],
              [[float(t), float(x), float(y)] for t, x, y in zip(ref.t, ref.x, ref.y, strict=True)])


def write_image(root: Path, rel: str, img: np.ndarray, *, jpeg_quality: int = 92) -> None:
    p = Path(root) / rel
    ext = p.suffix.lower()
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if ext in (".jpg", ".jpeg") else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode(ext, img, params)
    if not ok:
        raise OSError(f"{p}: cannot encode image")
    atomic_write_bytes(p, buf.tobytes())


def write_kitti_bin(root: Path, rel: str, points_xyzi: np.ndarray) -> None:
    pts = np.ascontiguousarray(points_xyzi, dtype=np.float32)
    if pts.ndim != 2 or pts.shape[1] != 4:
        raise ValueError(f"expected (N, 4) x, y, z, intensity, got {pts.shape}")
    atomic_write_bytes(Path(root) / rel, pts.tobytes())


def write_aerial(root: Path, ortho: Orthophoto, fmt: str = "tif") -> Path:
    """``fmt``: 'tif' (GeoTIFF) or 'png'/'jpg' (+ aerial.json)."""
    p = Path(root) / f"aerial.{fmt}"
    write_orthophoto(p, ortho)
    return p


def write_sequence(root: Path, meta: SequenceMeta, frames: Frames, gps: GpsTrack, *,
                   images: dict[str, np.ndarray] | None = None, aerial: Orthophoto | None = None,
                   aerial_format: str = "tif", reference: Reference | None = None,
                   lidar: dict[str, np.ndarray] | None = None, force: bool = False) -> None:
    """Write a whole sequence folder atomically (small sequences; the simulator streams instead);
    ``force`` replaces a previous skyfix output there (:func:`fusion.io.outdir.staged_folder`)."""
    with staged_folder(Path(root), force=force, command="write_sequence") as tmp:
        write_sequence_yaml(tmp, meta)
        write_frames_csv(tmp, frames)
        write_gps_csv(tmp, gps)
        if reference is not None:
            write_reference_csv(tmp, reference)
        if aerial is not None:
            write_aerial(tmp, aerial, aerial_format)
        for rel, img in (images or {}).items():
            write_image(tmp, rel, img)
        for rel, pts in (lidar or {}).items():
            write_kitti_bin(tmp, rel, pts)
