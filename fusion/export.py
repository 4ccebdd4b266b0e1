"""``skyfix export``: a run's trajectory.csv as GPX, KML, GeoJSON, TUM, KITTI or skyfix CSV.

The run folder's trajectory.csv holds x, y in the working CRS and the same points as lat, lon (WGS84).
The working CRS is taken from, in order: the caller (``crs``), the run's trajectory.geojson (its track
feature names it), the UTM zone of the first lat/lon. Whichever it is, it must map lat/lon onto x/y
(within 1 cm), so a wrong CRS is refused rather than exported.

Times: the run's ``t`` is the sequence clock, Unix seconds (about 1.7e9) or a relative clock. GPX and
KML time stamps are UTC ISO 8601 (to the ms) of ``t + epoch_s``; without ``epoch_s`` they are written
only where ``t`` looks like Unix seconds (>= 1e8), since a relative clock has no date. TUM, GeoJSON
and CSV keep ``t`` as it is; KITTI poses have no times at all.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from fusion.core.errors import InputError, SkyfixError
from fusion.core.geodesy import WorkingFrame
from fusion.io.csvtable import read_csv
from fusion.io.geotrack import absolute_time_offset, parse_iso_time
from fusion.io.trajectory import (
    SKYFIX_COVARIANCE_COLUMNS,
    Trajectory,
    read_skyfix_csv,
    write_geojson,
    write_gpx,
    write_kitti,
    write_skyfix_csv,
    write_tum,
)

EXPORT_FORMATS = ("gpx", "kml", "geojson", "tum", "kitti", "csv")
_BY_SUFFIX = {".gpx": "gpx", ".kml": "kml", ".geojson": "geojson", ".tum": "tum", ".kitti": "kitti", ".csv": "csv"}
_WGS84_FORMATS = ("gpx", "kml", "geojson")
_GEOJSON_NAMES = {"cov_xy": "cov_xy_m2", "sigma_yaw": "sigma_yaw_rad"}
#: lat/lon and x/y of one row may differ by this much (m) in the working CRS: rounding, not another CRS
_CRS_CHECK_M = 0.01


def export_format(fmt: str | None, out: str | Path) -> str:
    """The export format: ``fmt`` (case-insensitive), else from the suffix of ``out``; SkyfixError if neither."""
    if fmt is None:
        suffix = Path(out).suffix.lower()
        if suffix not in _BY_SUFFIX:
            raise SkyfixError(f"{out}: cannot tell the export format from the suffix {suffix or '(none)'!r}; "
                              f"give --format, one of {', '.join(EXPORT_FORMATS)}")
        return _BY_SUFFIX[suffix]
    f = fmt.strip().lower()
    if f not in EXPORT_FORMATS:
        raise SkyfixError(f"unknown export format {fmt!r}; expected one of {', '.join(EXPORT_FORMATS)}")
    return f


def parse_epoch(text: str | float | None) -> float | None:
    """``--epoch``: Unix seconds, or an ISO 8601 time (UTC unless it says otherwise), of ``t = 0``."""
    if text is None or isinstance(text, (int, float)):
        return None if text is None else float(text)
    try:
        v = float(text)
    except ValueError:
        try:
            return parse_iso_time(text)
        except ValueError:
            raise InputError(None, f"expected Unix seconds or an ISO 8601 time, got {text!r}", field="epoch") from None
    if not math.isfinite(v):
        raise InputError(None, f"expected a finite number of seconds, got {text!r}", field="epoch")
    return v


def _geojson_crs(path: Path) -> str | None:
    """The CRS the run's trajectory.geojson names on its track feature, or None (a hint only: checked after)."""
    try:
        data = json.loads(path.read_text())
        for f in data.get("features", []):
            props = f.get("properties") or {}
            if props.get("kind") == "track" and isinstance(props.get("crs"), str):
                return str(props["crs"])
    except (OSError, ValueError, AttributeError, TypeError):
        return None
    return None


def run_working_frame(run: Path, traj: Trajectory, crs: str | None = None) -> WorkingFrame | None:
    """The working CRS of the run's trajectory (see the module docstring), checked against the file's
    lat/lon; None where there is neither a CRS nor lat/lon to take one from."""
    csv_path = run / "trajectory.csv"
    table = read_csv(csv_path)
    lat = table.floats("lat", optional_empty=True) if table.has("lat") else np.full(len(traj), np.nan)
    lon = table.floats("lon", optional_empty=True) if table.has("lon") else np.full(len(traj), np.nan)
    ok = np.isfinite(lat) & np.isfinite(lon)
    name = crs or _geojson_crs(run / "trajectory.geojson")
    if name is None and not np.any(ok):
        return None
    try:
        k = int(np.argmax(ok))
        wf = WorkingFrame(name) if name else WorkingFrame.utm_for(float(lon[k]), float(lat[k]))
    except ValueError as e:
        raise InputError(csv_path, f"working CRS {name!r}: {e}", field="crs") from None
    if np.any(ok):
        x, y = wf.to_xy(lon[ok], lat[ok])
        dev = float(np.max(np.hypot(x - traj.xyz[ok, 0], y - traj.xyz[ok, 1])))
        if dev > _CRS_CHECK_M:
            how = "the given" if crs else ("trajectory.geojson's" if name else "the UTM zone's")
            raise InputError(csv_path, f"lat/lon do not match x/y in {how} CRS {wf.name} (up to {dev:.3g} m apart); "
                             "expected the run's working CRS: pass it with --crs", field="crs")
    return wf


def read_run(run_dir: str | Path, crs: str | None = None) -> tuple[Trajectory, WorkingFrame | None]:
    """A run folder's trajectory.csv and its working CRS (None where unknown)."""
    run = Path(run_dir)
    if not run.is_dir():
        raise InputError(run, "not a folder; expected a run folder written by skyfix smooth, filter or fuse")
    csv_path = run / "trajectory.csv"
    if not csv_path.is_file():
        raise InputError(csv_path, "file not found; expected the run's trajectory (written by skyfix smooth, "
                         "filter or fuse)")
    traj = read_skyfix_csv(csv_path, crs=crs)
    wf = run_working_frame(run, traj, crs)
    if wf is not None:
        traj.crs = wf.name
    return traj, wf


def export_run(run_dir: str | Path, fmt: str | None, out: str | Path, *, crs: str | None = None,
               epoch_s: float | None = None, notes: list[str] | None = None) -> Path:
    """Write the run's trajectory (``run_dir``/trajectory.csv) to ``out`` as ``fmt`` (one of
    :data:`EXPORT_FORMATS`; None: from the suffix of ``out``), atomically; returns ``out``.
    ``crs``: the working CRS where the run cannot tell it; ``epoch_s``: Unix seconds of ``t = 0`` for
    GPX/KML time stamps of a relative clock. What a user should know (e.g. no time stamps) is appended
    to ``notes``."""
    fmt = export_format(fmt, out)
    out = Path(out)
    if out.is_dir():
        raise InputError(out, "is a folder; expected the name of the file to write")
    traj, wf = read_run(run_dir, crs)
    notes = notes if notes is not None else []
    if fmt in _WGS84_FORMATS and wf is None:
        raise InputError(Path(run_dir) / "trajectory.csv", f"{fmt} needs WGS84 but the file has no lat/lon and "
                         "the run names no CRS; pass the working CRS with --crs", field="lat")
    name = Path(run_dir).resolve().name
    if fmt in ("gpx", "kml"):
        timed = absolute_time_offset(traj.t, epoch_s) is not None
        if fmt == "gpx":
            write_gpx(out, traj, wf, name=name, epoch_s=epoch_s)
        else:
            from fusion.io.kml import write_kml

            timed = write_kml(out, traj, wf, name=name, epoch_s=epoch_s)
        if not timed:
            notes.append(f"no time stamps: the run's clock starts at t = {float(traj.t[0]):g} s, not Unix time; "
                         "pass --epoch (Unix seconds or ISO 8601 of t = 0) to write them")
    elif fmt == "geojson":
        # the covariance columns as per-pose properties, units in the names as write_geojson's sigma_x_m
        props = {_GEOJSON_NAMES[k]: traj.extra[k] for k in SKYFIX_COVARIANCE_COLUMNS if k in traj.extra}
        write_geojson(out, traj, wf, name=name, properties=props)
    elif fmt == "tum":
        write_tum(out, traj)
    elif fmt == "kitti":
        write_kitti(out, traj)
        notes.append("KITTI poses carry no time stamps: poses are in frame order")
    else:
        write_skyfix_csv(out, traj, wf)
    return out
