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

import cv2
import numpy as np

from frontend.ipm import PinholeIpm
from frontend.odometry.common import (
    OdometryFrame,
    OdometryResult,
    fail,
    make_delta,
    rigid_fit_2d,
    rigid_fit_cov,
)
from frontend.odometry.features import Features, to_gray
from fusion.core.camera import CameraMount
from fusion.core.config import IpmConfig, OdometryConfig

_Feat = tuple[int, float, np.ndarray, np.ndarray | None]  # frame, t, xy_ground_m (N, 2), descriptors


def frame_angles(frame: OdometryFrame, camera: CameraMount) -> tuple[float, float]:
    """(pitch_rad, roll_rad) of a frame: its own, else the mount's (sequence.yaml), else 0."""
    pitch = frame.pitch_rad if frame.pitch_rad is not None else np.deg2rad(camera.pitch_deg or 0.0)
    roll = frame.roll_rad if frame.roll_rad is not None else np.deg2rad(camera.roll_deg or 0.0)
    return float(pitch), float(roll)


class BevOdometry:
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

    def features(self, frame: OdometryFrame) -> _Feat | None:
        """Ground-metre features of one frame, or None without an image."""
        if frame.image is None:
            return None
        pitch, roll = frame_angles(frame, self.camera)
        bev = self.ipm.project(to_gray(frame.image), pitch, roll)
        mask = cv2.erode(bev.valid.astype(np.uint8) * 255, self._kernel)
        uv, desc = self.feat.detect(bev.image, mask)
        return frame.frame, frame.t, bev.ground_from_px(uv) if len(uv) else np.zeros((0, 2)), desc

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        f = self.features(frame)
        prev = self._prev
        if f is not None:
            self._prev = f
        if prev is None:
            return None
        if f is None:
            return fail(prev[0], frame.frame, "no-image")
        return self.register(prev, f)

    def register_pair(self, a: OdometryFrame, b: OdometryFrame) -> OdometryResult:
        fa, fb = self.features(a), self.features(b)
        if fa is None or fb is None:
            return fail(a.frame, b.frame, "no-image")
        return self.register(fa, fb)

    def register(self, fi: _Feat, fj: _Feat) -> OdometryResult:
        i, t_i, xy_i, d_i = fi
        j, t_j, xy_j, d_j = fj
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
