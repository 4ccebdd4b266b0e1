"""Test data for camera odometry: a procedural ground texture and pinhole views of it.

The ground texture is a north-up raster, ``res_m`` metres per pixel, whose top-left pixel corner is
at world (x0, y0); pixel (col, row) has its centre at (x0 + (col + 0.5) res, y0 - (row + 0.5) res).
Views are rendered through fusion.core.camera.ground_from_pixel at 2x and area-downsampled.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fusion.core.camera import CameraMount, Intrinsics, ground_from_pixel


@dataclass
class Ground:
    image: np.ndarray  # HxW uint8
    x0: float
    y0: float
    res_m: float


def make_ground(rng: np.random.Generator, size_m: float = 160.0, res_m: float = 0.04,
                centre: tuple[float, float] = (0.0, 0.0)) -> Ground:
    n = int(round(size_m / res_m))
    acc = np.zeros((n, n), np.float32)
    for sigma, w in ((1.5, 0.5), (4.0, 0.8), (12.0, 1.0), (40.0, 1.0)):
        layer = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), sigma)
        acc += w * layer / (layer.std() + 1e-9)
    img = np.clip(128 + 28 * acc, 0, 255).astype(np.uint8)
    for _ in range(int(size_m * size_m / 40)):  # bright/dark patches and strokes: corners for the detectors
        c = tuple(int(v) for v in rng.integers(0, n, 2))
        if rng.random() < 0.5:
            cv2.circle(img, c, int(rng.integers(3, 12)), int(rng.integers(0, 256)), -1, cv2.LINE_AA)
        else:
            d = rng.integers(-25, 25, 2)
            cv2.line(img, c, (c[0] + int(d[0]), c[1] + int(d[1])), int(rng.integers(0, 256)), 3, cv2.LINE_AA)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return Ground(img, centre[0] - size_m / 2, centre[1] + size_m / 2, res_m)


def default_camera(height_m: float = 1.6) -> CameraMount:
    return CameraMount(Intrinsics.from_hfov(640, 360, 90.0), height_m)


def render(ground: Ground, camera: CameraMount, x: float, y: float, yaw: float, pitch_rad: float,
           roll_rad: float, sky: int = 200) -> np.ndarray:
    """The camera's BGR view from world (x, y) m, heading ``yaw`` rad (CCW from east)."""
    intr = camera.intrinsics
    big = intr.scaled(2.0)
    uu, vv = np.meshgrid(np.arange(big.width, dtype=np.float64), np.arange(big.height, dtype=np.float64))
    g = ground_from_pixel(big, camera.height_m, pitch_rad, roll_rad, np.stack([uu.ravel(), vv.ravel()], axis=1))
    c, s = np.cos(yaw), np.sin(yaw)
    X = x + c * g[:, 0] - s * g[:, 1]
    Y = y + s * g[:, 0] + c * g[:, 1]
    col = ((X - ground.x0) / ground.res_m - 0.5).reshape(big.height, big.width).astype(np.float32)
    row = ((ground.y0 - Y) / ground.res_m - 0.5).reshape(big.height, big.width).astype(np.float32)
    far = ~np.isfinite(col) | (np.hypot(g[:, 0], g[:, 1]).reshape(col.shape) > 60.0)
    col[far], row[far] = -10, -10
    img = cv2.remap(ground.image, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=sky)
    img[far] = sky
    img = cv2.resize(img, (intr.width, intr.height), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def arc_trajectory(n: int, step_m: float, turn_deg_per_step: float, wiggle: float = 0.0,
                   rng: np.random.Generator | None = None) -> np.ndarray:
    """(n, 3) world poses x, y, yaw: constant step, turn rate plus an optional random wiggle (deg)."""
    rng = rng or np.random.default_rng(0)
    poses = np.zeros((n, 3))
    for k in range(1, n):
        x, y, yaw = poses[k - 1]
        dyaw = np.deg2rad(turn_deg_per_step + wiggle * rng.normal())
        poses[k] = (x + step_m * np.cos(yaw), y + step_m * np.sin(yaw), yaw + dyaw)
    return poses


def relative(p_i: np.ndarray, p_j: np.ndarray) -> tuple[float, float, float]:
    """The true delta (dx, dy, dyaw) of pose j in pose i's body frame."""
    c, s = np.cos(p_i[2]), np.sin(p_i[2])
    d = p_j[:2] - p_i[:2]
    dyaw = (p_j[2] - p_i[2] + np.pi) % (2 * np.pi) - np.pi
    return float(c * d[0] + s * d[1]), float(-s * d[0] + c * d[1]), float(dyaw)
