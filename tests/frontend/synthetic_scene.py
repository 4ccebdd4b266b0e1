"""A small synthetic street world for front-end tests and benchmarks (until/besides fusion.sim).

One painted-marking layout (a curved two-lane road, solid edge lines, 3 m / 6 m centre dashes,
zebra crossings, stop lines, curbs, manholes) rendered twice with different texture noise,
lighting, blur and clutter: an *aerial* rendition (the orthophoto, north-up, ``aerial_gsd_m``) and a
*ground* rendition that a pinhole camera on the vehicle sees. Map coordinates: metres, x east,
y north, offset by a UTM-like origin so that large coordinates are exercised.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fusion.core.camera import CameraMount, Intrinsics, ground_from_pixel
from fusion.core.raster import Orthophoto, RasterGeoref

ORIGIN = (690_000.0, 5_335_000.0)


@dataclass
class World:
    ortho: Orthophoto
    ground: np.ndarray  # HxW uint8 grey, the ground rendition on ``ground_georef``
    ground_georef: RasterGeoref
    path_xy: np.ndarray  # (N, 2) right-lane centreline, map m, ~0.25 m spacing
    path_yaw: np.ndarray  # (N,) rad


def _polyline(size_m: float, rng: np.random.Generator) -> np.ndarray:
    """Road centreline (N, 2) in local metres: an S-curve across the square."""
    s = np.linspace(0.12, 0.88, 600) * size_m
    amp = size_m * 0.12
    phase = rng.uniform(0, 2 * np.pi)
    y = size_m / 2 + amp * np.sin(2 * np.pi * s / (size_m * 0.9) + phase)
    return np.stack([s, y], axis=1)


def _resample(line: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    t = np.arange(0, s[-1], step)
    return np.stack([np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])], axis=1)


def _normals(line: np.ndarray) -> np.ndarray:
    d = np.gradient(line, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.stack([-d[:, 1], d[:, 0]], axis=1)  # left normal


def _paint(size_m: float, gsd: float, line: np.ndarray, rng: np.random.Generator, layout_seed: int,
           aerial: bool) -> np.ndarray:
    """Render the layout on a north-up raster (rows = north at top) as float32 grey."""
    n = int(round(size_m / gsd))
    lay = np.random.default_rng(layout_seed)

    def px(xy: np.ndarray) -> np.ndarray:
        return np.stack([xy[:, 0] / gsd - 0.5, (size_m - xy[:, 1]) / gsd - 0.5], axis=1)

    def draw(xy: np.ndarray, value: float, width_m: float) -> None:
        pts = np.round(px(xy) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, value, max(1, int(round(width_m / gsd))), cv2.LINE_AA, shift=4)

    img = np.full((n, n), 120.0, np.float32)  # sidewalk / verge
    # verge texture: large blobs (grass, paving) shared by both views
    blobs = cv2.resize(lay.normal(0, 18, (n // 40 + 1, n // 40 + 1)).astype(np.float32), (n, n),
                       interpolation=cv2.INTER_CUBIC)
    img += blobs
    nrm = _normals(line)
    draw(line, 70.0, 8.6)  # asphalt incl. curbs
    for side in (-1, 1):
        draw(line + side * 4.4 * nrm, 165.0, 0.25)  # curb stones
        draw(line + side * 3.6 * nrm, 225.0, 0.15)  # solid edge line
    # dashed centre line (3 m dash, 6 m gap), a fixed phase
    fine = _resample(line, 0.05)
    s = np.arange(len(fine)) * 0.05
    on = (s % 9.0) < 3.0
    idx = np.flatnonzero(np.diff(on.astype(int)) != 0) + 1
    for seg in np.split(np.arange(len(fine)), idx):
        if on[seg[0]] and len(seg) > 1:
            draw(fine[seg], 225.0, 0.12)
    # zebra crossings and stop lines at a few places along the road
    for k in lay.choice(np.arange(60, len(fine) - 60, 1), size=3, replace=False):
        c, t = fine[k], np.gradient(fine, axis=0)[k]
        t = t / np.linalg.norm(t)
        nn = np.array([-t[1], t[0]])
        for j in range(-3, 4):
            a = c + (j * 1.0 - 0.25) * nn
            b = c + (j * 1.0 + 0.25) * nn
            quad = np.array([a - 1.5 * t, b - 1.5 * t, b + 1.5 * t, a + 1.5 * t])
            cv2.fillPoly(img, [np.round(px(quad) * 16).astype(np.int32)], 225.0, cv2.LINE_AA, shift=4)
        stop = np.array([c - 3.5 * t + 0.2 * nn, c - 3.5 * t - 3.4 * nn])
        draw(stop, 225.0, 0.4)
    # manholes / patches on the asphalt
    for k in lay.choice(np.arange(1, len(fine) - 2), size=25, replace=False):
        c = fine[k] + lay.uniform(-3, 3) * _normals(fine[k - 1:k + 2])[1]
        cv2.circle(img, tuple(int(v) for v in np.round(px(c[None])[0] * 16)), int(0.35 / gsd * 16), 40.0, -1,
                   cv2.LINE_AA, shift=4)
    # view-specific: lighting, clutter (cars/shadows from above; other stains from the ground), noise
    yy, xx = np.mgrid[0:n, 0:n].astype(np.float32) / n
    if aerial:
        img = img * (0.85 + 0.3 * xx) + 10 * yy
        for k in rng.choice(np.arange(1, len(fine) - 2), size=6, replace=False):
            c = fine[k] + rng.uniform(-2.0, 2.0) * _normals(fine[k - 1:k + 2])[1]
            t = np.gradient(fine, axis=0)[k]
            t = t / np.linalg.norm(t)
            nn = np.array([-t[1], t[0]])
            quad = np.array([c - 2.2 * t - 0.9 * nn, c - 2.2 * t + 0.9 * nn, c + 2.2 * t + 0.9 * nn,
                             c + 2.2 * t - 0.9 * nn])
            cv2.fillPoly(img, [np.round(px(quad) * 16).astype(np.int32)], float(rng.uniform(20, 200)),
                         cv2.LINE_AA, shift=4)
        img += rng.normal(0, 8, img.shape).astype(np.float32)
        img = cv2.GaussianBlur(img, (0, 0), 0.6 / (gsd / 0.05))
    else:
        img = img * (1.1 - 0.2 * yy) - 5
        for _ in range(30):
            c = fine[rng.integers(len(fine))] + rng.normal(0, 3, 2)
            cv2.circle(img, tuple(int(v) for v in np.round(px(c[None])[0])), int(rng.uniform(0.2, 0.8) / gsd),
                       float(rng.uniform(50, 110)), -1)
        img += rng.normal(0, 10, img.shape).astype(np.float32)
        img = cv2.GaussianBlur(img, (0, 0), 1.0)
    return np.clip(img, 0, 255)


def make_world(seed: int = 0, size_m: float = 160.0, aerial_gsd_m: float = 0.15, ground_gsd_m: float = 0.05) -> World:
    """The world for ``seed``: its orthophoto (BGR, north-up, UTM-like origin) and ground texture."""
    rng = np.random.default_rng(seed)
    line = _polyline(size_m, rng)
    aerial = _paint(size_m, aerial_gsd_m, line, rng, seed + 1000, aerial=True)
    ground = _paint(size_m, ground_gsd_m, line, rng, seed + 1000, aerial=False)
    x0, y0 = ORIGIN
    na = aerial.shape[0]
    georef = RasterGeoref.north_up(x0, y0 + size_m, aerial_gsd_m, na, na, "EPSG:32632")
    a8 = aerial.astype(np.uint8)
    bgr = np.dstack([a8, a8, np.clip(aerial * 1.05, 0, 255).astype(np.uint8)])
    ortho = Orthophoto(bgr, georef, np.ones((na, na), bool), "synthetic")
    ng = ground.shape[0]
    ggeo = RasterGeoref.north_up(x0, y0 + size_m, ground_gsd_m, ng, ng, "EPSG:32632")
    fine = _resample(line, 0.25)
    lane = fine - 1.8 * _normals(fine)  # drive in the right lane
    d = np.gradient(lane, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    return World(ortho, ground.astype(np.uint8), ggeo, lane + np.array(ORIGIN), yaw)


def default_camera(width: int = 960, height: int = 540, hfov_deg: float = 90.0, height_m: float = 1.6,
                   pitch_deg: float = 12.0, roll_deg: float = 0.0) -> CameraMount:
    return CameraMount(Intrinsics.from_hfov(width, height, hfov_deg), height_m, pitch_deg, roll_deg)


def render_camera(world: World, camera: CameraMount, x: float, y: float, yaw: float, pitch_rad: float,
                  roll_rad: float, sky: int = 200) -> np.ndarray:
    """The camera's BGR image of the ground rendition from the pose (map m, rad)."""
    intr = camera.intrinsics
    uu, vv = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    g = ground_from_pixel(intr, camera.height_m, pitch_rad, roll_rad, np.stack([uu.ravel(), vv.ravel()], axis=1))
    c, s = np.cos(yaw), np.sin(yaw)
    wx = x + c * g[:, 0] - s * g[:, 1]
    wy = y + s * g[:, 0] + c * g[:, 1]
    uv = world.ground_georef.px_from_map(np.stack([wx, wy], axis=1))
    far = ~np.isfinite(g[:, 0]) | (np.hypot(g[:, 0], g[:, 1]) > 80)
    uv[far] = -10
    mu = uv[:, 0].reshape(intr.height, intr.width).astype(np.float32)
    mv = uv[:, 1].reshape(intr.height, intr.width).astype(np.float32)
    img = cv2.remap(world.ground, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=sky)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def noisy_prior(world: World, i: int, rng: np.random.Generator, sigma_m: float = 3.0,
                heading_sigma_deg: float = 8.0) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray, float]:
    """(prior_xy, prior_cov, heading, heading_sigma, true_xy, true_yaw) for path index ``i``."""
    true_xy = world.path_xy[i].copy()
    true_yaw = float(world.path_yaw[i])
    prior = true_xy + rng.normal(0, sigma_m, 2)
    hs = np.deg2rad(heading_sigma_deg)
    heading = true_yaw + float(np.clip(rng.normal(0, hs), -2.5 * hs, 2.5 * hs))
    return prior, np.eye(2) * sigma_m**2, heading, hs, true_xy, true_yaw
