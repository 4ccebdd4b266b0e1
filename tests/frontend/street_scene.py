"""A procedural street for front-end tests: a flat road with lane lines, sidewalks with tile joints,
building facades with windows on both sides, and sky, ray-cast through ``fusion.core.camera``.

Road frame: X along the road, Y to the left, z up, ground at z = 0. The camera's optical centre sits at
(x_m, y_m, height_m) with heading ``yaw_rad`` relative to the road (CCW) and the pitch/roll convention
of fusion/core/camera.py. Images are BGR uint8, rendered with ``supersample`` x ``supersample``
samples per pixel (area-averaged).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fusion.core.camera import Intrinsics, R_body_from_cam, rot_z

SKY_BGR = np.array([235.0, 200.0, 150.0])


@dataclass(frozen=True)
class Street:
    """Scene layout (metres). ``facade_y_m`` None: an open plain to the horizon (no buildings)."""

    seed: int = 0
    lane_half_width_m: float = 3.2
    curb_y_m: float = 4.5
    facade_y_m: float | None = 9.0
    line_width_m: float = 0.15


class _Noise:
    """Periodic bilinear value noise on a 256 x 256 lattice."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.g = rng.random((256, 256))

    def __call__(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x0 = np.floor(x)
        y0 = np.floor(y)
        fx = x - x0
        fy = y - y0
        i = x0.astype(np.int64) & 255
        j = y0.astype(np.int64) & 255
        i1 = (i + 1) & 255
        j1 = (j + 1) & 255
        g = self.g
        return ((g[j, i] * (1 - fx) + g[j, i1] * fx) * (1 - fy) + (g[j1, i] * (1 - fx) + g[j1, i1] * fx) * fy)


class StreetRenderer:
    def __init__(self, street: Street = Street()) -> None:
        self.s = street
        rng = np.random.default_rng(street.seed)
        self.n1 = _Noise(rng)
        self.n2 = _Noise(rng)
        self.n3 = _Noise(rng)
        self.building_rgb = rng.uniform(90, 200, size=(64, 3))
        self.building_h = rng.uniform(8.0, 16.0, size=64)

    # --- textures (vectorised over points) -------------------------------------------------------
    def ground_gray(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Gray level (0..255, float) of the ground at road-frame points (X, Y) metres."""
        s = self.s
        g = (60.0 + 35.0 * self.n1(X / 0.6, Y / 0.6) + 30.0 * self.n2(X / 2.5 + 50.0, Y / 2.5)
             + 30.0 * self.n3(X / 0.15 + 90.0, Y / 0.15))
        ay = np.abs(Y)
        hw = s.line_width_m / 2
        edge = np.abs(ay - s.lane_half_width_m) < hw
        dash = (np.abs(Y) < hw) & (np.mod(X, 9.0) < 3.0)
        g = np.where(edge | dash, 215.0 + 20.0 * self.n3(X, Y), g)
        walk = ay > s.curb_y_m
        tile = (np.abs(np.mod(X, 0.8) - 0.4) > 0.36) | (np.abs(np.mod(ay - s.curb_y_m, 0.8) - 0.4) > 0.36)
        g = np.where(walk, np.where(tile, 95.0, 160.0 + 25.0 * self.n1(X / 0.3, Y / 0.3)), g)
        curb = np.abs(ay - s.curb_y_m) < 0.12
        return np.where(curb, 185.0, g)

    def facade_bgr(self, X: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) colours and (N,) bool 'is wall' (False: above the roof, i.e. sky)."""
        b = np.floor(X / 12.0).astype(np.int64) & 63
        wall = z <= self.building_h[b]
        col = self.building_rgb[b] * (0.85 + 0.3 * self.n2(X / 1.5, z / 1.5))[:, None]
        fx = np.mod(X - 12.0 * np.floor(X / 12.0), 3.0)
        fz = np.mod(z, 3.2)
        window = (fx > 0.8) & (fx < 2.2) & (fz > 0.9) & (fz < 2.6) & (z > 3.0)
        col = np.where(window[:, None], np.array([60.0, 45.0, 40.0]), col)
        door = (z < 2.6) & (np.mod(X, 12.0) > 4.0) & (np.mod(X, 12.0) < 8.0)
        col = np.where(door[:, None], np.array([40.0, 50.0, 70.0]), col)
        return col, wall

    # --- rendering ----------------------------------------------------------------------------------
    def render(self, intr: Intrinsics, height_m: float, pitch_rad: float, roll_rad: float, *,
               x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0, supersample: int = 2) -> np.ndarray:
        """HxWx3 uint8 BGR image of the street seen by the camera (see the module docstring)."""
        ss = max(1, int(supersample))
        big = intr.scaled(ss) if ss > 1 else intr
        uu, vv = np.meshgrid(np.arange(big.width, dtype=np.float64), np.arange(big.height, dtype=np.float64))
        uv = np.stack([uu.ravel(), vv.ravel()], axis=1)
        d = big.rays(uv) @ (rot_z(yaw_rad) @ R_body_from_cam(pitch_rad, roll_rad)).T
        n = len(d)
        out = np.tile(SKY_BGR, (n, 1))
        t_best = np.full(n, np.inf)
        # ground
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = np.where(d[:, 2] < -1e-12, height_m / -d[:, 2], np.inf)
        hit_g = np.isfinite(tg)
        t_best[hit_g] = tg[hit_g]
        kind = np.where(hit_g, 1, 0)
        # facades
        if self.s.facade_y_m is not None:
            for side in (1.0, -1.0):
                with np.errstate(divide="ignore", invalid="ignore"):
                    tf = (side * self.s.facade_y_m - y_m) / d[:, 1]
                ok = np.isfinite(tf) & (tf > 0) & (tf < t_best)
                z = height_m + tf * d[:, 2]
                ok &= z >= 0
                idx = np.nonzero(ok)[0]
                X = x_m + tf[idx] * d[idx, 0]
                col, wall = self.facade_bgr(X, z[idx])
                idx_w = idx[wall]
                out[idx_w] = col[wall]
                t_best[idx_w] = tf[idx_w]
                kind[idx_w] = 2
                # above the roof: the ray sees sky, unless the ground is nearer (it never is above a roof)
                kind[idx[~wall]] = 0
                t_best[idx[~wall]] = np.inf
        gi = np.nonzero(kind == 1)[0]
        X = x_m + tg[gi] * d[gi, 0]
        Y = y_m + tg[gi] * d[gi, 1]
        out[gi] = self.ground_gray(X, Y)[:, None]
        img = np.clip(out, 0, 255).reshape(big.height, big.width, 3).astype(np.float32)
        if ss > 1:
            img = cv2.resize(img, (intr.width, intr.height), interpolation=cv2.INTER_AREA)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
