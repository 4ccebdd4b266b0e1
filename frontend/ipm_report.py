"""The report's geometric IPM (seed-report.txt, chapter 3.3.2) as ``ipm.method: report``.

The report's construction (its Figure 3.3), in its own units, "report units", which are front-view
pixels: the camera's optical centre D sits at distance ``f`` from the image plane; A is the bottom edge
of the image (row ``H_f``); the BEV plane is the horizontal plane through A, ``h`` below D; F is the
foot of D on that plane. With ``f_ov`` read as HALF the vertical field of view and ``theta`` as the
downward pitch::

    f     = H_f / (2 tan f_ov)         phi   = pi/2 - f_ov        delta = pi/2 - (phi - theta) = f_ov + theta
    l_0   = sqrt(f^2 + (H_f/2)^2)      h     = l_0 sin delta      f'    = l_0 cos delta          (3.1)

A BEV pixel (u_b, v_b) of a BEV image H_b rows high lies on that plane at distance
``d = f' + H_b - v_b`` ahead of F (the bottom row is A's row) and ``u_b - W_b/2`` to the right. Then
``theta_2 = atan(h / d)`` (the ray's depression), ``theta_3 = pi/2 + theta - theta_2`` and the front-view
row is the report's ``v_f = H_f - (H_b - v_b) sin(theta_2) / sin(theta_3)`` (sine rule in the triangle
A, G, H). That row mapping is exact: it equals the pinhole projection of the same ground point (tested
to 1e-9 px).

The column formula as printed, ``(W_f/2 - u_f) / (W_b/2 - u_b) = (f' + (H_f - v_f) sin theta) /
(f' + H_f/2 - v_f)``, is not: with a 60 deg vertical field of view and 10 deg of pitch it gives a lateral
scale of 2.88 at the bottom row, where the BEV plane touches the image plane and any pinhole camera
gives exactly 1 (tested; :func:`printed_column_scale`). skyfix therefore uses the pinhole relation for
columns, ``u_f - W_f/2 = (u_b - W_b/2) * f / (d cos theta + h sin theta)``, the denominator being the
point's depth along the optical axis.

Units: the BEV plane is ``h`` report units below the optical centre while the real ground is
``height_m`` metres below it, so one report unit on the BEV plane is ``height_m / h`` metres. The
report's own BEV (one pixel per report unit) is thus a metric BEV with ``gsd_m = height_m / h`` and the
camera's ground point F at ``origin_px = (W_b/2 - 0.5, f' + H_b - 0.5)`` (pixel centres at integers):
see :func:`report_bev_layout`. :class:`ReportIpm` resamples onto the configured grid instead (the same
``gsd_m`` and origin as :class:`frontend.ipm.PinholeIpm`), so both methods produce interchangeable
:class:`frontend.ipm.Bev` images.

As in the report, the four corners of the region are mapped with the formulas above and the whole
region is warped with the homography they define (exact: the mapping is projective). Beyond the
report: the principal point need not be centred (``W_f = 2 (cx + 0.5)``, ``H_f = 2 (cy + 0.5)``, so the
report's image centre is the principal point), columns use ``fx`` and rows ``fy``, roll is compensated
by rotating about the principal point (exact for a pinhole camera: roll is a rotation about the optical
axis) and lens distortion, if any, is applied to the mapped points. With zero roll and no distortion it
is the report's method unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from frontend.ipm import PinholeIpm, RemapIpm
from fusion.core.camera import Intrinsics
from fusion.core.config import IpmConfig
from fusion.core.errors import ConfigError


@dataclass(frozen=True)
class ReportGeometry:
    """The report's quantities for one pitch, in report units (front-view pixels; continuous
    coordinates with the image's top-left corner at (0, 0), rows down)."""

    W_f: float
    H_f: float
    f: float
    f_ov: float
    theta: float
    phi: float
    delta: float
    l0: float
    h: float
    f_prime: float
    fx: float

    @classmethod
    def from_fov(cls, W_f: float, H_f: float, f_ov_rad: float, theta_rad: float,
                 fx: float | None = None) -> ReportGeometry:
        """The report's equations from the half vertical field of view ``f_ov_rad`` and pitch
        ``theta_rad`` (positive down). ``fx``: the column focal length (default: ``f``)."""
        f = H_f / (2.0 * np.tan(f_ov_rad))
        phi = np.pi / 2 - f_ov_rad
        delta = np.pi / 2 - (phi - theta_rad)
        l0 = float(np.hypot(f, H_f / 2.0))
        return cls(float(W_f), float(H_f), float(f), float(f_ov_rad), float(theta_rad), float(phi), float(delta),
                   l0, float(l0 * np.sin(delta)), float(l0 * np.cos(delta)), float(f if fx is None else fx))

    @classmethod
    def from_intrinsics(cls, intr: Intrinsics, pitch_rad: float) -> ReportGeometry:
        """The report's frame for an OpenCV camera: its image centre is the principal point
        (``W_f = 2 (cx + 0.5)``, ``H_f = 2 (cy + 0.5)``), ``f = fy``, ``tan f_ov = (H_f / 2) / fy``."""
        H_f = 2.0 * (intr.cy + 0.5)
        W_f = 2.0 * (intr.cx + 0.5)
        return cls.from_fov(W_f, H_f, float(np.arctan((H_f / 2.0) / intr.fy)), pitch_rad, fx=intr.fx)

    def metres_per_unit(self, height_m: float) -> float:
        """Metres on the ground per report unit on the BEV plane."""
        return height_m / self.h

    def front_row(self, d: np.ndarray) -> np.ndarray:
        """The report's row mapping: BEV-plane distance ``d`` (= f' + H_b - v_b) ahead of F -> v_f."""
        d = np.asarray(d, dtype=np.float64)
        theta2 = np.arctan2(self.h, d)
        theta3 = np.pi / 2 + self.theta - theta2
        return self.H_f - (d - self.f_prime) * np.sin(theta2) / np.sin(theta3)

    def depth(self, d: np.ndarray) -> np.ndarray:
        """Depth along the optical axis (report units) of the BEV-plane point ``d`` ahead of F."""
        return np.asarray(d, dtype=np.float64) * np.cos(self.theta) + self.h * np.sin(self.theta)

    def front_col(self, d: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        """The pinhole column relation: ``lateral`` (= u_b - W_b/2, report units, right positive) at
        distance ``d`` -> u_f."""
        return self.W_f / 2.0 + np.asarray(lateral, dtype=np.float64) * self.fx / self.depth(d)

    def front_col_printed(self, d: np.ndarray, lateral: np.ndarray) -> np.ndarray:
        """The column formula as printed in the report (not used; see the module docstring)."""
        v_f = self.front_row(d)
        return self.W_f / 2.0 + np.asarray(lateral, dtype=np.float64) * printed_column_scale(self, v_f)


def printed_column_scale(g: ReportGeometry, v_f: np.ndarray) -> np.ndarray:
    """The report's printed lateral scale ``(W_f/2 - u_f) / (W_b/2 - u_b)`` at front-view row ``v_f``."""
    v_f = np.asarray(v_f, dtype=np.float64)
    return (g.f_prime + (g.H_f - v_f) * np.sin(g.theta)) / (g.f_prime + g.H_f / 2.0 - v_f)


def pinhole_column_scale(g: ReportGeometry, d: np.ndarray) -> np.ndarray:
    """The pinhole lateral scale ``(u_f - W_f/2) / (u_b - W_b/2)`` at BEV-plane distance ``d``."""
    return g.fx / g.depth(d)


def report_bev_layout(g: ReportGeometry, height_m: float, H_b: int) -> tuple[float, tuple[float, float]]:
    """(gsd_m, origin_px) of the report's own BEV, one pixel per report unit, ``H_b`` rows high, whose
    bottom row is the image's bottom edge A, in :class:`frontend.ipm.Bev`'s layout (W_b does not
    matter for v; the column origin is ``W_b/2 - 0.5``, returned here for ``W_b = W_f``)."""
    return g.metres_per_unit(height_m), (g.W_f / 2.0 - 0.5, g.f_prime + H_b - 0.5)


class ReportIpm(RemapIpm):
    """IPM by the report's geometry (module docstring) onto the configured metric grid.

    ``project(image, pitch_rad, roll_rad) -> Bev``, the same grid as :class:`frontend.ipm.PinholeIpm`
    for the same :class:`~fusion.core.config.IpmConfig`; remap tables cached per (pitch, roll)."""

    def homography(self, pitch_rad: float) -> np.ndarray:
        """3x3 H mapping BEV pixels (u, v, 1) to undistorted, unrolled front-view pixels (pixel-centre
        convention), from the report's formulas at the grid's four corners."""
        g = ReportGeometry.from_intrinsics(self.intr, pitch_rad)
        s = g.metres_per_unit(self.height_m)
        w, h = self.width, self.height
        bev = np.array([[0.0, 0.0], [w - 1.0, 0.0], [w - 1.0, h - 1.0], [0.0, h - 1.0]])
        u0, v0 = self.origin_px
        x_fwd = (v0 - bev[:, 1]) * self.cfg.gsd_m
        y_left = (u0 - bev[:, 0]) * self.cfg.gsd_m
        d = x_fwd / s
        lateral = -y_left / s
        front = np.stack([g.front_col(d, lateral), g.front_row(d)], axis=1) - 0.5  # report -> pixel centres
        return cv2.getPerspectiveTransform(bev.astype(np.float32), front.astype(np.float32)).astype(np.float64)

    def _image_coords(self, pitch_rad: float, roll_rad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        H = self.homography(pitch_rad)
        uu, vv = self._grid()
        p = H @ np.stack([uu, vv, np.ones(uu.size)])
        # points behind the camera: the ground point's depth is p[2] up to the sign of H's scale
        g = ReportGeometry.from_intrinsics(self.intr, pitch_rad)
        s = g.metres_per_unit(self.height_m)
        depth = g.depth((self.origin_px[1] - vv) * self.cfg.gsd_m / s)
        with np.errstate(divide="ignore", invalid="ignore"):
            u = p[0] / p[2]
            v = p[1] / p[2]
        intr = self.intr
        if roll_rad != 0.0 or intr.has_distortion:
            x = (u - intr.cx) / intr.fx
            y = (v - intr.cy) / intr.fy
            c, sn = np.cos(roll_rad), np.sin(roll_rad)
            xy = np.stack([c * x - sn * y, sn * x + c * y], axis=1)  # camera-frame Rz(roll): unrolled -> rolled
            if intr.has_distortion:
                xy = intr.distort_normalized(xy)
            u = intr.fx * xy[:, 0] + intr.cx
            v = intr.fy * xy[:, 1] + intr.cy
        return u, v, depth > 1e-9


IPMS: dict[str, Callable[[IpmConfig, Intrinsics, float], PinholeIpm | ReportIpm]] = {
    "pinhole": PinholeIpm,
    "report": ReportIpm,
}


def make_ipm(cfg: IpmConfig, intrinsics: Intrinsics, height_m: float) -> PinholeIpm | ReportIpm:
    """The IPM named by ``cfg.method``; raises ConfigError listing the supported names for an unknown one."""
    factory = IPMS.get(cfg.method)
    if factory is None:
        raise ConfigError(f"ipm.method: unknown IPM {cfg.method!r}; supported: {', '.join(sorted(IPMS))}")
    return factory(cfg, intrinsics, height_m)
