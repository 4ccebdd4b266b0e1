"""``skyfix fuse``: the back end alone on files a user already has (frames.csv, gps.csv, odometry as
odometry.csv or a TUM/KITTI pose file, fixes.csv), with the same run outputs as ``skyfix smooth``."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fusion.core.config import Config
from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.core.types import AbsoluteFix, OdometryDelta
from fusion.io.run import FrameStatus
from fusion.io.sequence import Frames, GpsTrack, Reference
from fusion.pipeline import (
    RunSummary,
    backend_solve,
    causal_integrity,
    prepare_out,
    resolve_config,
    write_run_outputs,
)


@dataclass(frozen=True)
class _Meta:
    name: str


@dataclass
class FuseInputs:
    """The user's files in the shape of a loaded sequence, as far as the run's report reads one
    (:func:`fusion.pipeline.write_run_outputs`): no images and no orthophoto."""

    root: Path
    meta: _Meta
    frames: Frames
    gps: GpsTrack
    working: WorkingFrame
    reference: Reference | None = None
    aerial_path: Path | None = None


def read_reference_any(path: Path, working: WorkingFrame, frames: Frames) -> Reference:
    """Ground truth from a reference.csv or any file :func:`fusion.io.trajectory.read_trajectory` reads,
    in ``working``; it must have times on the frames' clock (KITTI poses have none)."""
    from fusion.io.trajectory import read_trajectory

    tr = read_trajectory(path, crs=working.name)
    if tr.t_is_index:
        raise InputError(path, "has no time stamps (KITTI poses); expected a reference with times on the "
                         "frames' clock, e.g. reference.csv (t,lat,lon or t,easting,northing) or TUM")
    f0, f1 = float(frames.t[0]), float(frames.t[-1])
    if float(tr.t[-1]) < f0 or float(tr.t[0]) > f1:
        raise InputError(path, f"times [{tr.t[0]:.3f}, {tr.t[-1]:.3f}] s do not overlap the frames' "
                         f"[{f0:.3f}, {f1:.3f}] s; expected the same clock (seconds)", field="t")
    return Reference(tr.t, tr.xyz[:, 0].copy(), tr.xyz[:, 1].copy(), working.name)


def fuse_files(*, frames: Path, gps: Path, odometry: Path | None, fixes: Path | None, crs: str | None,
               out: Path, online: bool = False, preset: str | Path | None = None,
               overrides: dict[str, Any] | None = None, reference: Path | None = None,
               frame: str | None = None) -> RunSummary:
    """The back end alone on files a user already has (frames.csv, gps.csv, odometry, fixes). Writes
    the run folder ``out`` as ``skyfix smooth`` does: trajectory files and, with ``reference`` (a
    reference.csv or any trajectory file with times), metrics.json, report.md and the plots. ``frame``:
    the convention of a pose file given as ``odometry`` (body, camera or auto; default the config's
    ``odometry.external_frame``)."""
    from fusion.io.run import read_fixes_csv
    from fusion.io.sequence import read_frames_csv, read_gps_csv

    if frame is not None:
        overrides = {**(overrides or {})}
        overrides["odometry"] = {**overrides.get("odometry", {}), "external_frame": frame}
    cfg = resolve_config(preset, overrides)
    fr = read_frames_csv(Path(frames))
    track = read_gps_csv(Path(gps))
    working = WorkingFrame(crs) if crs else WorkingFrame.utm_for(float(track.lon_deg[0]), float(track.lat_deg[0]))
    track.x, track.y = working.to_xy(track.lon_deg, track.lat_deg)
    ref = read_reference_any(Path(reference), working, fr) if reference is not None else None
    g = track.fixes(cfg.gps)
    deltas: list[OdometryDelta] = []
    notes: list[str] = []
    if odometry is not None:
        deltas = _read_any_odometry(Path(odometry), fr, cfg, notes)
        _check_known_frames(Path(odometry), Path(frames), fr, [("frame_i", d.frame_i) for d in deltas],
                            [("frame_j", d.frame_j) for d in deltas])
    fx: list[AbsoluteFix] = []
    statuses: list[FrameStatus] = []
    if fixes is not None:
        statuses = read_fixes_csv(Path(fixes))
        _check_known_frames(Path(fixes), Path(frames), fr, [("frame", s.frame) for s in statuses])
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
                         latency_s=latency, notes=notes)
    summary.integrity = report
    root = Path(frames).resolve().parent
    inputs = FuseInputs(root, _Meta(root.name), fr, track, working, ref)
    write_run_outputs(out, inputs, summary, cfg)
    return summary


def _check_known_frames(path: Path, frames_path: Path, frames: Frames, *columns: list[tuple[str, int]]) -> None:
    """Every frame id a run file names is one of frames.csv's; else an InputError naming the file and
    its line (the back end would only say that some frame is missing)."""
    from fusion.io.csvtable import read_csv

    known = {int(f) for f in frames.frame}
    for col in columns:
        for k, (name, fid) in enumerate(col):
            if fid not in known:
                table = read_csv(path, allow_empty=True)
                line = table.lines[k] if k < len(table.lines) and table.has(name) else None
                raise InputError(path, f"frame {fid} is not in {frames_path.name} ({len(known)} frames, ids "
                                 f"{min(known)} .. {max(known)}); expected the frames of {frames_path}",
                                 line=line, field=name)


def _read_any_odometry(path: Path, frames: Any, cfg: Config, notes: list[str]) -> list[OdometryDelta]:
    from fusion.io.csvtable import read_csv
    from fusion.io.run import read_odometry_csv

    try:
        head = read_csv(path, allow_empty=True).header
    except InputError:
        head = []
    if "frame_i" in head:
        return read_odometry_csv(path)
    from frontend.odometry.external import deltas_from_file

    return deltas_from_file(path, frames.frame, frames.t, cfg.odometry, notes=notes)
