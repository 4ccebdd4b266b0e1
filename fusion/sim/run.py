"""``simulate(out, preset, seed)``: write a v1 sequence folder of the simulated world, with its truth.

Besides the contract files (sequence.yaml, frames.csv, images/, gps.csv, aerial.tif, reference.csv,
lidar/ for the LiDAR preset) the folder holds:

- ``truth.csv``: one row per frame: ``frame,t,x,y,yaw,pitch_deg,roll_deg,height_m`` (x, y the
  camera's ground point in the working CRS, yaw rad CCW from east, the camera's true attitude);
- ``gps_truth.csv``: one row per GPS fix: ``t,x,y`` (the true position at the fix time, working CRS)
  and the error components ``bias_x,bias_y,white_x,white_y,multipath_x,multipath_y`` (m) and
  ``burst`` (1 inside a multipath burst).

Everything is written into a staged folder that replaces ``out`` whole when done.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.io.csvtable import read_csv, write_csv
from fusion.io.outdir import check_output_folder
from fusion.io.sequence import (
    Frames,
    GpsTrack,
    LidarMeta,
    Reference,
    SequenceMeta,
    staged_folder,
    write_aerial,
    write_frames_csv,
    write_gps_csv,
    write_image,
    write_kitti_bin,
    write_reference_csv,
    write_sequence_yaml,
)
from fusion.sim.gnss import GnssError, simulate_gnss_error
from fusion.sim.motion import Motion, _ou, attitude, drive_profile
from fusion.sim.presets import SimPreset, get_preset
from fusion.sim.render import Effects, FrameRenderer, render_aerial
from fusion.sim.world import World

TRUTH_COLUMNS = ("frame", "t", "x", "y", "yaw", "pitch_deg", "roll_deg", "height_m")


@dataclass
class Truth:
    """Per-frame truth: ``frame`` ids, ``t`` (s), ``x``, ``y`` (working CRS, m, the camera's ground
    point), ``yaw`` (rad, CCW from east), ``pitch_rad`` (positive down), ``roll_rad``, ``height_m``."""

    frame: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    pitch_rad: np.ndarray
    roll_rad: np.ndarray
    height_m: np.ndarray

    def __len__(self) -> int:
        return len(self.frame)


@dataclass
class GpsTruth:
    """At each GPS fix: ``t``, true ``x``, ``y`` (working CRS, m) and the simulated error parts."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    error: GnssError


@dataclass
class SimResult:
    """What :func:`simulate` wrote: the folder, the per-frame truth, the GPS truth, the world."""

    path: Path
    truth: Truth
    gps_truth: GpsTruth
    n_frames: int
    preset: SimPreset
    world: World
    seconds: float
    timings_s: dict[str, float]


#: the first frame's time (s) after the motion starts: the GNSS receiver runs before the camera, so that
#: GPS covers the frames by GPS_COVER_S at the start (as at the end)
FIRST_FRAME_S = 2.5
GPS_COVER_S = 2.0


def _frame_times(pr: SimPreset, n: int, t_max: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Frame ids and times (s from the motion start): nominal rate, jitter, dropped frames."""
    t = FIRST_FRAME_S + np.arange(n) / pr.frame_rate_hz
    t = t + rng.uniform(-pr.frame_jitter_s, pr.frame_jitter_s, n)
    ids = np.arange(n)
    keep = rng.random(n) >= pr.drop_prob
    keep[0] = True
    keep &= t < t_max - 0.5
    return ids[keep], t[keep]


@dataclass(frozen=True)
class CameraDraws:
    """One sequence's draws of the camera's imperfections (:class:`SimPreset` ``lens_blur_px``,
    ``far_blur_px_per_m``, ``noise_sigma``, ``frame_jpeg``, ``height_error_max``), from a random stream
    of their own so that a preset without them keeps its numbers."""

    lens_blur_px: float
    far_blur_px_per_m: float
    noise_sigma: float
    frame_jpeg: int
    height_error: float

    @classmethod
    def draw(cls, pr: SimPreset, seed: int) -> CameraDraws:
        r = np.random.default_rng([seed, 17])
        return cls(float(r.uniform(*pr.lens_blur_px)), float(r.uniform(*pr.far_blur_px_per_m)),
                   float(r.uniform(*pr.noise_sigma)), int(r.integers(pr.frame_jpeg[0], pr.frame_jpeg[1] + 1)),
                   float(pr.height_error + r.uniform(-1.0, 1.0) * pr.height_error_max))


@dataclass
class SimPlan:
    """Everything of a simulated sequence except the rendered images and scans (cheap to make):
    the preset, the world, the fine motion, the frame truth, the GPS truth and the noisy track
    (``gps``: lat/lon and x/y in the working CRS), the camera, and ``t_rel`` (frame times in s from
    the motion start) with ``epoch`` (the sequence clock at the motion start), and the camera's
    imperfections (``camera``: its blur, noise, JPEG quality and how far sequence.yaml's height is off)."""

    preset: SimPreset
    seed: int
    world: World
    motion: Motion
    truth: Truth
    gps_truth: GpsTruth
    gps: GpsTrack
    intrinsics: Intrinsics
    meta: SequenceMeta
    t_rel: np.ndarray
    epoch: float
    camera: CameraDraws


def plan_sequence(preset: str = "demo", seed: int = 0, **overrides: object) -> SimPlan:
    """The world, motion, truth and GPS of ``simulate(out, preset, seed, **overrides)``, without
    rendering or writing anything (the same numbers: simulate calls this)."""
    pr = get_preset(preset).with_overrides(**overrides)
    rng_world = np.random.default_rng([seed, 11])
    rng_motion = np.random.default_rng([seed, 12])
    rng_gps = np.random.default_rng([seed, 13])

    n_req = int(rng_world.integers(pr.n_frames[0], pr.n_frames[1] + 1))
    # the route is as long as this draw of the frame count needs (so short drives still turn)
    world = World.generate(replace(pr, n_frames=(n_req, n_req)), rng_world)
    duration = FIRST_FRAME_S + n_req / pr.frame_rate_hz + 3.0
    motion = drive_profile(world, duration, pr.speed_mps, pr.stop_prob, rng_motion)
    att = attitude(pr.platform, motion.t, motion, rng_motion, pr.mount_pitch_deg)
    ids, t_rel = _frame_times(pr, n_req, float(motion.t[-1]), rng_motion)

    # --- per-frame truth ---
    xy_l, yaw_path = motion.interp(t_rel)
    yaw = (yaw_path + np.interp(t_rel, motion.t, att.yaw_off) + np.pi) % (2 * np.pi) - np.pi
    pitch = np.interp(t_rel, motion.t, att.pitch)
    roll = np.interp(t_rel, motion.t, att.roll)
    height = np.interp(t_rel, motion.t, att.height)
    epoch = pr.t0_s + float(np.random.default_rng([seed, 16]).uniform(0, 30 * 86400))
    t_abs = epoch + t_rel
    xy_m = world.to_map(xy_l)
    truth = Truth(ids.astype(np.int64), t_abs, xy_m[:, 0], xy_m[:, 1], yaw, pitch, roll, height)

    # --- GPS on its own clock ---
    gps_t_rel, gps_truth, gps = _gps(pr, world, motion, t_rel, rng_gps)
    gps_truth.t = epoch + gps_t_rel
    gps.t = epoch + gps_t_rel
    wf = WorkingFrame(pr.crs)
    gps.lon_deg, gps.lat_deg = wf.to_lonlat(gps.x, gps.y)

    intr = Intrinsics.from_hfov(pr.width, pr.height, pr.hfov_deg, pr.distortion)
    nominal_h = 2.0 if pr.platform == "helmet" else 1.65
    cam = CameraDraws.draw(pr, seed)
    mount = CameraMount(intr, nominal_h * (1.0 + cam.height_error), float(np.rad2deg(pitch.mean())) if pr.known_mount else None,
                        float(np.rad2deg(roll.mean())) if pr.known_mount else None, (0.0, 0.0, 0.0))
    meta = SequenceMeta(f"sim-{pr.name}-seed{seed}", mount, pr.crs, LidarMeta() if pr.lidar else None)
    return SimPlan(pr, seed, world, motion, truth, gps_truth, gps, intr, meta, t_rel, epoch, cam)


def simulate(out: Path | str, preset: str = "demo", seed: int = 0, *,
             progress: Callable[[int, int], None] | None = None, force: bool = False,
             **overrides: object) -> SimResult:
    """Generate a world for ``preset`` (a name in :data:`fusion.sim.PRESETS`, fields replaced by
    ``overrides``) from ``seed`` and write its sequence folder to ``out``. ``progress(done, total)``
    is called after each frame. ``out`` must be new or empty; ``force`` replaces a previous skyfix output
    (:func:`fusion.io.outdir.staged_folder`). Returns a :class:`SimResult`."""
    t_start = time.perf_counter()
    out = check_output_folder(out, force=force)  # refused before the world is built, not after
    timings: dict[str, float] = {}
    tick = time.perf_counter()
    plan = plan_sequence(preset, seed, **overrides)
    pr, world, motion, truth, intr, meta = plan.preset, plan.world, plan.motion, plan.truth, plan.intrinsics, plan.meta
    cam = plan.camera
    rng_img = np.random.default_rng([seed, 14])
    rng_lidar = np.random.default_rng([seed, 15])
    ids, t_rel = truth.frame, plan.t_rel
    xy_m = np.stack([truth.x, truth.y], 1)
    xy_l = world.to_local(truth.x, truth.y)
    yaw, pitch, roll, height = truth.yaw, truth.pitch_rad, truth.roll_rad, truth.height_m
    ext = pr.image_format.lower().lstrip(".")
    image_rel = [f"images/{int(f):06d}.{ext}" for f in ids]
    lidar_rel = [f"lidar/{int(f):06d}.bin" for f in ids] if pr.lidar else None
    timings["world_motion_gps"] = time.perf_counter() - tick
    with staged_folder(out, force=force, command="simulate") as tmp:
        tick = time.perf_counter()
        write_sequence_yaml(tmp, meta)
        write_frames_csv(tmp, Frames(ids.astype(np.int64), truth.t, image_rel, lidar_rel))
        write_gps_csv(tmp, plan.gps)
        write_reference_csv(tmp, Reference(truth.t, xy_m[:, 0], xy_m[:, 1]))
        _write_truth(tmp, truth)
        _write_gps_truth(tmp, plan.gps_truth)
        mg = pr.aerial_margin_m
        bounds = (float(truth.x.min() - mg), float(truth.y.min() - mg), float(truth.x.max() + mg),
                  float(truth.y.max() + mg))
        ortho = render_aerial(world, pr.aerial_gsd_m, jpeg_quality=pr.aerial_jpeg, bounds_map=bounds)
        timings["aerial_render"] = time.perf_counter() - tick
        tick = time.perf_counter()
        write_aerial(tmp, ortho, "tif")
        del ortho
        timings["aerial_write"] = time.perf_counter() - tick
        t_img = t_lidar = 0.0
        n = len(ids)
        renderer = FrameRenderer(world, intr, gsd_m=pr.ground_gsd_m) if pr.write_images else None
        gain = np.exp(0.12 * _ou(rng_img, max(n, 2), 1.0 / pr.frame_rate_hz, 1.0, 8.0))[:n]
        speed = np.interp(t_rel, motion.t, motion.speed)
        caster = None
        if pr.lidar:
            from fusion.sim.lidar import LidarCaster

            caster = LidarCaster(world, pr.lidar_beams, pr.lidar_azimuth_steps)
        for k in range(n):
            tick = time.perf_counter()
            if renderer is not None:
                fx = Effects(gain=float(gain[k]), vignette=0.25,
                             blur_px=float(np.clip(speed[k] / 5.0 * rng_img.uniform(0, 3.0), 0, 6)),
                             blur_angle_rad=float(np.pi / 2 + rng_img.normal(0, 0.3)), noise_sigma=cam.noise_sigma,
                             lens_blur_px=cam.lens_blur_px, far_blur_px_per_m=cam.far_blur_px_per_m,
                             far_blur_from_m=pr.far_blur_from_m, far_blur_max_px=pr.far_blur_max_px)
                img = renderer.render(float(xy_m[k, 0]), float(xy_m[k, 1]), float(yaw[k]), float(pitch[k]),
                                      float(roll[k]), float(height[k]), fx, rng_img)
                write_image(tmp, image_rel[k], img, jpeg_quality=cam.frame_jpeg)
            t_img += time.perf_counter() - tick
            tick = time.perf_counter()
            if caster is not None and lidar_rel is not None:
                pts = caster.scan(xy_l[k], float(yaw[k]), float(height[k]), rng_lidar)
                write_kitti_bin(tmp, lidar_rel[k], pts)
            t_lidar += time.perf_counter() - tick
            if progress is not None:
                progress(k + 1, n)
        timings["frames"] = t_img
        timings["lidar"] = t_lidar
    return SimResult(out, truth, plan.gps_truth, len(ids), pr, world, time.perf_counter() - t_start, timings)


def _gps(pr: SimPreset, world: World, motion: Motion, t_frames: np.ndarray,
         rng: np.random.Generator) -> tuple[np.ndarray, GpsTruth, GpsTrack]:
    """GPS fix times (s from the motion start, 1/rate steps with a random phase, covering the frames
    by two seconds at each end), their truth and the noisy track (x, y filled; lat/lon later)."""
    step = 1.0 / pr.gps_rate_hz
    phase = float(rng.uniform(0.1, 0.9)) * step
    t0 = max(float(t_frames[0]) - GPS_COVER_S, 0.0)
    t1 = min(float(t_frames[-1]) + GPS_COVER_S, float(motion.t[-1]))
    t = np.arange(np.floor(t0 / step) * step + phase, t1, step)
    t = t[t >= 0]
    xy_l, _ = motion.interp(t)
    s = np.interp(t, motion.t, motion.s)
    lo, hi = pr.gps_bias_rms_m
    err = simulate_gnss_error(t, world.urban_at(s), rng, bias_rms_m=float(rng.uniform(lo, hi)), tau_s=pr.gps_bias_tau_s,
                              white_m=pr.gps_white_m, per_min=pr.multipath_per_min, burst_m=pr.multipath_m)
    true_m = world.to_map(xy_l)
    noisy = true_m + err.total
    alt = 519.0 + 3.0 * np.cumsum(rng.normal(0, 0.05, len(t))) + rng.normal(0, 1.5, len(t))
    track = GpsTrack(t.copy(), np.zeros(len(t)), np.zeros(len(t)), alt, err.sigma_h.copy(), noisy[:, 0].copy(),
                     noisy[:, 1].copy())
    return t, GpsTruth(t.copy(), true_m[:, 0], true_m[:, 1], err), track


def _write_truth(root: Path, tr: Truth) -> None:
    rows = [[int(tr.frame[k]), float(tr.t[k]), float(tr.x[k]), float(tr.y[k]), float(tr.yaw[k]),
             float(np.rad2deg(tr.pitch_rad[k])), float(np.rad2deg(tr.roll_rad[k])), float(tr.height_m[k])]
            for k in range(len(tr))]
    write_csv(root / "truth.csv", TRUTH_COLUMNS, rows)


def _write_gps_truth(root: Path, g: GpsTruth) -> None:
    e = g.error
    rows = [[float(g.t[k]), float(g.x[k]), float(g.y[k]), float(e.bias[k, 0]), float(e.bias[k, 1]),
             float(e.white[k, 0]), float(e.white[k, 1]), float(e.multipath[k, 0]), float(e.multipath[k, 1]),
             int(e.burst[k])] for k in range(len(g.t))]
    write_csv(root / "gps_truth.csv", ("t", "x", "y", "bias_x", "bias_y", "white_x", "white_y", "multipath_x",
                                       "multipath_y", "burst"), rows)


def load_truth(seq_root: Path | str) -> Truth:
    """Read ``truth.csv`` of a simulated sequence; InputError naming the file when absent or bad."""
    path = Path(seq_root) / "truth.csv"
    if not path.exists():
        raise InputError(path, "file not found (truth.csv is written by fusion.sim.simulate)")
    tab = read_csv(path, required=TRUTH_COLUMNS)
    return Truth(tab.ints("frame"), tab.floats("t"), tab.floats("x"), tab.floats("y"), tab.floats("yaw"),
                 np.deg2rad(tab.floats("pitch_deg")), np.deg2rad(tab.floats("roll_deg")), tab.floats("height_m"))


def load_gps_truth(seq_root: Path | str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, x, y) of ``gps_truth.csv``: the true position at each GPS fix time (working CRS, m)."""
    path = Path(seq_root) / "gps_truth.csv"
    if not path.exists():
        raise InputError(path, "file not found (gps_truth.csv is written by fusion.sim.simulate)")
    tab = read_csv(path, required=("t", "x", "y"))
    return tab.floats("t"), tab.floats("x"), tab.floats("y")


__all__ = ["CameraDraws", "SimPlan", "plan_sequence", "SimResult", "Truth", "GpsTruth", "simulate", "load_truth", "load_gps_truth"]
