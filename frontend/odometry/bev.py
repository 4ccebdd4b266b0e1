"""Camera odometry on the ground plane: a rigid fit between consecutive metric BEVs.

Each frame is projected to a metric bird's-eye view (frontend/ipm.py, with the frame's pitch and
roll), features are detected inside the BEV's valid region (eroded, so that the edge of the
camera's footprint, which moves with the camera, yields no features) and converted to ground
metres in the body frame of their frame (x forward, y left from the camera's ground point, through
``Bev.ground_from_px``). Working in metres about the ground point makes the rotation about the
camera's ground point come out right, whatever the BEV's pixel layout.

For a pair (i, j), matched ground points satisfy ``p_i = R(dyaw) @ p_j + (dx, dy)``: this is the
pose of frame j in frame i's body frame, the OdometryDelta. A RANSAC similarity
(cv2.estimateAffinePartial2D, threshold ``bev_ransac_m`` metres) finds the inliers; a fitted scale
away from 1 by more than ``bev_max_scale_dev`` means the BEVs are not metric alike (wrong pitch,
a non-planar scene) and is refused as ``scale-mismatch``; the inliers are then refitted rigidly
(Kabsch) twice, with the inlier set re-selected against the rigid fit.

Covariance: the Gauss-Newton covariance of (dx, dy, dyaw) from the inlier residuals (which assumes
independent point errors and so is optimistic), plus the OdometryConfig floor (see
``frontend.odometry.common.floor_cov``). Statuses: ``no-image``, ``few-features``,
``few-matches``, ``few-inliers``, ``scale-mismatch``, ``implausible-motion``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import cast

import cv2
import numpy as np

from frontend.ipm import PinholeIpm
from frontend.odometry.common import (
    OdometryFrame,
    OdometryResult,
    PairwiseSource,
    fail,
    make_delta,
    rigid_fit_2d,
    rigid_fit_cov,
)
from frontend.odometry.features import Features, to_gray
from fusion.core.camera import CameraMount
from fusion.core.config import IpmConfig, OdometryConfig
from fusion.core.types import OdometryDelta

# frame, t, xy_ground_m (N, 2), descriptors, BEV image (HxW uint8), its eroded valid mask (HxW uint8)
_Feat = tuple[int, float, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]


def frame_angles(frame: OdometryFrame, camera: CameraMount) -> tuple[float, float]:
    """(pitch_rad, roll_rad) of a frame: its own, else the mount's (sequence.yaml), else 0."""
    pitch = frame.pitch_rad if frame.pitch_rad is not None else np.deg2rad(camera.pitch_deg or 0.0)
    roll = frame.roll_rad if frame.roll_rad is not None else np.deg2rad(camera.roll_deg or 0.0)
    return float(pitch), float(roll)


def frame_sigmas(frame: OdometryFrame, cfg: OdometryConfig) -> tuple[float, float]:
    """(pitch, roll) 1-sigma (rad) of a frame's attitude: the calibrator's where it gave finite ones,
    else ``ground_attitude_sigma_deg`` (a mount's angles, or none, are no more certain than that)."""
    sig = frame.attitude_sigma_rad
    if sig is not None and np.all(np.isfinite(sig)):
        return float(sig[0]), float(sig[1])
    fallback = float(np.deg2rad(cfg.ground_attitude_sigma_deg))
    return fallback, fallback


def _highpass(img: np.ndarray, mask: np.ndarray, sigma_px: float = 6.0) -> np.ndarray:
    """float32 image minus its masked Gaussian blur (normalised by the blurred mask, so the dark
    area outside the BEV's footprint does not leak in), zero outside the mask: removes vignetting
    and exposure gradients, which are fixed to the camera and would pull a dense fit to zero motion."""
    m = (mask > 0).astype(np.float32)
    f = img.astype(np.float32) * m
    low = cv2.GaussianBlur(f, (0, 0), sigma_px) / np.maximum(cv2.GaussianBlur(m, (0, 0), sigma_px), 1e-3)
    return (f - low) * m


def _lag1_corr(r: np.ndarray, m: np.ndarray, axis: int) -> float:
    """Lag-1 autocorrelation of residual ``r`` along ``axis`` over pixel pairs both inside mask ``m``."""
    a, b = (r[:-1], r[1:]) if axis == 0 else (r[:, :-1], r[:, 1:])
    ma, mb = (m[:-1], m[1:]) if axis == 0 else (m[:, :-1], m[:, 1:])
    both = ma & mb
    if both.sum() < 10:
        return 0.0
    x, y = a[both], b[both]
    den = float(np.sqrt(np.sum(x * x) * np.sum(y * y)))
    return float(np.sum(x * y) / den) if den > 0 else 0.0


def dense_alignment_cov(img_j: np.ndarray, img_i: np.ndarray, m_j: np.ndarray, m_i: np.ndarray,
                        W: np.ndarray, gsd_m: float, origin_px: tuple[float, float],
                        max_corr: float = 0.95, grad_sigma_px: float = 1.5) -> np.ndarray:
    """Laplace (Gauss-Newton) covariance of a converged dense alignment, in the delta's tangent
    (dx, dy, dyaw; m, m, rad; perturbation in frame j's body frame, as gtsam's BetweenFactorPose2).

    ``W`` maps BEV pixels of j to BEV pixels of i. With both images normalised to zero mean and unit
    variance over the overlap, the residual r = I_j - I_i(W x) has variance s^2 and the Jacobian of
    I_i(W x) by a motion of j is, per pixel, (I_x, I_y, p_x I_y - p_y I_x) with I_x, I_y the image
    gradient per ground metre (of the pair's mean, Gaussian-smoothed by ``grad_sigma_px``) and p the
    pixel's ground point. The information J^T J / s^2 treats
    pixels as independent; neighbouring residuals are not (blur, resampling), so it is divided by
    the effective-sample factor of a separable AR(1) field, (1 + rho_u)(1 + rho_v) / ((1 - rho_u)(1 - rho_v)),
    with rho the residual's measured lag-1 correlation along each pixel axis (clipped to ``max_corr``).
    A direction the image does not constrain (a road with only longitudinal lines: the aperture
    problem) comes out with a large sigma instead of a pretend half pixel."""
    h, w = img_j.shape[:2]
    warped = cv2.warpAffine(img_i, W.astype(np.float32), (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    wm = cv2.warpAffine(m_i, W.astype(np.float32), (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    m = (m_j > 0) & (wm > 0)
    # a weak prior (10 m, 90 deg) keeps the inverse finite where the image constrains nothing
    prior = np.diag([1.0 / 100.0, 1.0 / 100.0, 1.0 / np.deg2rad(90.0) ** 2])
    if m.sum() < 50:
        return np.linalg.inv(prior)
    a, b = img_j.astype(np.float64), warped.astype(np.float64)
    a = (a - a[m].mean()) / max(float(a[m].std()), 1e-6)
    b = (b - b[m].mean()) / max(float(b[m].std()), 1e-6)
    r = np.where(m, a - b, 0.0)
    s2 = max(float(np.mean(r[m] ** 2)), 1e-6)
    vv, uu = np.nonzero(m)
    px = (origin_px[1] - vv) * gsd_m
    py = (origin_px[0] - uu) * gsd_m

    def gram(img: np.ndarray) -> np.ndarray:
        gv, gu = cast(list[np.ndarray], np.gradient(
            cv2.GaussianBlur(img.astype(np.float32), (0, 0), grad_sigma_px).astype(np.float64)))
        # ground (x forward, y left) = (-g v, -g u) + const: d/dx = -I_v / g, d/dy = -I_u / g
        ix, iy = -gv[m] / gsd_m, -gu[m] / gsd_m
        J = np.stack([ix, iy, px * iy - py * ix], axis=1)
        return J.T @ J

    # the gradients of the pair's mean carry the pixel noise too, which no motion explains: its share
    # is a quarter of the residual's (the residual holds n_a - n_b, the mean (n_a + n_b) / 2), removed
    G = gram(0.5 * (a + b)) - 0.25 * gram(r)
    w, v = np.linalg.eigh(0.5 * (G + G.T))
    G = (v * np.clip(w, 0.0, None)) @ v.T
    rho_u = min(max(_lag1_corr(r, m, 1), 0.0), max_corr)
    rho_v = min(max(_lag1_corr(r, m, 0), 0.0), max_corr)
    k = (1 + rho_u) * (1 + rho_v) / ((1 - rho_u) * (1 - rho_v))
    cov = np.linalg.inv(G / (s2 * k) + prior)
    return 0.5 * (cov + cov.T)


class BevOdometry(PairwiseSource):
    """``push(frame)`` with ``frame.image`` -> the planar delta since the previous frame (see module)."""

    name = "bev"

    def __init__(self, cfg: OdometryConfig, camera: CameraMount, ipm: IpmConfig | None = None) -> None:
        self.cfg = cfg
        self.camera = camera
        self.ipm = PinholeIpm(ipm or IpmConfig(), camera.intrinsics, camera.height_m)
        self.feat = Features(cfg)
        self._kernel = np.ones((9, 9), np.uint8)
        self._corridor_mask: np.ndarray | None = None
        self.reset()

    def reset(self) -> None:
        self._prev: _Feat | None = None
        self._last: tuple[float, float, float, float] | None = None  # last good (dx, dy, dyaw, dt)

    def features(self, frame: OdometryFrame) -> _Feat | None:
        """Ground-metre features of one frame, or None without an image."""
        if frame.image is None:
            return None
        pitch, roll = frame_angles(frame, self.camera)
        bev = self.ipm.project(to_gray(frame.image), pitch, roll)
        mask = cv2.erode(bev.valid.astype(np.uint8) * 255, self._kernel)
        uv, desc = self.feat.detect(bev.image, mask)
        return frame.frame, frame.t, bev.ground_from_px(uv) if len(uv) else np.zeros((0, 2)), desc, bev.image, mask

    def register(self, fi: _Feat, fj: _Feat) -> OdometryResult:
        """Features + RANSAC; then a dense ECC refinement from that fit (kept when it converges
        with a correlation of at least ``bev_refine_min_ecc`` within 0.3 m and 1 deg of the features' fit);
        where the features fail, ECC alone from the constant-velocity prediction (kept when within
        0.5 m + 30 % of the prediction) if ``bev_dense_fallback`` and there is one (:meth:`_predict`);
        else the features' reason."""
        res = self._register_features(fi, fj)
        if res.ok and self.cfg.bev_dense_refine:
            assert res.delta is not None
            d = res.delta
            dense = self._register_dense(fi, fj, (d.dx, d.dy, d.dyaw), corridor=False)
            if (dense.ok and dense.delta is not None and dense.residual >= self.cfg.bev_refine_min_ecc
                    and np.hypot(dense.delta.dx - d.dx, dense.delta.dy - d.dy) < 0.3
                    and abs(dense.delta.dyaw - d.dyaw) < np.deg2rad(1.0)):
                res = OdometryResult(res.frame_i, res.frame_j, "ok", replace(dense.delta, source=self.name),
                                     res.inliers, dense.residual)
        elif not res.ok and self.cfg.bev_dense_fallback and (pred := self._predict(fj[1] - fi[1])) is not None:
            dense = self._register_dense(fi, fj, pred)
            if dense.ok and dense.delta is not None and (
                    np.hypot(dense.delta.dx - pred[0], dense.delta.dy - pred[1]) < 0.5 + 0.3 * np.hypot(*pred[:2])):
                res = dense
        if res.ok:
            assert res.delta is not None
            self._last = (res.delta.dx, res.delta.dy, res.delta.dyaw, fj[1] - fi[1])
        return res

    def note_motion(self, delta: OdometryDelta, dt: float, t_end: float | None = None) -> None:
        """The chain's last good step seeds and bounds the dense fallback (:meth:`_predict`). Without
        it, a fallback after a run of another source's pairs started ECC from its own stale last step,
        or from zero motion, and on painted dashes it converged on the alias nearest that (sim set-like
        seed 13, a dropped frame: -3.0 m for a +6 m step, sigma 0.2 m, which dragged 30 frames 7 m off)."""
        if np.isfinite(delta.dx) and np.isfinite(delta.dy) and np.isfinite(delta.dyaw) and dt > 0:
            self._last = (float(delta.dx), float(delta.dy), float(delta.dyaw), float(dt))

    def _corridor(self, shape: tuple[int, ...]) -> np.ndarray:
        """uint8 mask (255 inside) of BEV pixels within ``bev_max_lateral_m`` of the camera's path."""
        if self._corridor_mask is None or self._corridor_mask.shape != shape[:2]:
            u0 = self.ipm.origin_px[0]
            u = np.arange(shape[1], dtype=np.float64)
            inside = np.abs((u0 - u) * self.ipm.cfg.gsd_m) < float(self.cfg.bev_max_lateral_m or np.inf)
            self._corridor_mask = np.broadcast_to((inside * 255).astype(np.uint8), shape[:2]).copy()
        return self._corridor_mask

    def _predict(self, dt: float) -> tuple[float, float, float] | None:
        """Constant-velocity guess of the next delta from the last good one (its own or the chain's,
        :meth:`note_motion`); None without one. Zero motion is no stand-in: from it, on painted dashes,
        ECC converges on the period alias nearest zero with as high a correlation as the true step's
        (a 4 m step on 4.5-m dashes came out -0.49 m with sigma 0.03 m; tested)."""
        if self._last is None or self._last[3] <= 0 or dt <= 0:
            return None
        k = min(dt / self._last[3], 3.0)
        return self._last[0] * k, self._last[1] * k, self._last[2] * k

    def _register_dense(self, fi: _Feat, fj: _Feat, init: tuple[float, float, float],
                        corridor: bool = True) -> OdometryResult:
        """ECC (Euclidean, masked, high-passed, coarse to fine) of BEV j onto BEV i from ``init``.

        With ``corridor`` (the feature-free fallback) only the ground within ``bev_max_lateral_m`` of
        the path is used: parked cars, poles and facades are off the ground plane, move faster than
        the ground in a BEV, and pulled the step long (set-like seeds 11+13, true attitude, 173 pairs:
        step error rms 0.149 -> 0.103 m, yaw p90 0.49 -> 0.21 deg). The covariance is the alignment's
        own (:func:`dense_alignment_cov`) plus the odometry floor."""
        i, t_i, _, _, img_i, m_i = fi
        j, t_j, _, _, img_j, m_j = fj
        if corridor and self.cfg.bev_max_lateral_m is not None:
            lane = self._corridor(m_i.shape)
            m_i, m_j = m_i & lane, m_j & lane
        g = self.ipm.cfg.gsd_m
        u0, v0 = self.ipm.origin_px
        A = np.array([[0.0, -g], [-g, 0.0]])  # ground (x fwd, y left) = A @ (u, v) + a0
        a0 = np.array([v0 * g, u0 * g])
        Ainv = np.linalg.inv(A)
        dx, dy, dyaw = init
        c, s = np.cos(dyaw), np.sin(dyaw)
        R = np.array([[c, -s], [s, c]])
        W = np.zeros((2, 3), np.float32)
        W[:, :2] = Ainv @ R @ A  # BEV px of j -> BEV px of i
        W[:, 2] = Ainv @ (R @ a0 + np.array([dx, dy]) - a0)
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-5)
        img_i, img_j = _highpass(img_i, m_i), _highpass(img_j, m_j)
        for im, m in ((img_i, m_i), (img_j, m_j)):
            if not m.any() or float(im[m > 0].std()) < 1.5:  # grey levels: nothing for ECC to hold on to
                return fail(i, j, "textureless")
        cc = -1.0
        try:
            for scale in (0.25, 0.5, 1.0):
                size = (max(int(img_j.shape[1] * scale), 8), max(int(img_j.shape[0] * scale), 8))
                Ws = W.copy()
                Ws[:, 2] *= scale
                tj, ti = cv2.resize(img_j, size, interpolation=cv2.INTER_AREA), cv2.resize(img_i, size,
                                                                                          interpolation=cv2.INTER_AREA)
                mj = cv2.resize(m_j, size, interpolation=cv2.INTER_NEAREST)
                mi = cv2.resize(m_i, size, interpolation=cv2.INTER_NEAREST)
                cc, found = cv2.findTransformECCWithMask(tj, ti, mj, mi, Ws, cv2.MOTION_EUCLIDEAN, crit, 5)
                W = np.array(found, dtype=np.float32)
                W[:, 2] /= scale
        except cv2.error:
            return fail(i, j, "dense-diverged")
        if not np.isfinite(cc) or cc < self.cfg.bev_min_ecc:
            return fail(i, j, "dense-low-correlation", 0, float(cc))
        M, w = W[:, :2].astype(np.float64), W[:, 2].astype(np.float64)
        Rm = A @ M @ Ainv
        t = A @ w + a0 - Rm @ a0
        dx, dy, dyaw = float(t[0]), float(t[1]), float(np.arctan2(Rm[1, 0], Rm[0, 0]))
        dt = t_j - t_i
        if dt > 0 and np.hypot(dx, dy) / dt > self.cfg.max_speed_mps:
            return fail(i, j, "implausible-motion", 0, float(cc))
        fit = dense_alignment_cov(img_j, img_i, m_j, m_i, W, g, (u0, v0))
        return OdometryResult(i, j, "ok", make_delta(self.cfg, i, j, dx, dy, dyaw, fit, f"{self.name}-dense"),
                              0, float(cc))

    def _register_features(self, fi: _Feat, fj: _Feat) -> OdometryResult:
        i, t_i, xy_i, d_i = fi[:4]
        j, t_j, xy_j, d_j = fj[:4]
        cfg = self.cfg
        if len(xy_i) < cfg.min_inliers or len(xy_j) < cfg.min_inliers:
            return fail(i, j, "few-features")
        ia, ib = self.feat.match(d_i, d_j)
        if len(ia) < cfg.min_inliers:
            return fail(i, j, "few-matches", len(ia))
        dst, src = xy_i[ia], xy_j[ib]  # p_i = R p_j + t
        cv2.setRNGSeed(0)
        M, mask = cv2.estimateAffinePartial2D(src.astype(np.float32), dst.astype(np.float32), method=cv2.RANSAC,
                                              ransacReprojThreshold=cfg.bev_ransac_m, maxIters=3000,
                                              confidence=0.999, refineIters=10)
        if M is None or mask is None or int(mask.sum()) < cfg.min_inliers:
            return fail(i, j, "few-inliers", 0 if mask is None else int(mask.sum()))
        scale = float(np.hypot(M[0, 0], M[1, 0]))
        if abs(scale - 1.0) > cfg.bev_max_scale_dev:
            return fail(i, j, "scale-mismatch", int(mask.sum()))
        inl = mask.ravel().astype(bool)
        for _ in range(2):
            R, t = rigid_fit_2d(src[inl], dst[inl])
            r = np.linalg.norm(dst - (src @ R.T + t), axis=1)
            inl = r < cfg.bev_ransac_m
            if inl.sum() < cfg.min_inliers:
                return fail(i, j, "few-inliers", int(inl.sum()))
        R, t = rigid_fit_2d(src[inl], dst[inl])
        cov, rms = rigid_fit_cov(src[inl], dst[inl], R, t)
        dx, dy, dyaw = float(t[0]), float(t[1]), float(np.arctan2(R[1, 0], R[0, 0]))
        dt = t_j - t_i
        if dt > 0 and np.hypot(dx, dy) / dt > cfg.max_speed_mps:
            return fail(i, j, "implausible-motion", int(inl.sum()), rms)
        return OdometryResult(i, j, "ok", make_delta(cfg, i, j, dx, dy, dyaw, cov, self.name), int(inl.sum()), rms)
