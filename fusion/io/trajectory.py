"""Trajectories on disk: skyfix trajectory.csv, TUM, KITTI poses, EuRoC ground truth, a sequence's
reference.csv, GeoJSON and GPX; and the GPX / NMEA *track* reader the importer uses.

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
import xml.parsers.expat
from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.core.types import Estimate
from fusion.io.csvtable import CsvTable, atomic_write_text, format_csv, read_csv

FORMATS = ("skyfix", "tum", "kitti", "euroc", "reference", "geojson", "gpx", "nmea")

#: a NMEA HDOP times this user-equivalent range error is the horizontal sigma hint (m)
NMEA_UERE_M = 2.5


# ---------------------------------------------------------------------------------------------
# rotations
# ---------------------------------------------------------------------------------------------
def quat_from_yaw(yaw_rad: np.ndarray) -> np.ndarray:
    """(N,) yaw (rad, CCW from east, about z up) -> (N, 4) unit quaternions (w, x, y, z)."""
    y = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    q = np.zeros((len(y), 4))
    q[:, 0] = np.cos(y / 2.0)
    q[:, 3] = np.sin(y / 2.0)
    return q


def yaw_from_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z) -> (N,) yaw (rad, CCW from east) of the body x axis."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1, 4)
    w, x, y, z = q.T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotmat_from_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) quaternions (w, x, y, z), normalised here -> (N, 3, 3) rotation matrices."""
    q = np.asarray(q_wxyz, dtype=np.float64).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def quat_from_rotmat(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices -> (N, 4) unit quaternions (w, x, y, z), w >= 0."""
    m = np.asarray(r, dtype=np.float64).reshape(-1, 3, 3)
    out = np.empty((len(m), 4))
    for k, a in enumerate(m):
        tr = a[0, 0] + a[1, 1] + a[2, 2]
        if tr > 0:
            s = 2.0 * math.sqrt(tr + 1.0)
            q = (0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s)
        elif a[0, 0] > a[1, 1] and a[0, 0] > a[2, 2]:
            s = 2.0 * math.sqrt(1.0 + a[0, 0] - a[1, 1] - a[2, 2])
            q = ((a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s)
        elif a[1, 1] > a[2, 2]:
            s = 2.0 * math.sqrt(1.0 + a[1, 1] - a[0, 0] - a[2, 2])
            q = ((a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s)
        else:
            s = 2.0 * math.sqrt(1.0 + a[2, 2] - a[0, 0] - a[1, 1])
            q = ((a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s)
        v = np.array(q)
        v /= np.linalg.norm(v)
        out[k] = v if v[0] >= 0 else -v
    return out


# ---------------------------------------------------------------------------------------------
# the trajectory
# ---------------------------------------------------------------------------------------------
@dataclass
class Trajectory:
    """Poses over time in the working CRS.

    ``t`` (N,) float64 seconds (the pose index when ``t_is_index``); ``xyz`` (N, 3) metres, x east,
    y north, z up; ``quat_wxyz`` (N, 4) body-to-world unit quaternions or None where the file has no
    orientation; ``frame`` (N,) int64 frame ids or None; ``sigma_x``/``sigma_y`` (N,) metres or None;
    ``crs`` the working CRS's name ('EPSG:32632') or None where unknown; ``extra`` further per-pose
    columns (N,) by name.
    """

    t: np.ndarray
    xyz: np.ndarray
    quat_wxyz: np.ndarray | None = None
    frame: np.ndarray | None = None
    sigma_x: np.ndarray | None = None
    sigma_y: np.ndarray | None = None
    crs: str | None = None
    t_is_index: bool = False
    source: str = ""
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        n = len(self.t)
        xyz = np.asarray(self.xyz, dtype=np.float64)
        if xyz.ndim == 2 and xyz.shape[1] == 2:
            xyz = np.column_stack([xyz, np.zeros(len(xyz))])
        if xyz.shape != (n, 3):
            raise ValueError(f"{self.source or 'trajectory'}: xyz must be ({n}, 3), got {xyz.shape}")
        self.xyz = xyz
        if self.quat_wxyz is not None:
            q = np.asarray(self.quat_wxyz, dtype=np.float64)
            if q.shape != (n, 4):
                raise ValueError(f"{self.source or 'trajectory'}: quat_wxyz must be ({n}, 4), got {q.shape}")
            self.quat_wxyz = q
        if self.frame is not None:
            self.frame = np.asarray(self.frame, dtype=np.int64).reshape(-1)
        for name in ("sigma_x", "sigma_y"):
            v = getattr(self, name)
            if v is not None:
                setattr(self, name, np.asarray(v, dtype=np.float64).reshape(-1))

    @classmethod
    def from_xy_yaw(cls, t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw_rad: np.ndarray | None = None,
                    **kw: object) -> Trajectory:
        """A planar trajectory (z = 0): x, y metres, yaw radians CCW from east (or None)."""
        x = np.asarray(x, dtype=np.float64)
        xyz = np.column_stack([x, np.asarray(y, dtype=np.float64), np.zeros(len(x))])
        q = None if yaw_rad is None else quat_from_yaw(yaw_rad)
        return cls(np.asarray(t, dtype=np.float64), xyz, q, **kw)  # type: ignore[arg-type]

    def __len__(self) -> int:
        return len(self.t)

    @property
    def has_orientation(self) -> bool:
        return self.quat_wxyz is not None

    @property
    def yaw(self) -> np.ndarray:
        """(N,) yaw radians CCW from east; NaN where the trajectory has no orientation."""
        if self.quat_wxyz is None:
            return np.full(len(self), np.nan)
        return yaw_from_quat(self.quat_wxyz)

    @property
    def xy(self) -> np.ndarray:
        return self.xyz[:, :2]

    def subset(self, idx: np.ndarray) -> Trajectory:
        """The poses at integer indices ``idx`` (a new trajectory; arrays copied)."""
        idx = np.asarray(idx, dtype=np.int64)

        def take(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else np.array(a[idx])

        return replace(self, t=self.t[idx].copy(), xyz=self.xyz[idx].copy(), quat_wxyz=take(self.quat_wxyz),
                       frame=take(self.frame), sigma_x=take(self.sigma_x), sigma_y=take(self.sigma_y),
                       extra={k: np.array(v[idx]) for k, v in self.extra.items()})

    def poses_se3(self) -> np.ndarray:
        """(N, 4, 4) world-from-body transforms (identity rotation where there is no orientation)."""
        n = len(self)
        T = np.tile(np.eye(4), (n, 1, 1))
        if self.quat_wxyz is not None:
            T[:, :3, :3] = rotmat_from_quat(self.quat_wxyz)
        T[:, :3, 3] = self.xyz
        return T


# ---------------------------------------------------------------------------------------------
# a GNSS track (WGS84) for the importer
# ---------------------------------------------------------------------------------------------
@dataclass
class GeoTrack:
    """A GNSS track as read from GPX or NMEA: ``t`` (N,) Unix seconds (UTC), ``lat_deg``/``lon_deg``
    (N,) WGS84 degrees, ``alt_m`` (N,) or None, ``sigma_h_m`` (N,) a horizontal accuracy *hint* in
    metres (from GPX ``hdop`` or NMEA HDOP times :data:`NMEA_UERE_M`), NaN where unknown, or None.
    ``skipped`` counts lines dropped (bad checksum, no fix), ``warnings`` says why."""

    t: np.ndarray
    lat_deg: np.ndarray
    lon_deg: np.ndarray
    alt_m: np.ndarray | None = None
    sigma_h_m: np.ndarray | None = None
    source: str = ""
    skipped: int = 0
    warnings: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)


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
def iso_utc(t_s: float) -> str:
    """Unix seconds -> ISO 8601 UTC to the nearest millisecond, e.g. '2024-06-26T16:27:59.394Z'."""
    # whole milliseconds first: float seconds near 1.7e9 carry ~0.2 us of error, never a whole ms
    dt = datetime(1970, 1, 1, tzinfo=timezone.utc) + timedelta(milliseconds=round(t_s * 1000.0))
    return dt.strftime("%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z"


#: a clock whose first time is at least this (s) is taken to be Unix time (1973 on)
UNIX_CLOCK_MIN_S = 1e8


def absolute_time_offset(t: np.ndarray, epoch_s: float | None) -> float | None:
    """What to add to a trajectory's ``t`` for Unix seconds: ``epoch_s`` where given, 0 where ``t``
    already looks like Unix time (>= :data:`UNIX_CLOCK_MIN_S`), else None (a relative clock has no date)."""
    if epoch_s is not None:
        return float(epoch_s)
    return 0.0 if len(t) and float(t[0]) >= UNIX_CLOCK_MIN_S else None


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


def parse_iso_time(text: str) -> float:
    """ISO 8601 -> Unix seconds; 'Z' or no zone is UTC. ValueError when it is not ISO 8601."""
    s = text.strip()
    if s.endswith("Z") or s.endswith("z"):
        s = s[:-1] + "+00:00"
    dt = datetime.fromisoformat(s)
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=timezone.utc)
    return dt.timestamp()


@dataclass
class _GpxPoint:
    kind: str
    line: int
    lat: float
    lon: float
    fields: dict[str, tuple[str, int]] = field(default_factory=dict)  # tag -> (text, line)


def read_gpx_track(path: str | Path) -> GeoTrack:
    """GPX 1.0/1.1: every ``trkpt`` (else ``rtept``) with lat/lon attributes, ``ele``, ``time``
    (ISO 8601, required) and ``hdop`` (-> sigma hint ``hdop * NMEA_UERE_M``)."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    points: list[_GpxPoint] = []
    stack: list[str] = []
    cur: list[_GpxPoint] = []  # the open point, if any
    text_buf: list[str] = []
    parser = xml.parsers.expat.ParserCreate()

    def local(name: str) -> str:
        return name.rsplit(":", 1)[-1].rsplit("}", 1)[-1]

    def start(name: str, attrs: dict[str, str]) -> None:
        tag = local(name)
        stack.append(tag)
        text_buf.clear()
        if tag in ("trkpt", "rtept"):
            line = parser.CurrentLineNumber
            vals = []
            for key in ("lat", "lon"):
                if key not in attrs:
                    raise InputError(path, f"<{tag}> has no '{key}' attribute", line=line, field=key)
                try:
                    vals.append(float(attrs[key]))
                except ValueError:
                    raise InputError(path, f"expected degrees, got {attrs[key]!r}", line=line, field=key) from None
            if not (abs(vals[0]) <= 90 and abs(vals[1]) <= 180):
                raise InputError(path, f"({vals[0]}, {vals[1]}) is not a WGS84 position", line=line, field="lat")
            cur.append(_GpxPoint(tag, line, vals[0], vals[1]))

    def chars(data: str) -> None:
        text_buf.append(data)

    def end(name: str) -> None:
        tag = local(name)
        stack.pop()
        if cur and tag in ("ele", "time", "hdop") and stack and stack[-1] == cur[-1].kind:
            cur[-1].fields[tag] = ("".join(text_buf).strip(), parser.CurrentLineNumber)
        if tag in ("trkpt", "rtept") and cur:
            points.append(cur.pop())
        text_buf.clear()

    parser.StartElementHandler = start
    parser.CharacterDataHandler = chars
    parser.EndElementHandler = end
    try:
        parser.Parse(path.read_bytes(), True)
    except xml.parsers.expat.ExpatError as e:
        raise InputError(path, f"not valid XML ({xml.parsers.expat.ErrorString(e.code)})", line=e.lineno) from None
    use = "trkpt" if any(p.kind == "trkpt" for p in points) else "rtept"
    points = [p for p in points if p.kind == use]
    if not points:
        raise InputError(path, "no <trkpt> or <rtept> points; expected a GPX track")
    n = len(points)
    t = np.empty(n)
    alt = np.full(n, np.nan)
    sig = np.full(n, np.nan)
    for k, p in enumerate(points):
        if "time" not in p.fields:
            raise InputError(path, f"<{use}> has no <time>; the importer needs times", line=p.line, field="time")
        txt, ln = p.fields["time"]
        try:
            t[k] = parse_iso_time(txt)
        except ValueError:
            raise InputError(path, f"expected an ISO 8601 time, got {txt!r}", line=ln, field="time") from None
        for key, arr in (("ele", alt), ("hdop", sig)):
            if key in p.fields:
                txt, ln = p.fields[key]
                try:
                    arr[k] = float(txt)
                except ValueError:
                    raise InputError(path, f"expected a number, got {txt!r}", line=ln, field=key) from None
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise InputError(path, f"time {iso_utc(t[k])} is not after the previous point's {iso_utc(t[k - 1])}; "
                         "expected increasing times", line=points[k].line, field="time")
    sig = sig * NMEA_UERE_M
    lat = np.array([p.lat for p in points])
    lon = np.array([p.lon for p in points])
    return GeoTrack(t, lat, lon, None if np.all(np.isnan(alt)) else alt, None if np.all(np.isnan(sig)) else sig,
                    str(path))


# ---------------------------------------------------------------------------------------------
# NMEA 0183
# ---------------------------------------------------------------------------------------------
def _nmea_checksum_ok(s: str) -> bool | None:
    """True/False when the sentence has a '*hh' checksum, None when it has none."""
    if "*" not in s:
        return None
    body, _, cs = s[1:].partition("*")
    try:
        want = int(cs[:2], 16)
    except ValueError:
        return False
    got = 0
    for ch in body:
        got ^= ord(ch)
    return got == want


def _nmea_coord(value: str, hemi: str, is_lat: bool, path: Path, line: int) -> float:
    name = "lat" if is_lat else "lon"
    deg_digits = 2 if is_lat else 3
    try:
        deg = float(value[:deg_digits])
        minutes = float(value[deg_digits:])
    except ValueError:
        raise InputError(path, f"expected {'ddmm.mmmm' if is_lat else 'dddmm.mmmm'}, got {value!r}", line=line,
                         field=name) from None
    if minutes >= 60:
        raise InputError(path, f"minutes {minutes} >= 60 in {value!r}", line=line, field=name)
    v = deg + minutes / 60.0
    ok = ("N", "S") if is_lat else ("E", "W")
    if hemi not in ok:
        raise InputError(path, f"expected hemisphere {' or '.join(ok)}, got {hemi!r}", line=line, field=name)
    if hemi in ("S", "W"):
        v = -v
    if abs(v) > (90 if is_lat else 180):
        raise InputError(path, f"{v} is out of range", line=line, field=name)
    return v


def _nmea_tod(value: str, path: Path, line: int) -> float:
    try:
        hh, mm, ss = int(value[0:2]), int(value[2:4]), float(value[4:])
    except ValueError:
        raise InputError(path, f"expected hhmmss.ss, got {value!r}", line=line, field="time") from None
    if not (hh < 24 and mm < 60 and ss < 61):
        raise InputError(path, f"not a time of day: {value!r}", line=line, field="time")
    return hh * 3600 + mm * 60 + ss


@dataclass
class _NmeaEpoch:
    tod_s: float  # time of day, seconds
    line: int
    lat: float
    lon: float
    src: str  # 'GGA' or 'RMC': which sentence the position came from
    date: datetime | None = None
    hdop: float = math.nan
    alt_m: float = math.nan


def _nmea_float(value: str, name: str, path: Path, line: int) -> float:
    if not value:
        return math.nan
    try:
        return float(value)
    except ValueError:
        raise InputError(path, f"expected a number, got {value!r}", line=line, field=name) from None


def _nmea_sentence(f: list[str], path: Path, ln: int) -> _NmeaEpoch | None:
    """One GGA or RMC sentence's fields -> an epoch record, or None for no fix (GGA quality 0, RMC 'V')."""
    kind = f[0][2:]
    if len(f) < 10:
        raise InputError(path, f"{kind} needs at least 10 fields, got {len(f)}", line=ln)
    if kind == "GGA":
        if not f[6] or f[6] == "0" or not f[2]:
            return None
        return _NmeaEpoch(_nmea_tod(f[1], path, ln), ln, _nmea_coord(f[2], f[3], True, path, ln),
                          _nmea_coord(f[4], f[5], False, path, ln), "GGA",
                          hdop=_nmea_float(f[8], "hdop", path, ln), alt_m=_nmea_float(f[9], "alt", path, ln))
    if f[2] != "A":
        return None
    d = f[9]
    try:
        yy = int(d[4:6])
        date = datetime((1900 if yy >= 80 else 2000) + yy, int(d[2:4]), int(d[0:2]), tzinfo=timezone.utc)
    except (ValueError, IndexError):
        raise InputError(path, f"expected a date ddmmyy, got {d!r}", line=ln, field="date") from None
    return _NmeaEpoch(_nmea_tod(f[1], path, ln), ln, _nmea_coord(f[3], f[4], True, path, ln),
                      _nmea_coord(f[5], f[6], False, path, ln), "RMC", date)


def read_nmea_track(path: str | Path) -> GeoTrack:
    """NMEA 0183: ``$GPGGA``/``$GNGGA`` (position, altitude, HDOP) and ``$GPRMC``/``$GNRMC`` (position,
    date). Sentences of one epoch (same time of day) merge; GGA wins for position. The date comes
    from RMC (an epoch before the first RMC takes the first RMC's date; a time of day that jumps
    back by over 12 h without a new date rolls to the next day). Lines with a bad checksum, GGA
    without a fix and RMC with status V are skipped and counted. HDOP * :data:`NMEA_UERE_M` is the
    sigma hint. Two-digit years 80-99 are 19xx, 00-79 20xx."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    text = path.read_text(encoding="ascii", errors="replace")
    epochs: list[_NmeaEpoch] = []
    skipped = 0
    warnings: list[str] = []
    for ln, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s.startswith("$"):
            continue
        if _nmea_checksum_ok(s) is False:
            skipped += 1
            if len(warnings) < 10:
                warnings.append(f"{path}:{ln}: bad checksum, line skipped")
            continue
        f = s[1:].split("*")[0].split(",")
        if len(f[0]) != 5 or f[0][2:] not in ("GGA", "RMC"):
            continue
        rec = _nmea_sentence(f, path, ln)
        if rec is None:
            skipped += 1
            continue
        last = epochs[-1] if epochs else None
        if last is not None and abs(last.tod_s - rec.tod_s) < 1e-6:
            # the same epoch: GGA's position (with altitude and HDOP) wins; RMC adds the date
            if rec.src == "GGA" or last.src != "GGA":
                last.line, last.lat, last.lon, last.src = rec.line, rec.lat, rec.lon, rec.src
            if rec.date is not None:
                last.date = rec.date
            if not math.isnan(rec.hdop):
                last.hdop = rec.hdop
            if not math.isnan(rec.alt_m):
                last.alt_m = rec.alt_m
        else:
            epochs.append(rec)
    if not epochs:
        raise InputError(path, "no usable $--GGA or $--RMC sentence with a fix")
    first_date = next((e.date for e in epochs if e.date is not None), None)
    if first_date is None:
        raise InputError(path, "no $--RMC sentence: NMEA GGA has no date, so the track cannot be put on a clock")
    date = first_date
    day_offset = 0
    prev_tod: float | None = None
    t = np.empty(len(epochs))
    for k, e in enumerate(epochs):
        if e.date is not None:
            if e.date != date:
                date = e.date
                day_offset = 0
        elif prev_tod is not None and e.tod_s < prev_tod - 43200:
            day_offset += 1
        prev_tod = e.tod_s
        t[k] = (date + timedelta(days=day_offset)).timestamp() + e.tod_s
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        k = int(bad[0]) + 1
        raise InputError(path, "time is not after the previous epoch; expected increasing times",
                         line=epochs[k].line, field="time")
    lat = np.array([e.lat for e in epochs])
    lon = np.array([e.lon for e in epochs])
    alt = np.array([e.alt_m for e in epochs])
    hdop = np.array([e.hdop for e in epochs])
    return GeoTrack(t, lat, lon, None if np.all(np.isnan(alt)) else alt,
                    None if np.all(np.isnan(hdop)) else hdop * NMEA_UERE_M, str(path), skipped, warnings)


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
