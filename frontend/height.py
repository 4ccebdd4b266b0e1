"""The camera's height from the registrations: the BEV's scale against the orthophoto.

A camera height ``h_given`` that is off the true ``h`` scales the whole BEV about the camera's ground point by
``h_given / h``: a registration that is free to scale maps the BEV onto the orthophoto with the scale
``s = h / h_given``. :func:`bev_scale` measures ``s`` on one registered frame: a homography ECC of the edge
strengths from the registration, read through the physical model of a BEV drawn at a wrong height and a
wrong pitch and roll (the height scales uniformly; an attitude error stretches with the distance, and an
affine fit takes that stretch for scale). :class:`HeightEstimate` pools the frames' scales into a height and
its uncertainty. Sparse matchers' fixes bring the scale of their own similarity fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from frontend.aerial import footprint_box, gradients, gray_f32
from frontend.ipm import bev_ground_from_px, bev_px_from_ground
from frontend.matchers import eroded
from fusion.core.camera import Intrinsics, ground_homography

#: the largest scale a frame may report: beyond it the fit has left the registration's basin
MAX_SCALE_DEV = 0.2
#: frames needed before a pooled height is reported at all
MIN_FRAMES = 8
#: the pooled estimate's error that more frames do not shrink (relative): the frames of one sequence share the
#: road and the calibration. At the true height the estimate was 0.0-1.4 % off (rms 0.8 %) on sim set-like,
#: car-suburban, car-urban and kitti-like seeds 11-13 (docs/tuning.md)
SYSTEMATIC_REL = 0.01


def _edges(gray: np.ndarray) -> np.ndarray:
    """Edge strength (float32): the gradient magnitude (:func:`frontend.aerial.gradients`)."""
    g = gradients(gray)
    return cv2.magnitude(g[..., 0], g[..., 1])


@dataclass(frozen=True)
class BevGeometry:
    """How a BEV was drawn: the camera (``intr``, ``height_m``, ``pitch_rad``, ``roll_rad``) and the BEV grid
    (``origin_px``, the camera's ground point; ``gsd_m``)."""

    intr: Intrinsics
    height_m: float
    pitch_rad: float
    roll_rad: float
    origin_px: tuple[float, float]
    gsd_m: float

    def ground(self, b: np.ndarray) -> np.ndarray:
        """(N, 2) BEV px -> (N, 2) ground (x forward, y left, m)."""
        return bev_ground_from_px(b, self.origin_px, self.gsd_m)

    def px(self, g: np.ndarray) -> np.ndarray:
        return bev_px_from_ground(g, self.origin_px, self.gsd_m)


def _model(theta: np.ndarray, g: np.ndarray, geo: BevGeometry) -> np.ndarray:
    """Window px of the BEV's ground points ``g`` for theta = (s, d_pitch, d_roll, phi, tx, ty): the pixels
    re-projected at the attitude off by (d_pitch, d_roll), scaled by s about the camera point, then rotated
    by phi and shifted by (tx, ty) in BEV px."""
    s, dp, dr, phi, tx, ty = theta
    H0 = ground_homography(geo.intr, geo.height_m, geo.pitch_rad, geo.roll_rad)
    H1 = ground_homography(geo.intr, geo.height_m, geo.pitch_rad + dp, geo.roll_rad + dr)
    q = np.linalg.solve(H1, H0) @ np.vstack([g.T, np.ones(len(g))])
    b = geo.px(s * (q[:2] / q[2]).T)
    c, sn = np.cos(phi), np.sin(phi)
    return b @ np.array([[c, sn], [-sn, c]]) + [tx, ty]


def _decompose(H: np.ndarray, b: np.ndarray, geo: BevGeometry, A0: np.ndarray, iters: int = 8
               ) -> tuple[float, float] | None:
    """(s, d_pitch) of the physical model (:func:`_model`) that best reproduces the homography ``H`` (BEV px
    -> window px) on the BEV points ``b``; Gauss-Newton from the rigid ``A0``; None when it does not settle."""
    w = b @ H[:2, :2].T + H[:2, 2]
    w = w / (b @ H[2, :2] + H[2, 2])[:, None]
    g = geo.ground(b)
    theta = np.array([1.0, 0.0, 0.0, np.arctan2(A0[1, 0], A0[0, 0]), A0[0, 2], A0[1, 2]])
    steps = np.array([1e-4, 1e-5, 1e-5, 1e-5, 1e-3, 1e-3])
    for _ in range(iters):
        r = (_model(theta, g, geo) - w).ravel()
        J = np.empty((len(r), 6))
        for k in range(6):
            t2 = theta.copy()
            t2[k] += steps[k]
            J[:, k] = ((_model(t2, g, geo) - w).ravel() - r) / steps[k]
        try:
            d = np.linalg.lstsq(J, -r, rcond=None)[0]
        except np.linalg.LinAlgError:
            return None
        theta += d
        if not np.all(np.isfinite(theta)):
            return None
        if abs(d[0]) < 1e-6:
            break
    return float(theta[0]), float(theta[1])


def bev_scale(bev_image: np.ndarray, bev_valid: np.ndarray, win_gray: np.ndarray, win_valid: np.ndarray,
              A_window_from_bev: np.ndarray, geometry: BevGeometry, *, iters: int = 30, pad_px: int = 6
              ) -> float | None:
    """The camera height's scale (true / used) that the registration ``A_window_from_bev`` (3x3 or 2x3, BEV
    px -> window px) leaves out, or None when ECC fails, too little of the BEV lands on covered window
    pixels, or the result leaves the registration's basin (beyond 1 +- MAX_SCALE_DEV).

    A homography ECC of the edge strengths of the BEV and the window (``win_gray``: float32 grey) at half
    resolution, read through the BEV's ``geometry`` (:func:`_decompose`): the height's scale is uniform, an
    attitude error's stretch grows with the distance (a pitch 0.1 deg off stretches a level car camera's
    BEV at 20 m by 2 %; an affine fit takes it for scale)."""
    A = np.asarray(A_window_from_bev, dtype=np.float64)[:2]
    bi, wi = cv2.pyrDown(gray_f32(bev_image)), cv2.pyrDown(np.asarray(win_gray, np.float32))
    bv = cv2.resize(bev_valid.astype(np.uint8), bi.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    wv = cv2.resize(win_valid.astype(np.uint8), wi.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    D = np.array([[0.5, 0.0, -0.25], [0.0, 0.5, -0.25], [0.0, 0.0, 1.0]])  # full px -> half px (centres)
    Ah = D @ np.vstack([A, [0, 0, 1]]) @ np.linalg.inv(D)
    x0, y0, x1, y1 = footprint_box(Ah, bv.shape, wv.shape, pad_px)
    if x1 - x0 < 32 or y1 - y0 < 32:
        return None
    Tm = eroded(bv, 1)
    if np.count_nonzero(Tm) < 100:
        return None
    C = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(iters), 1e-5)
    try:
        _, Wm = cv2.findTransformECCWithMask(_edges(bi), _edges(wi[y0:y1, x0:x1]), Tm,
                                             eroded(wv[y0:y1, x0:x1], 1), (C @ Ah).astype(np.float32),
                                             cv2.MOTION_HOMOGRAPHY, crit, 5)
    except cv2.error:
        return None
    Hf = np.linalg.inv(D) @ np.linalg.inv(C) @ Wm.astype(np.float64) @ D  # BEV full px -> window full px
    vv, uu = np.nonzero(bev_valid[::8, ::8])
    if len(uu) < 12:
        return None
    out = _decompose(Hf, np.stack([uu * 8.0, vv * 8.0], axis=1), geometry, A)
    if out is None:
        return None
    s = out[0] / float(np.sqrt(abs(np.linalg.det(A[:, :2]))))  # relative to the registration's own scale
    return s if np.isfinite(s) and abs(s - 1.0) <= MAX_SCALE_DEV else None


@dataclass(frozen=True)
class HeightEstimate:
    """The pooled camera height: ``given_m`` (sequence.yaml's), ``estimated_m`` with ``sigma_m`` (the
    median's standard error over the frames and :data:`SYSTEMATIC_REL`), ``frames`` that gave a scale, and
    ``scale`` (estimated / given)."""

    given_m: float
    estimated_m: float
    sigma_m: float
    frames: int
    scale: float

    @classmethod
    def pool(cls, given_m: float, scales: list[float] | np.ndarray) -> HeightEstimate | None:
        """From the per-frame scales (NaN ones skipped); None below :data:`MIN_FRAMES` frames."""
        s = np.asarray([x for x in scales if x is not None and np.isfinite(x)], dtype=np.float64)
        if len(s) < MIN_FRAMES:
            return None
        med = float(np.median(s))
        mad = 1.4826 * float(np.median(np.abs(s - med)))
        se = 1.2533 * mad / np.sqrt(len(s))  # the median's standard error under a normal spread
        sigma = float(given_m) * float(np.hypot(se, SYSTEMATIC_REL * med))
        return cls(float(given_m), float(given_m) * med, sigma, len(s), med)

    def rebased(self, given_m: float) -> HeightEstimate:
        """The same estimate against another given height (the sequence.yaml's, after passes at others)."""
        return HeightEstimate(float(given_m), self.estimated_m, self.sigma_m, self.frames, self.estimated_m / given_m)

    def significant(self, min_rel: float = 0.025, k_sigma: float = 3.0) -> bool:
        """Is the estimate off the given height by more than ``min_rel`` and ``k_sigma`` of its sigmas?"""
        d = abs(self.estimated_m - self.given_m)
        return d > min_rel * self.given_m and d > k_sigma * self.sigma_m

    def as_dict(self, applied: bool) -> dict[str, float | int | bool]:
        return {"given_m": round(self.given_m, 4), "estimated_m": round(self.estimated_m, 4),
                "sigma_m": round(self.sigma_m, 4), "frames": self.frames, "applied": bool(applied)}
