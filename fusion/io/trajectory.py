"""Trajectories on disk: skyfix trajectory.csv, TUM, KITTI poses, EuRoC ground truth, a sequence's
reference.csv, GeoJSON and GPX; GPX and NMEA tracks are read through :mod:`fusion.io.geotrack`.

A :class:`Trajectory` holds positions in metres in the working CRS (x east, y north, z up) and,
where the file has them, orientations as unit quaternions ``(w, x, y, z)`` (a planar yaw ``psi``,
radians counter-clockwise from east, is ``(cos(psi/2), 0, 0, sin(psi/2))``). KITTI pose files carry
no timestamps: their ``t`` is the pose index and ``t_is_index`` is set, so that evaluation
associates them by index, as evo does.

Every reader raises :class:`~fusion.core.errors.InputError` naming the file, the line and the field;
every writer is atomic (:func:`fusion.io.csvtable.atomic_write_text`).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.core.types import Estimate
from fusion.io.csvtable import CsvTable, atomic_write_text, format_csv, read_csv
from fusion.io.geotrack import GeoTrack, absolute_time_offset, iso_utc, read_gpx_track, read_nmea_track
from fusion.io.poses import Trajectory, quat_from_rotmat, quat_from_yaw

FORMATS = ("skyfix", "tum", "kitti", "euroc", "reference", "geojson", "gpx", "nmea")


# ---------------------------------------------------------------------------------------------
# format detection
# ---------------------------------------------------------------------------------------------
def _first_content_lines(path: Path, n: int = 5) -> list[str]:
    out: list[str] = []
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            for line in f:
                s = line.strip()
                if s:
                    out.append(s)
                if len(out) >= n:
                    break
    except OSError as e:
        raise InputError(path, f"cannot read ({e.strerror})") from None
    return out


def detect_format(path: str | Path) -> str:
    """Which of :data:`FORMATS` a file is, from its extension and first lines; InputError if none."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    ext = path.suffix.lower()
    if ext in (".geojson",):
        return "geojson"
    if ext == ".gpx":
        return "gpx"
    if ext in (".nmea", ".nma"):
        return "nmea"
    if ext == ".tum":
        return "tum"
    lines = _first_content_lines(path)
    if not lines:
        raise InputError(path, "empty file; expected a trajectory")
    head = lines[0]
    if head.startswith("$") and "," in head:
        return "nmea"
    if head.startswith("<?xml") or head.startswith("<gpx"):
        return "gpx"
    if head.startswith("{"):
        return "geojson"
    if head.startswith("#") and "timestamp" in head.lower() and "p_" in head:
        return "euroc"
    data = [s for s in lines if not s.startswith("#")]
    if not data:
        raise InputError(path, "only comments; expected a trajectory", line=1)
    first = data[0]
    cells = [c.strip() for c in first.split(",")]
    if len(cells) > 1 and not _is_number(cells[0]):
        names = set(cells)
        if {"x", "y"} <= names and "t" in names:
            return "skyfix"
        if "t" in names and ({"easting", "northing"} <= names or {"lat", "lon"} <= names):
            return "reference"
        if any(c.startswith("p_RS_R_x") or c.startswith("#timestamp") for c in cells):
            return "euroc"
        raise InputError(path, f"unknown CSV header {first!r}; expected skyfix trajectory.csv "
                         "(t,x,y,...), reference.csv (t,lat,lon or t,easting,northing) or EuRoC", line=1)
    tokens = first.replace(",", " ").split()
    if all(_is_number(tok) for tok in tokens):
        if len(tokens) == 8:
            return "tum"
        if len(tokens) == 12:
            return "kitti"
    raise InputError(path, f"cannot tell the format from {first[:80]!r}; expected TUM (8 numbers per line), "
                     "KITTI (12), EuRoC, skyfix CSV, reference.csv, GeoJSON, GPX or NMEA")


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_trajectory(path: str | Path, fmt: str = "auto", crs: str | None = None) -> Trajectory:
    """Read any supported trajectory file into the working CRS ``crs``.

    ``fmt``: one of :data:`FORMATS` or 'auto' (:func:`detect_format`). ``crs``: the working CRS for
    formats in WGS84 (GeoJSON, GPX, NMEA, reference.csv with lat/lon, skyfix CSV without x/y); when
    None, the sequence's crs (reference.csv) or the UTM zone of the first point is used. Metric
    formats (TUM, KITTI, EuRoC) are taken to be in the working CRS already and keep ``crs`` as given.
    """
    path = Path(path)
    if fmt == "auto":
        fmt = detect_format(path)
    if fmt not in FORMATS:
        raise InputError(path, f"unknown trajectory format {fmt!r}; expected one of auto, {', '.join(FORMATS)}")
    if fmt == "skyfix":
        return read_skyfix_csv(path, crs=crs)
    if fmt == "tum":
        return read_tum(path, crs=crs)
    if fmt == "kitti":
        return read_kitti(path, crs=crs)
    if fmt == "euroc":
        return read_euroc(path, crs=crs)
    if fmt == "reference":
        return read_reference(path, crs=crs)
    if fmt == "geojson":
        return read_geojson(path, crs=crs)
    track = read_gpx_track(path) if fmt == "gpx" else read_nmea_track(path)
    return track_to_trajectory(track, crs)


def _working_for(crs: str | None, lon_deg: float, lat_deg: float, path: Path) -> WorkingFrame:
    try:
        return WorkingFrame(crs) if crs else WorkingFrame.utm_for(lon_deg, lat_deg)
    except ValueError as e:
        raise InputError(path, str(e), field="crs") from None


def track_to_trajectory(track: GeoTrack, crs: str | None = None) -> Trajectory:
    """A WGS84 track -> a Trajectory in ``crs`` (default: UTM zone of the first point); z = altitude
    where known, else 0. The sigma hint becomes sigma_x = sigma_y."""
    src = Path(track.source) if track.source else Path("track")
    if len(track) == 0:
        raise InputError(src, "the track has no points")
    wf = _working_for(crs, float(track.lon_deg[0]), float(track.lat_deg[0]), src)
    x, y = wf.to_xy(track.lon_deg, track.lat_deg)
    z = np.zeros(len(track)) if track.alt_m is None else np.nan_to_num(track.alt_m, nan=0.0)
    sig = track.sigma_h_m
    return Trajectory(track.t, np.column_stack([x, y, z]), None, None, sig, sig, wf.name, False, track.source)


# ---------------------------------------------------------------------------------------------
# skyfix trajectory.csv
# ---------------------------------------------------------------------------------------------
SKYFIX_COLUMNS = ("frame", "t", "x", "y", "yaw", "sigma_x", "sigma_y", "lat", "lon")
#: written after SKYFIX_COLUMNS, read back into ``Trajectory.extra``: the x-y covariance (m^2) and the
#: yaw sigma (rad) of each pose, NaN (an empty cell) where unknown
SKYFIX_COVARIANCE_COLUMNS = ("cov_xy", "sigma_yaw")


def _metric_columns(table: CsvTable, path: Path, crs: str | None, names: tuple[str, str],
                    expected: str) -> tuple[np.ndarray, np.ndarray, str | None]:
    """Positions from the metric columns ``names`` or, failing those, from lat/lon converted once into
    the working CRS (``crs``, else the UTM zone of the first row); returns x, y (m) and the CRS."""
    if table.has(names[0]) and table.has(names[1]):
        return table.floats(names[0]), table.floats(names[1]), crs
    if table.has("lat") and table.has("lon"):
        lat, lon = table.floats("lat"), table.floats("lon")
        wf = _working_for(crs, float(lon[0]), float(lat[0]), path)
        x, y = wf.to_xy(lon, lat)
        return x, y, wf.name
    raise InputError(path, f"{expected}; the header has {', '.join(table.header)}", line=1)


def read_skyfix_csv(path: str | Path, crs: str | None = None) -> Trajectory:
    """skyfix trajectory.csv (columns by name: t and x, y — or lat, lon — required; frame, yaw,
    sigma_x, sigma_y optional; extra numeric columns kept in ``extra``). A run's fixes.csv reads too:
    where a ``status`` column exists, only the rows with status ``ok`` are poses."""
    path = Path(path)
    table = read_csv(path, required=("t",))
    if table.has("status"):
        status = table.strings("status")
        keep = [k for k, v in enumerate(status) if v == "ok"]
        if not keep:
            raise InputError(path, f"no row with status 'ok' among {len(status)}", field="status")
        table = CsvTable(table.path, table.header, [table.rows[k] for k in keep], [table.lines[k] for k in keep])
    t = table.floats("t")
    _check_increasing(path, t, table.lines)
    x, y, crs = _metric_columns(table, path, crs, ("x", "y"), "expected columns x,y (or lat,lon)")
    z = table.floats("z") if table.has("z") else np.zeros(len(t))
    yaw = table.floats("yaw", optional_empty=True) if table.has("yaw") else None
    q = None
    if yaw is not None and np.all(np.isfinite(yaw)):
        q = quat_from_yaw(yaw)
    frame = table.ints("frame") if table.has("frame") else None
    sx = table.floats("sigma_x", optional_empty=True) if table.has("sigma_x") else None
    sy = table.floats("sigma_y", optional_empty=True) if table.has("sigma_y") else None
    extra: dict[str, np.ndarray] = {}
    for name in table.header:
        if name in SKYFIX_COLUMNS or name in ("z", "status"):
            continue
        vals = table.strings(name)
        if all(_is_number(v) or v == "" for v in vals):
            extra[name] = np.array([float(v) if v else np.nan for v in vals])
    return Trajectory(t, np.column_stack([x, y, z]), q, frame, sx, sy, crs, False, str(path), extra)


def write_skyfix_csv(path: str | Path, traj: Trajectory, working: WorkingFrame | None = None) -> None:
    """Write trajectory.csv: frame,t,x,y,yaw,sigma_x,sigma_y,lat,lon,cov_xy,sigma_yaw (lat/lon from
    ``working``, or from ``traj.crs``; empty where neither is known; cov_xy and sigma_yaw from
    ``traj.extra``, empty where absent). Frame ids default to the pose index."""
    path = Path(path)
    n = len(traj)
    if working is None and traj.crs:
        working = WorkingFrame(traj.crs)
    if working is not None:
        lon, lat = working.to_lonlat(traj.xyz[:, 0], traj.xyz[:, 1])
    else:
        lon = lat = np.full(n, np.nan)
    frame = traj.frame if traj.frame is not None else np.arange(n)
    nan = np.full(n, np.nan)
    sx = traj.sigma_x if traj.sigma_x is not None else nan
    sy = traj.sigma_y if traj.sigma_y is not None else nan
    yaw = traj.yaw
    cov = [np.asarray(traj.extra.get(name, nan), dtype=np.float64) for name in SKYFIX_COVARIANCE_COLUMNS]
    rows = [[int(frame[k]), float(traj.t[k]), float(traj.xyz[k, 0]), float(traj.xyz[k, 1]), float(yaw[k]),
             float(sx[k]), float(sy[k]), float(lat[k]), float(lon[k]), *(float(c[k]) for c in cov)]
            for k in range(n)]
    atomic_write_text(path, format_csv(SKYFIX_COLUMNS + SKYFIX_COVARIANCE_COLUMNS, rows))


# ---------------------------------------------------------------------------------------------
# TUM and KITTI
# ---------------------------------------------------------------------------------------------
def _numeric_rows(path: Path, ncols: int, names: tuple[str, ...]) -> tuple[np.ndarray, list[int]]:
    if not path.exists():
        raise InputError(path, "file not found")
    rows: list[list[float]] = []
    lines: list[int] = []
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(path, f"cannot read as text ({e})") from None
    for ln, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        tokens = s.replace(",", " ").split()
        if len(tokens) != ncols:
            raise InputError(path, f"expected {ncols} numbers ({' '.join(names)}), got {len(tokens)}", line=ln)
        vals = []
        for name, tok in zip(names, tokens, strict=True):
            try:
                v = float(tok)
            except ValueError:
                raise InputError(path, f"expected a number, got {tok!r}", line=ln, field=name) from None
            if not math.isfinite(v):
                raise InputError(path, f"expected a finite number, got {tok!r}", line=ln, field=name)
            vals.append(v)
        rows.append(vals)
        lines.append(ln)
    if not rows:
        raise InputError(path, "no poses in the file")
    return np.array(rows, dtype=np.float64), lines


def _check_increasing(path: Path, t: np.ndarray, lines: list[int], name: str = "t") -> None:
    d = np.diff(t)
    bad = np.nonzero(d <= 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise InputError(path, f"time {float(t[k])!r} is not after the previous {float(t[k - 1])!r}; expected "
                         "strictly increasing timestamps", line=lines[k], field=name)


def _check_quats(path: Path, q: np.ndarray, lines: list[int]) -> np.ndarray:
    norm = np.linalg.norm(q, axis=1)
    bad = np.nonzero(np.abs(norm - 1.0) > 1e-3)[0]
    if len(bad):
        k = int(bad[0])
        raise InputError(path, f"quaternion has norm {norm[k]:.6f}; expected a unit quaternion", line=lines[k],
                         field="q")
    return q / norm[:, None]


TUM_NAMES = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")


def read_tum(path: str | Path, crs: str | None = None) -> Trajectory:
    """TUM RGB-D format: ``t x y z qx qy qz qw`` per line, '#' comments; metres, seconds."""
    path = Path(path)
    a, lines = _numeric_rows(path, 8, TUM_NAMES)
    _check_increasing(path, a[:, 0], lines)
    q = _check_quats(path, a[:, [7, 4, 5, 6]], lines)
    return Trajectory(a[:, 0], a[:, 1:4], q, None, None, None, crs, False, str(path))


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """TUM: ``t x y z qx qy qz qw`` (identity orientation where the trajectory has none)."""
    q = traj.quat_wxyz if traj.quat_wxyz is not None else np.tile([1.0, 0, 0, 0], (len(traj), 1))
    lines = ["# t x y z qx qy qz qw"]
    for k in range(len(traj)):
        v = [traj.t[k], *traj.xyz[k], q[k, 1], q[k, 2], q[k, 3], q[k, 0]]
        lines.append(" ".join(repr(float(x)) for x in v))
    atomic_write_text(Path(path), "\n".join(lines) + "\n")


KITTI_NAMES = tuple(f"r{i}{j}" if j < 3 else f"t{i}" for i in range(3) for j in range(4))


def read_kitti(path: str | Path, crs: str | None = None) -> Trajectory:
    """KITTI odometry poses: 12 numbers per line, the 3x4 matrix [R | t] row-major. No timestamps:
    ``t`` is the pose index and ``t_is_index`` is True."""
    path = Path(path)
    a, lines = _numeric_rows(path, 12, KITTI_NAMES)
    m = a.reshape(-1, 3, 4)
    r = m[:, :, :3]
    err = np.abs(np.einsum("nij,nkj->nik", r, r) - np.eye(3)).max(axis=(1, 2))
    bad = np.nonzero(err > 1e-3)[0]
    if len(bad):
        k = int(bad[0])
        raise InputError(path, f"the rotation part is not orthonormal (max |R R^T - I| = {err[k]:.2e})",
                         line=lines[k], field="R")
    return Trajectory(np.arange(len(a), dtype=np.float64), m[:, :, 3], quat_from_rotmat(r), None, None, None,
                      crs, True, str(path))


def write_kitti(path: str | Path, traj: Trajectory) -> None:
    """KITTI poses: the 3x4 [R | t] row-major per line (no timestamps)."""
    T = traj.poses_se3()
    text = "\n".join(" ".join(repr(float(v)) for v in p[:3, :].ravel()) for p in T) + "\n"
    atomic_write_text(Path(path), text)


# ---------------------------------------------------------------------------------------------
# EuRoC
# ---------------------------------------------------------------------------------------------
_EUROC_KEYS = {"t": "timestamp", "x": "p_RS_R_x", "y": "p_RS_R_y", "z": "p_RS_R_z",
               "qw": "q_RS_w", "qx": "q_RS_x", "qy": "q_RS_y", "qz": "q_RS_z"}


def read_euroc(path: str | Path, crs: str | None = None) -> Trajectory:
    """EuRoC MAV ground truth CSV: ``#timestamp [ns], p_RS_R_x [m], ..., q_RS_w [], q_RS_x [], ...``.
    Columns are found by name (units in brackets ignored); timestamps in nanoseconds become seconds."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    text = path.read_text(encoding="utf-8-sig")
    lines = text.splitlines()
    header_line = None
    for ln, raw in enumerate(lines, start=1):
        if raw.strip():
            header_line = ln
            break
    if header_line is None:
        raise InputError(path, "empty file; expected a EuRoC header")
    names = [re.sub(r"\[.*?\]", "", c).strip().lstrip("#").strip() for c in lines[header_line - 1].split(",")]
    col: dict[str, int] = {}
    for key, name in _EUROC_KEYS.items():
        if name not in names:
            raise InputError(path, f"missing column {name!r}; the header has {', '.join(names)}", line=header_line)
        col[key] = names.index(name)
    t_ns: list[int] = []
    vals: list[list[float]] = []
    rows: list[int] = []
    for ln in range(header_line + 1, len(lines) + 1):
        s = lines[ln - 1].strip()
        if not s or s.startswith("#"):
            continue
        cells = [c.strip() for c in s.split(",")]
        if len(cells) < len(names):
            raise InputError(path, f"expected {len(names)} columns, got {len(cells)}", line=ln)
        try:
            t_ns.append(int(cells[col["t"]]))
        except ValueError:
            raise InputError(path, f"expected an integer nanosecond timestamp, got {cells[col['t']]!r}", line=ln,
                             field="timestamp") from None
        row = []
        for key in ("x", "y", "z", "qw", "qx", "qy", "qz"):
            try:
                v = float(cells[col[key]])
            except ValueError:
                raise InputError(path, f"expected a number, got {cells[col[key]]!r}", line=ln,
                                 field=_EUROC_KEYS[key]) from None
            row.append(v)
        vals.append(row)
        rows.append(ln)
    if not vals:
        raise InputError(path, "no poses in the file")
    ns = np.array(t_ns, dtype=np.int64)
    t = (ns // 1_000_000_000).astype(np.float64) + (ns % 1_000_000_000).astype(np.float64) * 1e-9
    _check_increasing(path, t, rows, "timestamp")
    a = np.array(vals)
    q = _check_quats(path, a[:, 3:7], rows)
    return Trajectory(t, a[:, :3], q, None, None, None, crs, False, str(path))


# ---------------------------------------------------------------------------------------------
# reference.csv of a sequence
# ---------------------------------------------------------------------------------------------
def _sequence_crs(folder: Path) -> str | None:
    """The working CRS a sequence folder implies: sequence.yaml's crs, else the first GPS fix's UTM zone."""
    from fusion.io.sequence import parse_sequence_yaml

    yml = folder / "sequence.yaml"
    if not yml.exists():
        return None
    meta = parse_sequence_yaml(yml)
    if meta.crs:
        return meta.crs
    gps = folder / "gps.csv"
    if gps.exists():
        table = read_csv(gps, required=("lat", "lon"))
        lat, lon = table.floats("lat"), table.floats("lon")
        return WorkingFrame.utm_for(float(lon[0]), float(lat[0])).name
    return None


def read_reference(path: str | Path, crs: str | None = None) -> Trajectory:
    """A sequence's reference.csv: ``t,lat,lon`` (WGS84, converted) or ``t,easting,northing`` (metres).

    The working CRS is ``crs``, else the one of the sequence folder the file lies in, else the UTM
    zone of the first row."""
    from fusion.io.sequence import read_reference_csv

    path = Path(path)
    if crs is None:
        crs = _sequence_crs(path.parent)
    ref = read_reference_csv(path, WorkingFrame(crs) if crs else None)
    xyz = np.column_stack([ref.x, ref.y, np.zeros(len(ref.t))])
    return Trajectory(ref.t, xyz, None, None, None, None, ref.crs, False, str(path))


# ---------------------------------------------------------------------------------------------
# GeoJSON
# ---------------------------------------------------------------------------------------------
def write_geojson(path: str | Path, traj: Trajectory, working: WorkingFrame | None = None, *,
                  name: str = "", properties: dict[str, np.ndarray] | None = None) -> None:
    """GeoJSON (RFC 7946, WGS84 lon/lat): a LineString of the whole track, then one Point Feature per
    pose with properties frame, t, yaw_rad, sigma_x_m, sigma_y_m and any ``properties`` (N,) arrays."""
    path = Path(path)
    if working is None:
        if not traj.crs:
            raise InputError(path, "cannot write WGS84: the trajectory has no CRS", field="crs")
        working = WorkingFrame(traj.crs)
    lon, lat = working.to_lonlat(traj.xyz[:, 0], traj.xyz[:, 1])
    yaw = traj.yaw
    feats: list[dict[str, object]] = [{
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": [[float(a), float(b)] for a, b in zip(lon, lat,
                                                                                                strict=True)]},
        "properties": {"name": name, "kind": "track", "crs": working.name, "n_poses": len(traj)},
    }]
    props = dict(properties or {})
    for k in range(len(traj)):
        p: dict[str, object] = {"kind": "pose", "t": float(traj.t[k])}
        if traj.frame is not None:
            p["frame"] = int(traj.frame[k])
        if np.isfinite(yaw[k]):
            p["yaw_rad"] = float(yaw[k])
        if traj.sigma_x is not None and np.isfinite(traj.sigma_x[k]):
            p["sigma_x_m"] = float(traj.sigma_x[k])
        if traj.sigma_y is not None and np.isfinite(traj.sigma_y[k]):
            p["sigma_y_m"] = float(traj.sigma_y[k])
        for key, arr in props.items():
            v = arr[k]
            v = v.item() if isinstance(v, np.generic) else v
            p[key] = None if isinstance(v, float) and not math.isfinite(v) else v
        feats.append({"type": "Feature", "geometry": {"type": "Point",
                                                      "coordinates": [float(lon[k]), float(lat[k])]},
                      "properties": p})
    atomic_write_text(path, json.dumps({"type": "FeatureCollection", "features": feats}, allow_nan=False) + "\n")


def read_geojson(path: str | Path, crs: str | None = None) -> Trajectory:
    """Read the Point Features written by :func:`write_geojson` (properties t required; frame, yaw_rad,
    sigma_x_m, sigma_y_m optional), or, without Points, a LineString whose index becomes ``t``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(path, "file not found") from None
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON ({e.msg})", line=e.lineno) from None
    feats = data.get("features") if isinstance(data, dict) else None
    if not isinstance(feats, list):
        raise InputError(path, "expected a FeatureCollection", field="features")
    pts = [f for f in feats if isinstance(f, dict) and (f.get("geometry") or {}).get("type") == "Point"]
    if pts:
        lonlat, t, frame, yaw, sx, sy = [], [], [], [], [], []
        for i, f in enumerate(pts):
            props = f.get("properties") or {}
            if "t" not in props:
                raise InputError(path, f"Point feature {i} has no property 't' (seconds)", field="t")
            lonlat.append(f["geometry"]["coordinates"][:2])
            t.append(float(props["t"]))
            frame.append(props.get("frame"))
            yaw.append(props.get("yaw_rad", math.nan))
            sx.append(props.get("sigma_x_m", math.nan))
            sy.append(props.get("sigma_y_m", math.nan))
        ll = np.array(lonlat, dtype=np.float64)
        wf = _working_for(crs, float(ll[0, 0]), float(ll[0, 1]), path)
        x, y = wf.to_xy(ll[:, 0], ll[:, 1])
        yaw_a = np.array(yaw, dtype=np.float64)
        q = quat_from_yaw(yaw_a) if np.all(np.isfinite(yaw_a)) else None
        fr = np.array(frame, dtype=np.int64) if all(v is not None for v in frame) else None
        sxa, sya = np.array(sx, dtype=np.float64), np.array(sy, dtype=np.float64)
        return Trajectory(np.array(t), np.column_stack([x, y, np.zeros(len(t))]), q, fr,
                          sxa if np.any(np.isfinite(sxa)) else None, sya if np.any(np.isfinite(sya)) else None,
                          wf.name, False, str(path))
    lines = [f for f in feats if isinstance(f, dict) and (f.get("geometry") or {}).get("type") == "LineString"]
    if not lines:
        raise InputError(path, "no Point or LineString features", field="features")
    ll = np.array([c[:2] for c in lines[0]["geometry"]["coordinates"]], dtype=np.float64)
    wf = _working_for(crs, float(ll[0, 0]), float(ll[0, 1]), path)
    x, y = wf.to_xy(ll[:, 0], ll[:, 1])
    return Trajectory(np.arange(len(ll), dtype=np.float64), np.column_stack([x, y, np.zeros(len(ll))]),
                      None, None, None, None, wf.name, True, str(path))


# ---------------------------------------------------------------------------------------------
# GPX
# ---------------------------------------------------------------------------------------------
def write_gpx(path: str | Path, traj: Trajectory, working: WorkingFrame | None = None, *, name: str = "",
              epoch_s: float | None = None) -> None:
    """GPX 1.1 track (WGS84). ``<time>`` is written as UTC from ``t + epoch_s``; with ``epoch_s`` None
    it is written only when ``t`` looks like Unix seconds (>= 1e8), since a relative clock has no date."""
    path = Path(path)
    if working is None:
        if not traj.crs:
            raise InputError(path, "cannot write WGS84: the trajectory has no CRS", field="crs")
        working = WorkingFrame(traj.crs)
    lon, lat = working.to_lonlat(traj.xyz[:, 0], traj.xyz[:, 1])
    offset = absolute_time_offset(traj.t, epoch_s)
    esc = name.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           '<gpx version="1.1" creator="skyfix" xmlns="http://www.topografix.com/GPX/1/1">',
           f"  <trk><name>{esc}</name><trkseg>"]
    for k in range(len(traj)):
        inner = f"<ele>{float(traj.xyz[k, 2])!r}</ele>"
        if offset is not None:
            inner += f"<time>{iso_utc(float(traj.t[k]) + offset)}</time>"
        out.append(f'    <trkpt lat="{float(lat[k])!r}" lon="{float(lon[k])!r}">{inner}</trkpt>')
    out += ["  </trkseg></trk>", "</gpx>", ""]
    atomic_write_text(path, "\n".join(out))


# ---------------------------------------------------------------------------------------------
# a run's trajectory files
# ---------------------------------------------------------------------------------------------
def trajectory_from_estimates(estimates: list[Estimate], crs: str | None = None) -> Trajectory:
    """The back end's :class:`~fusion.core.types.Estimate` records (sorted by frame) as a planar
    Trajectory: xy metres, yaw rad, sigma_x/sigma_y the square roots of the covariance diagonal;
    ``extra`` holds cov_xy (m^2, the x-y term) and sigma_yaw (rad)."""
    es = sorted(estimates, key=lambda e: e.frame)
    n = len(es)
    t = np.array([e.t for e in es], dtype=np.float64)
    x = np.array([e.x for e in es], dtype=np.float64)
    y = np.array([e.y for e in es], dtype=np.float64)
    yaw = np.array([e.yaw for e in es], dtype=np.float64)
    sx = np.array([math.sqrt(e.cov[0, 0]) for e in es]) if n else np.zeros(0)
    sy = np.array([math.sqrt(e.cov[1, 1]) for e in es]) if n else np.zeros(0)
    cxy = np.array([float(e.cov[0, 1]) for e in es], dtype=np.float64)
    syaw = np.array([math.sqrt(e.cov[2, 2]) for e in es], dtype=np.float64)
    return Trajectory.from_xy_yaw(t, x, y, yaw, frame=np.array([e.frame for e in es], dtype=np.int64),
                                  sigma_x=sx, sigma_y=sy, crs=crs, source="estimates",
                                  extra={"cov_xy": cxy, "sigma_yaw": syaw})


def write_run_trajectory(out: str | Path, estimates: list[Estimate], working: WorkingFrame) -> Trajectory:
    """Write a run's trajectory.csv, trajectory.tum (z = 0) and trajectory.geojson (WGS84) into ``out``
    from the back end's estimates (list of :class:`~fusion.core.types.Estimate`); returns the Trajectory."""
    out = Path(out)
    tr = trajectory_from_estimates(estimates, working.name)
    write_skyfix_csv(out / "trajectory.csv", tr, working)
    write_tum(out / "trajectory.tum", tr)
    if len(tr):
        write_geojson(out / "trajectory.geojson", tr, working, name=out.name)
    return tr
