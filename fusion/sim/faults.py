"""Faults injected into a run's measurements, for the integrity tests and benchmarks/bench_integrity.py.

Each function returns a changed copy and never touches its input; randomness only through ``rng``. The
injected truth (which pairs, which fixes) is returned beside the data so a test can check that the run
named them.

- :func:`odometry_outliers`: a share of the pairs moved by 2-6 m in a random direction, their small
  covariances kept (a fallback source that is wrong and sure of itself).
- :func:`odometry_scale`: the steps of a stretch of frames scaled (a wrong camera height, a zoom).
- :func:`odometry_frozen`: zero motion over a stretch of frames with the source's usual small covariance
  (what a frozen feed gives the odometry); :func:`frozen_sequence` makes the same fault in the images.
- :func:`gps_jump`: one fix moved far away; :func:`gps_burst`: the fixes of a time span shifted together.
- :func:`kitti_camera_poses`: a sequence's true trajectory written as a KITTI pose file in the camera frame
  (x right, y down, z forward), the frame KITTI's benchmark uses.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np

from fusion.core.types import GpsFix, OdometryDelta


def odometry_outliers(odo: list[OdometryDelta], rng: np.random.Generator, share: float = 0.1,
                      error_m: tuple[float, float] = (2.0, 6.0)) -> tuple[list[OdometryDelta], list[int]]:
    """``share`` of the pairs moved by ``error_m`` (uniform) metres in a random direction, covariance kept.
    Returns the deltas and the frame_j of every changed pair."""
    out = list(odo)
    n = max(1, int(round(share * len(odo))))
    picked = sorted(int(k) for k in rng.choice(len(odo), size=min(n, len(odo)), replace=False))
    for k in picked:
        d = odo[k]
        e, a = float(rng.uniform(*error_m)), float(rng.uniform(-math.pi, math.pi))
        out[k] = replace(d, dx=d.dx + e * math.cos(a), dy=d.dy + e * math.sin(a))
    return out, [odo[k].frame_j for k in picked]


def odometry_scale(odo: list[OdometryDelta], first_frame: int, n_frames: int = 30,
                   scale: float = 1.2) -> tuple[list[OdometryDelta], list[int]]:
    """The steps of the pairs ending in frames ``first_frame`` .. ``first_frame + n_frames - 1`` (ids)
    multiplied by ``scale``; covariance kept."""
    out, hit = [], []
    for d in odo:
        if first_frame <= d.frame_j < first_frame + n_frames:
            out.append(replace(d, dx=d.dx * scale, dy=d.dy * scale))
            hit.append(d.frame_j)
        else:
            out.append(d)
    return out, hit


def odometry_frozen(odo: list[OdometryDelta], first_frame: int, n_frames: int = 40,
                    sigma_m: float = 0.03, sigma_yaw_rad: float = 0.002) -> tuple[list[OdometryDelta], list[int]]:
    """Zero motion with sigmas ``sigma_m`` / ``sigma_yaw_rad`` for the pairs ending in the ``n_frames``
    frames from ``first_frame`` on (ids), as a camera whose image does not change reports it."""
    cov = np.diag([sigma_m**2, sigma_m**2, sigma_yaw_rad**2])
    out, hit = [], []
    for d in odo:
        if first_frame < d.frame_j <= first_frame + n_frames:
            out.append(replace(d, dx=0.0, dy=0.0, dyaw=0.0, cov=cov))
            hit.append(d.frame_j)
        else:
            out.append(d)
    return out, hit


def gps_jump(gps: list[GpsFix], index: int, distance_m: float = 500.0, angle_rad: float = 0.7) -> list[GpsFix]:
    """Fix ``index`` (time order) moved ``distance_m`` in the direction ``angle_rad`` (CCW from east)."""
    out = sorted(gps, key=lambda g: g.t)
    g = out[index]
    out[index] = replace(g, x=g.x + distance_m * math.cos(angle_rad), y=g.y + distance_m * math.sin(angle_rad))
    return out


def gps_burst(gps: list[GpsFix], t0: float, duration_s: float = 10.0, offset_m: float = 15.0,
              angle_rad: float = 2.0, ramp_s: float = 0.0) -> tuple[list[GpsFix], list[int]]:
    """Every fix with ``t0 <= t < t0 + duration_s`` shifted by ``offset_m`` in the direction ``angle_rad``
    (multipath that moves the receiver's solution as a whole); with ``ramp_s`` the shift grows linearly
    over the burst's first ``ramp_s`` seconds and falls over its last, as a receiver's filter lets it in
    and out. Returns the fixes and the changed indices (time order)."""
    out = sorted(gps, key=lambda g: g.t)
    hit = []
    for k, g in enumerate(out):
        if t0 <= g.t < t0 + duration_s:
            edge = min(g.t - t0, t0 + duration_s - g.t)
            m = offset_m * (min(1.0, edge / ramp_s) if ramp_s > 0 else 1.0)
            out[k] = replace(g, x=g.x + m * math.cos(angle_rad), y=g.y + m * math.sin(angle_rad))
            hit.append(k)
    return out, hit


def _linked_copy(src: Path, dst: Path) -> None:
    """``src`` copied to ``dst`` (replaced) by hard links: the images and the orthophoto are not copied; the
    files a fault rewrites are written whole under a new name (atomically), never modified in place."""
    if dst.exists():
        shutil.rmtree(dst)
    try:
        shutil.copytree(src, dst, copy_function=os.link)
    except OSError:
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst)


def wrong_height_sequence(src: Path | str, dst: Path | str, factor: float) -> Path:
    """A copy of the sequence folder ``src`` at ``dst`` whose sequence.yaml gives the camera height times
    ``factor`` (a mount measured wrongly; the images are the same drive). Returns ``dst``."""
    from dataclasses import replace

    from fusion.io.sequence import load_sequence, write_sequence_yaml

    src, dst = Path(src), Path(dst)
    _linked_copy(src, dst)
    meta = load_sequence(dst).meta
    write_sequence_yaml(dst, replace(meta, camera=replace(meta.camera, height_m=meta.camera.height_m * factor)))
    return dst


def frozen_sequence(src: Path | str, dst: Path | str, first_frame: int, n_frames: int = 40) -> list[int]:
    """A copy of the sequence folder ``src`` at ``dst`` whose frames after ``first_frame`` (id), for
    ``n_frames`` frames, show ``first_frame``'s image (frames.csv names it again: a frozen feed). The other
    files are copied. Returns the frozen frames' ids."""
    from fusion.io.csvtable import read_csv, write_csv

    src, dst = Path(src), Path(dst)
    _linked_copy(src, dst)
    tab = read_csv(src / "frames.csv", required=("frame", "t"))
    ids = tab.ints("frame")
    cols = list(tab.header)
    rows = [list(r) + [""] * (len(cols) - len(r)) for r in tab.rows]
    ci = cols.index("image") if "image" in cols else None
    if ci is None:
        cols = cols + ["image"]
        for k, r in enumerate(rows):
            r.append(f"images/{int(ids[k]):06d}.png")
        ci = len(cols) - 1
    k0 = int(np.searchsorted(ids, first_frame))
    frozen = []
    for k in range(k0 + 1, min(k0 + 1 + n_frames, len(ids))):
        rows[k][ci] = rows[k0][ci]
        frozen.append(int(ids[k]))
    write_csv(dst / "frames.csv", cols, rows)
    return frozen


def kitti_camera_poses(t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, path: Path | str) -> Path:
    """Write the planar trajectory (working CRS m, yaw CCW from east) as a KITTI pose file: per row the
    3x4 pose of the camera frame (x right, y down, z forward) in the first frame's camera frame."""
    path = Path(path)
    # body (x forward, y left, z up) -> camera: x_c = -y_b, y_c = -z_b, z_c = x_b
    R_cb = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    c0, s0 = math.cos(yaw[0]), math.sin(yaw[0])
    lines = []
    for k in range(len(t)):
        dx, dy = x[k] - x[0], y[k] - y[0]
        pb = np.array([c0 * dx + s0 * dy, -s0 * dx + c0 * dy, 0.0])  # in body frame 0
        a = yaw[k] - yaw[0]
        Rb = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
        Rc = R_cb @ Rb @ R_cb.T
        pc = R_cb @ pb
        T = np.hstack([Rc, pc[:, None]])
        lines.append(" ".join(f"{v:.9e}" for v in T.ravel()))
    path.write_text("\n".join(lines) + "\n")
    return path
