"""Inverse perspective mapping: a camera frame -> a metric bird's-eye view (BEV) of the ground.

BEV layout (the same for every producer and consumer in skyfix): the image's up (-v) is the body's
forward (+x), its right (+u) the body's right (-y); one pixel is ``gsd_m`` metres. The camera's
ground point (the point on the ground below the optical centre) sits at pixel ``origin_px`` =
(u0, v0), usually below the bottom row. A BEV pixel (u, v) is the ground point
``x_fwd = (v0 - v) * gsd_m``, ``y_left = (u0 - u) * gsd_m`` (pixel centres at integers).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fusion.core.camera import Intrinsics, R_body_from_cam
from fusion.core.config import IpmConfig


def bev_ground_from_px(uv_px: np.ndarray, origin_px: tuple[float, float], gsd_m: float) -> np.ndarray:
    """(N, 2) BEV pixels -> (N, 2) ground (x forward, y left) metres from the camera's ground point at
    ``origin_px`` (the layout above)."""
    uv = np.atleast_2d(np.asarray(uv_px, dtype=np.float64))
    u0, v0 = origin_px
    return np.stack([(v0 - uv[:, 1]) * gsd_m, (u0 - uv[:, 0]) * gsd_m], axis=1)


def bev_px_from_ground(xy_m: np.ndarray, origin_px: tuple[float, float], gsd_m: float) -> np.ndarray:
    """(N, 2) ground (x forward, y left) metres -> (N, 2) BEV pixels (inverse of :func:`bev_ground_from_px`)."""
    xy = np.atleast_2d(np.asarray(xy_m, dtype=np.float64))
    u0, v0 = origin_px
    return np.stack([u0 - xy[:, 1] / gsd_m, v0 - xy[:, 0] / gsd_m], axis=1)


@dataclass(frozen=True)
class Bev:
    """A metric bird's-eye view. ``image``: HxW[x3] uint8; ``valid``: HxW bool (pixels that saw the
    ground); ``origin_px``: the camera's ground point (u0, v0) in BEV pixels; ``gsd_m``: m/pixel."""

    image: np.ndarray
    valid: np.ndarray
    gsd_m: float
    origin_px: tuple[float, float]

    def ground_from_px(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) BEV pixels -> (N, 2) ground (x forward, y left) metres from the camera's ground point."""
        return bev_ground_from_px(uv_px, self.origin_px, self.gsd_m)

    def px_from_ground(self, xy_m: np.ndarray) -> np.ndarray:
        """(N, 2) ground (x forward, y left) metres -> (N, 2) BEV pixels."""
        return bev_px_from_ground(xy_m, self.origin_px, self.gsd_m)


def bev_grid(cfg: IpmConfig) -> tuple[int, int, tuple[float, float]]:
    """(width, height, origin_px) of the BEV that covers [near_m, far_m] ahead and +-half_width_m."""
    w = int(round(2 * cfg.half_width_m / cfg.gsd_m))
    h = int(round((cfg.far_m - cfg.near_m) / cfg.gsd_m))
    u0 = (w - 1) / 2.0
    # row v has x_fwd = (v0 - v) * gsd; the top row's centre sits half a pixel inside far_m
    v0 = cfg.far_m / cfg.gsd_m - 0.5
    return w, h, (u0, v0)


class RemapIpm:
    """What every IPM shares: the metric grid of :func:`bev_grid`, remap tables cached per
    (pitch, roll), the validity mask and ``project``. A subclass gives ``_image_coords(pitch_rad,
    roll_rad) -> (u, v, ok)``: (H*W,) image pixel coordinates of every BEV pixel centre (row-major)
    and a mask of those that see the ground ahead."""

    def __init__(self, cfg: IpmConfig, intrinsics: Intrinsics, height_m: float) -> None:
        self.cfg = cfg
        self.intr = intrinsics
        self.height_m = float(height_m)
        self.width, self.height, self.origin_px = bev_grid(cfg)
        self._cache: dict[tuple[float, float], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _grid(self) -> tuple[np.ndarray, np.ndarray]:
        """(H*W,) BEV pixel coordinates u, v of every pixel centre, row-major."""
        uu, vv = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return uu.ravel(), vv.ravel()

    def _image_coords(self, pitch_rad: float, roll_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        raise NotImplementedError

    def maps(self, pitch_rad: float, roll_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """float32 remap tables (map_u, map_v) from BEV pixels to image pixels, and the valid mask."""
        key = (round(float(pitch_rad), 6), round(float(roll_rad), 6))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        u, v, ok = self._image_coords(pitch_rad, roll_rad)
        mu = u.reshape(self.height, self.width).astype(np.float32)
        mv = v.reshape(self.height, self.width).astype(np.float32)
        valid = (ok.reshape(self.height, self.width) & np.isfinite(mu) & np.isfinite(mv) & (mu >= 0)
                 & (mu <= self.intr.width - 1) & (mv >= 0) & (mv <= self.intr.height - 1))
        mu[~valid] = -1
        mv[~valid] = -1
        if len(self._cache) >= 4:  # estimated angles change every frame: a few entries serve fixed ones
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = (mu, mv, valid)
        return mu, mv, valid

    def project(self, image: np.ndarray, pitch_rad: float, roll_rad: float) -> Bev:
        """The metric BEV of ``image`` (HxW[x3] uint8, the camera's size) for the given pitch and roll."""
        mu, mv, valid = self.maps(pitch_rad, roll_rad)
        # INTER_AREA is not supported by remap; linear is fine at BEV resolutions coarser than the image
        bev = cv2.remap(image, mu, mv, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0)
        return Bev(bev, valid, self.cfg.gsd_m, self.origin_px)


class PinholeIpm(RemapIpm):
    """IPM through the full pinhole model (intrinsics, distortion, height, pitch and roll).

    ``project(image, pitch_rad, roll_rad) -> Bev``; the remap tables are cached per (pitch, roll).
    """

    def _image_coords(self, pitch_rad: float, roll_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """pixel_from_ground of every BEV pixel centre, by rows and columns: the ground x of a pixel
        depends on its row only and y on its column only, so the camera-frame point is a row term plus
        a column term (the same arithmetic as pixel_from_ground, without (H*W, 3) temporaries)."""
        u0, v0 = self.origin_px
        g = self.cfg.gsd_m
        x = (v0 - np.arange(self.height, dtype=np.float64)) * g  # forward, per row
        y = (u0 - np.arange(self.width, dtype=np.float64)) * g  # left, per column
        R = R_body_from_cam(pitch_rad, roll_rad)  # p_cam = R^T p_body = x R[0] + y R[1] - h R[2]
        rows = x[:, None] * R[0] - self.height_m * R[2]  # (H, 3)
        cols = y[:, None] * R[1]  # (W, 3)
        z = rows[:, None, 2] + cols[None, :, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 1e-9, 1.0 / z, np.nan)
            xn = (rows[:, None, 0] + cols[None, :, 0]) * inv
            yn = (rows[:, None, 1] + cols[None, :, 1]) * inv
        intr = self.intr
        if intr.has_distortion:
            k1, k2, p1, p2, k3 = intr.distortion
            r2 = xn * xn + yn * yn
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xn, yn = (xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn),
                      yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn)
        u = (intr.fx * xn + intr.cx).ravel()
        v = (intr.fy * yn + intr.cy).ravel()
        return u, v, np.ones(len(u), dtype=bool)
