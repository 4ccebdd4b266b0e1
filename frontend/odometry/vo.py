"""Monocular visual odometry: essential matrix + recoverPose, metric scale from the camera height.

For a pair (i, j): features (SIFT/ORB) in the full images, ratio-test matches, pixel coordinates
undistorted to the ideal pinhole (``Intrinsics.rays``, then K). ``cv2.findEssentialMat`` with
USAC_MAGSAC (OpenCV 5 may return several stacked 3x3 candidates: each is tried with recoverPose and
the one with the most points in front wins) gives ``x_j = R x_i + t`` in the camera frames with
``|t| = 1``; recoverPose also triangulates the inliers in camera i's frame at that unit baseline.

Scale: an inlier whose pixel in frame i sees the ground within ``vo_max_ground_m`` has a metric
range from the ground plane (``ground_from_pixel`` with the known height, pitch and roll); its
triangulated range at unit baseline gives a scale sample ``s_k = range_metric / range_unit``.
The scale is the median of the samples consistent with the median (within 3 robust sigmas or
5 %); off-ground points (walls, cars) fall out as inconsistent. Its relative standard error is the
median's (1 % at least) and that of the attitude (a pitch error d moves a ground point at range r by
about r d / h, d the calibrator's sigma or ``ground_attitude_sigma_deg``). Frame j's ground points (with its own attitude) check frame i's: where both give a
scale, the pair takes their weighted mean, and where they disagree beyond 3 sigmas, a standard error
of at least half their difference. With fewer than ``vo_min_ground``
consistent samples in frame i, or a robust spread above 25 %, the pair has no measured scale: with
``vo_cv_scale`` the unit translation is scaled to the last measured speed (source ``vo-cv``, a
step-length sigma of ``vo_cv_sigma_frac`` and ``vo_cv_accel_mps2`` per second the speed is old, none past
``vo_cv_max_age_s``; a direction of travel more than ``vo_cv_arc_deg`` from
the arc of the measured rotation is replaced by the arc's, as such pairs can get it very wrong), else
the status is ``no-scale``.

Body frame: ``R_body_from_cam(pitch, roll)`` per frame (body origin = optical centre), so the
motion is ``t_body = R_bc_i @ (-R^T t) * s`` and ``R_bi_bj = R_bc_i @ R^T @ R_bc_j^T``; the planar
delta is (t_body x, y) and the yaw of R_bi_bj. A pair whose median feature flow is under half a
pixel is a standstill: a zero delta. Covariance: the scale's standard error times the step length
along the direction of motion, plus the OdometryConfig floor; a ``vo-cv`` step adds the relative
standard error of the speed it was scaled to. Statuses: ``no-image``, ``few-matches``, ``few-inliers``,
``no-scale``, ``implausible-motion``.
"""

from __future__ import annotations

import cv2
import numpy as np

from frontend.odometry.bev import frame_angles, frame_sigmas
from frontend.odometry.common import OdometryFrame, OdometryResult, PairwiseSource, fail, make_delta
from frontend.odometry.features import Features, to_gray
from fusion.core.camera import CameraMount, R_body_from_cam, ground_from_pixel
from fusion.core.config import OdometryConfig
from fusion.core.types import OdometryDelta, wrap_angle

# frame, t, raw pixels (N, 2), ideal (undistorted) pixels (N, 2), descriptors, pitch, roll, their sigmas (rad)
_Feat = tuple[int, float, np.ndarray, np.ndarray, np.ndarray | None, float, float, tuple[float, float]]


class MonoVo(PairwiseSource):
    """``push(frame)`` with ``frame.image`` -> the planar delta since the previous frame (see module);
    ``register_pair(a, b)`` for one pair without touching the stream's state."""

    name = "vo"

    def __init__(self, cfg: OdometryConfig, camera: CameraMount) -> None:
        self.cfg = cfg
        self.camera = camera
        self.intr = camera.intrinsics
        self.K = self.intr.K
        # the features' image is reduced to at most vo_max_width_px; the RANSAC threshold vo_ransac_px
        # is in that image's pixels, so it grows by 1 / reduction in the camera's
        self.reduction = min(1.0, cfg.vo_max_width_px / self.intr.width)
        self.feat = Features(cfg)
        self.reset()

    def reset(self) -> None:
        self._prev: _Feat | None = None
        self._speed: float | None = None  # m/s of the last pair with a measured scale
        self._speed_t: float | None = None  # when that pair ended (s)
        self._speed_rel_se = 0.0  # that speed's relative standard error

    def note_motion(self, delta: OdometryDelta, dt: float, t_end: float | None = None) -> None:
        """The chain's last good step sets the speed of the constant-speed guess (``vo-cv``), which
        otherwise came from VO's own last scaled pair, however old."""
        step = float(np.hypot(delta.dx, delta.dy))
        if dt > 0 and np.isfinite(step):
            self._speed = step / dt
            self._speed_t = t_end
            u = np.array([delta.dx, delta.dy]) / max(step, 1e-9)
            self._speed_rel_se = float(np.sqrt(max(u @ np.asarray(delta.cov)[:2, :2] @ u, 0.0))) / max(step, 1e-3)

    def features(self, frame: OdometryFrame) -> _Feat | None:
        if frame.image is None:
            return None
        pitch, roll = frame_angles(frame, self.camera)
        gray = to_gray(frame.image)
        s = self.reduction
        if s < 1.0:  # SIFT's cost grows with the pixels (4x for a 1080p frame against 960 wide)
            small = cv2.resize(gray, (int(round(gray.shape[1] * s)), int(round(gray.shape[0] * s))),
                               interpolation=cv2.INTER_AREA)
            uv, desc = self.feat.detect(small)
            # back to the camera's pixels (pixel centres), per axis: the rounded sizes differ a little
            uv = (uv + 0.5) * np.array([gray.shape[1] / small.shape[1], gray.shape[0] / small.shape[0]]) - 0.5
        else:
            uv, desc = self.feat.detect(gray)
        ideal = (self.intr.rays(uv) @ self.K.T)[:, :2] if len(uv) else np.zeros((0, 2))
        return frame.frame, frame.t, uv, ideal, desc, pitch, roll, frame_sigmas(frame, self.cfg)

    def _pose(self, p1: np.ndarray, p2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
        cv2.setRNGSeed(0)
        E, mask = cv2.findEssentialMat(p1, p2, self.K, method=cv2.USAC_MAGSAC, prob=0.999,
                                       threshold=self.cfg.vo_ransac_px / self.reduction)
        if E is None or mask is None or E.shape[0] < 3 or E.shape[0] % 3 != 0:
            return None
        best = None
        for k in range(E.shape[0] // 3):
            n, R, t, m, X = cv2.recoverPose(E[3 * k:3 * k + 3], p1, p2, self.K, distanceThresh=1e4,
                                            mask=mask.copy())
            if best is None or n > best[0]:
                best = (n, R, t, m, X)
        assert best is not None
        n, R, t, m, X = best
        return R, t.ravel(), m.ravel() > 0, X

    def register(self, fi: _Feat, fj: _Feat) -> OdometryResult:
        i, t_i, raw_i, p_i, d_i, pitch_i, roll_i, sig_i = fi
        j, t_j, raw_j, p_j, d_j, pitch_j, roll_j, sig_j = fj
        cfg = self.cfg
        ia, ib = self.feat.match(d_i, d_j)
        if len(ia) < max(cfg.min_inliers, 8):
            return fail(i, j, "few-matches", len(ia))
        p1, p2 = p_i[ia], p_j[ib]
        Rbc_i, Rbc_j = R_body_from_cam(pitch_i, roll_i), R_body_from_cam(pitch_j, roll_j)
        flow = float(np.median(np.linalg.norm(p2 - p1, axis=1)))
        if flow < 0.5:
            return OdometryResult(i, j, "ok", make_delta(cfg, i, j, 0.0, 0.0, 0.0, None, self.name), len(ia), flow)
        pose = self._pose(p1, p2)
        if pose is None:
            return fail(i, j, "few-inliers")
        R, t, inl, X = pose
        n_in = int(inl.sum())
        if n_in < cfg.min_inliers:
            return fail(i, j, "few-inliers", n_in)
        w = X[3]
        with np.errstate(divide="ignore", invalid="ignore"):
            P = (X[:3] / w).T  # in camera i's frame, unit baseline
        s, rel_se = self._two_view_scale(inl, P, P @ R.T + t, (raw_i[ia], pitch_i, roll_i, sig_i),
                                         (raw_j[ib], pitch_j, roll_j, sig_j))  # P_j = R P_i + t
        dt = t_j - t_i
        cv = s is None  # no measured scale: constant speed
        if s is None:
            speed = self._speed
            if not (cfg.vo_cv_scale and speed is not None and dt > 0):
                return fail(i, j, "no-scale", n_in)
            # the unit translation scaled to the last measured speed (a loose step length), which is as
            # old as the run of unscaled pairs: a vehicle changes its speed by about vo_cv_accel_mps2 a second
            age = 0.5 * (t_i + t_j) - (self._speed_t if self._speed_t is not None else t_i)
            if age > cfg.vo_cv_max_age_s:
                return fail(i, j, "no-scale", n_in)
            s = speed * dt
            rel_se = float(np.linalg.norm([cfg.vo_cv_sigma_frac, cfg.vo_cv_accel_mps2 * max(age, 0.0) / max(speed, 1.0),
                                           self._speed_rel_se]))
        elif dt > 0:
            self._speed, self._speed_t, self._speed_rel_se = s / dt, t_j, rel_se
        c_i = -R.T @ t * s  # camera j's centre in camera i's frame, metres
        t_body = Rbc_i @ c_i
        R_bb = Rbc_i @ R.T @ Rbc_j.T
        dx, dy, dyaw = float(t_body[0]), float(t_body[1]), float(np.arctan2(R_bb[1, 0], R_bb[0, 0]))
        step = float(np.hypot(dx, dy))
        if (cv and cfg.vo_cv_arc_deg is not None and step > 0
                and abs(wrap_angle(float(np.arctan2(dy, dx)) - 0.5 * dyaw)) > np.deg2rad(cfg.vo_cv_arc_deg)):
            # without ground points the essential matrix's direction of travel was off by up to 25 deg
            # (lateral errors to 1.4 m on 3 m steps); a camera moves roughly along its heading, so a
            # direction further than vo_cv_arc_deg from the arc of the measured rotation is replaced by it
            dx, dy = step * float(np.cos(0.5 * dyaw)), step * float(np.sin(0.5 * dyaw))
        if dt > 0 and step / dt > cfg.max_speed_mps:
            return fail(i, j, "implausible-motion", n_in)
        se = rel_se * step  # the step length's standard error, m
        u = np.array([dx, dy]) / max(step, 1e-9)
        fit = np.zeros((3, 3))
        if cv:
            # no ground points to scale it: the pair's geometry is weak, and its rotation and direction
            # of motion were measured 1-2.5 deg off on the simulator where the step length was fine
            fit[:2, :2] = se**2 * np.eye(2)
            fit[2, 2] = np.deg2rad(cfg.vo_cv_sigma_yaw_deg) ** 2
        else:
            fit[:2, :2] = se**2 * np.outer(u, u)  # along the direction of motion
        source = f"{self.name}-cv" if cv else self.name
        return OdometryResult(i, j, "ok", make_delta(cfg, i, j, dx, dy, dyaw, fit, source), n_in, rel_se)

    def _two_view_scale(self, inl: np.ndarray, P_i: np.ndarray, P_j: np.ndarray,
                        view_i: tuple[np.ndarray, float, float, tuple[float, float]],
                        view_j: tuple[np.ndarray, float, float, tuple[float, float]]) -> tuple[float | None, float]:
        """The scale and its relative standard error from frame i's ground points, checked against frame
        j's, each with its own attitude: a wrong pitch in one frame (1.7 deg on car-suburban seed 32, for
        a scale 43 % short) shows as the two disagreeing, and the pair's scale is then only as good as
        their difference. Frame j's alone scales no pair (on the car regimes such pairs were worse than
        the constant-speed guess)."""
        first = self._scale(inl, P_i, *view_i)
        if first is None:
            return None, float("nan")
        second = self._scale(inl, P_j, *view_j)
        if second is None:
            return first
        (s1, e1), (s2, e2) = first, second
        w1, w2 = 1.0 / e1**2, 1.0 / e2**2
        log_s = (w1 * np.log(s1) + w2 * np.log(s2)) / (w1 + w2)
        d = abs(float(np.log(s1 / s2)))
        se = float(np.sqrt(1.0 / (w1 + w2)))
        if d > 3.0 * np.hypot(e1, e2):  # they disagree: one of the two is wrong, and which is not known
            se = float(np.hypot(se, 0.5 * d))
        return float(np.exp(log_s)), se

    def _scale(self, inl: np.ndarray, P: np.ndarray, uv: np.ndarray, pitch: float, roll: float,
               sig: tuple[float, float]) -> tuple[float, float] | None:
        """Metres per unit of the unit-baseline reconstruction ``P`` (N, 3, in this frame's camera) from
        the inliers ``inl`` whose pixels ``uv`` see the ground (see module): (scale, its relative
        standard error: the samples' and the attitude's), or None."""
        cfg = self.cfg
        g = ground_from_pixel(self.intr, self.camera.height_m, pitch, roll, uv)
        rg = np.hypot(g[:, 0], g[:, 1])
        cand = inl & np.isfinite(rg) & (rg > 1.0) & (rg < cfg.vo_max_ground_m) & np.all(np.isfinite(P), axis=1)
        cand &= P[:, 2] > 0
        if cfg.vo_max_lateral_m is not None:
            cand &= np.abs(g[:, 1]) < cfg.vo_max_lateral_m
        need = cfg.vo_min_ground
        if cand.sum() < need:
            return None
        h = self.camera.height_m
        r_metric = np.sqrt(rg[cand] ** 2 + h**2)
        s_k = r_metric / np.linalg.norm(P[cand], axis=1)
        s = float(np.median(s_k))
        keep = np.ones(len(s_k), bool)
        for _ in range(2):
            mad = 1.4826 * float(np.median(np.abs(s_k - s)))
            keep = np.abs(s_k - s) < max(3.0 * mad, 0.05 * s)
            if keep.sum() < need:
                return None
            s = float(np.median(s_k[keep]))
        spread = 1.4826 * float(np.median(np.abs(s_k[keep] - s)))
        if not (s > 0 and np.isfinite(s)) or spread > 0.25 * s:
            return None
        # standard error of a median, with a floor of 1 % for the few-sample case; a pitch error d tilts
        # the ground plane and moves a point at range r by about r d / h (a roll error, y d / h)
        stat = max(1.2533 * spread / np.sqrt(keep.sum()) / s, 0.01)
        gk = g[cand][keep]
        att = np.hypot(float(np.median(gk[:, 0])) * sig[0], float(np.median(gk[:, 1])) * sig[1]) / h
        return s, float(np.hypot(stat, att))
