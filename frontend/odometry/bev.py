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

# frame, t, xy_ground_m (N, 2), descriptors, BEV image (HxW uint8), its eroded valid mask (HxW uint8)
_Feat = tuple[int, float, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]


def frame_angles(frame: OdometryFrame, camera: CameraMount) -> tuple[float, float]:
    """(pitch_rad, roll_rad) of a frame: its own, else the mount's (sequence.yaml), else 0."""
    pitch = frame.pitch_rad if frame.pitch_rad is not None else np.deg2rad(camera.pitch_deg or 0.0)
    roll = frame.roll_rad if frame.roll_rad is not None else np.deg2rad(camera.roll_deg or 0.0)
    return float(pitch), float(roll)


def _highpass(img: np.ndarray, mask: np.ndarray, sigma_px: float = 6.0) -> np.ndarray:
    """float32 image minus its masked Gaussian blur (normalised by the blurred mask, so the dark
    area outside the BEV's footprint does not leak in), zero outside the mask: removes vignetting
    and exposure gradients, which are fixed to the camera and would pull a dense fit to zero motion."""
    m = (mask > 0).astype(np.float32)
    f = img.astype(np.float32) * m
    low = cv2.GaussianBlur(f, (0, 0), sigma_px) / np.maximum(cv2.GaussianBlur(m, (0, 0), sigma_px), 1e-3)
    return (f - low) * m


class BevOdometry(PairwiseSource):
    """``push(frame)`` with ``frame.image`` -> the planar delta since the previous frame (see module)."""

    name = "bev"

    def __init__(self, cfg: OdometryConfig, camera: CameraMount, ipm: IpmConfig | None = None) -> None:
        self.cfg = cfg
        self.camera = camera
        self.ipm = PinholeIpm(ipm or IpmConfig(), camera.intrinsics, camera.height_m)
        self.feat = Features(cfg)
        self._kernel = np.ones((9, 9), np.uint8)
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
        0.5 m + 30 % of the prediction) if ``bev_dense_fallback``."""
        res = self._register_features(fi, fj)
        if res.ok and self.cfg.bev_dense_refine:
            assert res.delta is not None
            d = res.delta
            dense = self._register_dense(fi, fj, (d.dx, d.dy, d.dyaw))
            if (dense.ok and dense.delta is not None and dense.residual >= self.cfg.bev_refine_min_ecc
                    and np.hypot(dense.delta.dx - d.dx, dense.delta.dy - d.dy) < 0.3
                    and abs(dense.delta.dyaw - d.dyaw) < np.deg2rad(1.0)):
                res = OdometryResult(res.frame_i, res.frame_j, "ok", replace(dense.delta, source=self.name),
                                     res.inliers, dense.residual)
        elif not res.ok and self.cfg.bev_dense_fallback:
            pred = self._predict(fj[1] - fi[1])
            dense = self._register_dense(fi, fj, pred)
            if dense.ok and dense.delta is not None and (
                    self._last is None
                    or np.hypot(dense.delta.dx - pred[0], dense.delta.dy - pred[1]) < 0.5 + 0.3 * np.hypot(*pred[:2])):
                res = dense
        if res.ok:
            assert res.delta is not None
            self._last = (res.delta.dx, res.delta.dy, res.delta.dyaw, fj[1] - fi[1])
        return res

    def _predict(self, dt: float) -> tuple[float, float, float]:
        """Constant-velocity guess of the next delta from the last good one (zero without one)."""
        if self._last is None or self._last[3] <= 0 or dt <= 0:
            return 0.0, 0.0, 0.0
        k = min(dt / self._last[3], 3.0)
        return self._last[0] * k, self._last[1] * k, self._last[2] * k

    def _register_dense(self, fi: _Feat, fj: _Feat, init: tuple[float, float, float]) -> OdometryResult:
        """ECC (Euclidean, masked, high-passed, coarse to fine) of BEV j onto BEV i from ``init``."""
        i, t_i, _, _, img_i, m_i = fi
        j, t_j, _, _, img_j, m_j = fj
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
                cc, Ws = cv2.findTransformECCWithMask(tj, ti, mj, mi, Ws, cv2.MOTION_EUCLIDEAN, crit, 5)
                W = Ws.copy()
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
        s_px = 0.5 * g  # ECC gives no covariance: half a BEV pixel per axis, that over 10 m in yaw
        fit = np.diag([s_px**2, s_px**2, (s_px / 10.0) ** 2])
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
