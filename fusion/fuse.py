"""``skyfix fuse``: the back end alone on files a user already has (frames.csv, gps.csv, odometry as
odometry.csv or a TUM/KITTI pose file, fixes.csv)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fusion.core.config import Config
from fusion.core.errors import InputError
from fusion.core.types import AbsoluteFix, OdometryDelta
from fusion.io.run import FrameStatus
from fusion.pipeline import RunSummary, backend_solve, causal_integrity, prepare_out, resolve_config


def fuse_files(*, frames: Path, gps: Path, odometry: Path | None, fixes: Path | None, crs: str | None,
               out: Path, online: bool = False, preset: str | Path | None = None,
               overrides: dict[str, Any] | None = None) -> RunSummary:
    """The back end alone on files a user already has (frames.csv, gps.csv, odometry, fixes)."""
    from fusion.core.geodesy import WorkingFrame
    from fusion.io.run import read_fixes_csv
    from fusion.io.sequence import read_frames_csv, read_gps_csv

    cfg = resolve_config(preset, overrides)
    fr = read_frames_csv(Path(frames))
    track = read_gps_csv(Path(gps))
    working = WorkingFrame(crs) if crs else WorkingFrame.utm_for(float(track.lon_deg[0]), float(track.lat_deg[0]))
    track.x, track.y = working.to_xy(track.lon_deg, track.lat_deg)
    g = track.fixes(cfg.gps)
    deltas: list[OdometryDelta] = []
    if odometry is not None:
        deltas = _read_any_odometry(Path(odometry), fr, cfg)
    fx: list[AbsoluteFix] = []
    statuses: list[FrameStatus] = []
    if fixes is not None:
        statuses = read_fixes_csv(Path(fixes))
        fx = [s.fix for s in statuses if s.fix is not None]
    out = Path(out)
    prepare_out(out, cfg)
    latency = None
    if online:
        from backend import filter_online

        ests, latency = filter_online(fr.frame, fr.t, g, fx, deltas, cfg.backend, estimator=cfg.online.estimator,
                                      online=cfg.online)
        report = causal_integrity(fr.frame, fr.t, ests, g, fx, deltas, cfg)
    else:
        ests, report = backend_solve(fr.frame, fr.t, g, fx, deltas, cfg)
    summary = RunSummary(out, "fuse" + (" (online)" if online else ""), len(fr), statuses, deltas, ests,
                         latency_s=latency)
    summary.integrity = report
    from fusion.io.trajectory import write_run_trajectory
    from fusion.report import write_integrity_report

    write_run_trajectory(out, ests, working)
    write_integrity_report(out, summary, title=f"skyfix {summary.mode}")
    return summary


def _read_any_odometry(path: Path, frames: Any, cfg: Config) -> list[OdometryDelta]:
    from fusion.io.csvtable import read_csv
    from fusion.io.run import read_odometry_csv

    try:
        head = read_csv(path, allow_empty=True).header
    except InputError:
        head = []
    if "frame_i" in head:
        return read_odometry_csv(path)
    from frontend.odometry.external import deltas_from_file

    return deltas_from_file(path, frames.frame, frames.t, cfg.odometry)
