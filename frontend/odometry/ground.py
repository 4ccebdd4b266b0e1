"""Ground-plane odometry: the motion between consecutive frames from the homography of their ground
features, metric through the camera height.

The road in front of a ground vehicle's camera is a plane at a known distance (``camera.height_m``).
Its homography between frames i and j, decomposed as in frontend/ground.py, gives the rotation R and
the translation t / d with ``X_j = R X_i + t``; with d the camera height, camera j's centre in camera
i's frame is ``c = -R^T t d``. Unlike the essential matrix (``vo``), a plane's homography is not
degenerate when most features lie on the road, and its scale comes from the whole fit rather than a
median of per-point ratios. Body frame as in ``vo``: ``t_body = R_bc_i @ c`` and
``R_bi_bj = R_bc_i @ R^T @ R_bc_j^T`` with the frames' pitch and roll; the planar delta is (t_body x,
y) and the yaw of R_bi_bj. The features are those of the ground-flow calibrator (the ``flow_*``
settings of the calibration section); a frame that carries them (``OdometryFrame.ground``, set by the
pipeline when the calibrator has measured that frame) is not detected again.

Two solvers (``odometry.ground_solver``): ``homography``, the decomposition above, which estimates the
plane's normal from the pair itself; ``plane`` (:func:`plane_motion`), PnP of the inliers back-projected
onto the plane that the frame's attitude gives, which a camera near level needs (its road is a narrow
band of rows, where the homography's normal and step length trade off); ``auto`` (default) computes
both and keeps the one with the smaller position covariance.

Covariance: the spread of (dx, dy, dyaw) over ``ground_bootstrap`` resamples of the inliers (seeded),
for ``plane`` plus the attitude's sigma propagated, plus the OdometryConfig floor. Statuses: ``no-image``,
``few-ground-matches`` (fewer than ``min_inliers`` features, matches or inliers), ``no-ground-plane``,
``plane-mismatch`` (the two solvers disagree by half the step), ``implausible-motion``.

Measured on set-like seeds 11 and 12 with the true attitude (311 pairs, benchmarks/bench_odometry.py
for the chained figures): per-pair position error p95 0.10 m against 0.27 m for ``vo``, from features
the fused calibrator has already computed.
"""

from __future__ import annotations

import cv2
import numpy as np

from frontend.ground import GroundFeatures, GroundFit, GroundKeypoints, GroundPair
from frontend.odometry.bev import frame_angles, frame_sigmas
from frontend.odometry.common import OdometryFrame, OdometryResult, PairwiseSource, fail, make_delta
from frontend.odometry.features import to_gray
from fusion.core.camera import CameraMount, R_body_from_cam, ground_points_cam
from fusion.core.config import CalibrationConfig, OdometryConfig

# frame, t, keypoints, pitch, roll, whether those are known (else zeros: no calibration, no mount given),
# their sigmas (None: not given), the calibrator's fit of these keypoints with the previous frame's
_Feat = tuple[int, float, GroundKeypoints, float, float, bool, tuple[float, float], GroundPair | None]


class GroundOdometry(PairwiseSource):
    """``push(frame)`` with ``frame.image`` (or ``frame.ground``) -> the planar delta since the
    previous frame (see module); ``register_pair(a, b)`` for one pair without touching the stream."""

    name = "ground"

    def __init__(self, cfg: OdometryConfig, camera: CameraMount, calibration: CalibrationConfig | None = None
                 ) -> None:
        self.cfg = cfg
        self.camera = camera
        self.features_of = GroundFeatures(calibration or CalibrationConfig(), camera)
        self.reset()

    def reset(self) -> None:
        self._prev: _Feat | None = None

    def features(self, frame: OdometryFrame) -> _Feat | None:
        pitch, roll = frame_angles(frame, self.camera)
        kp, pair = frame.ground, frame.ground_pair
        if kp is None:
            if frame.image is None:
                return None
            kp, pair = self.features_of.detect(self.features_of.prepare(to_gray(frame.image)), pitch, roll), None
        known = frame.pitch_rad is not None or self.camera.pitch_deg is not None
        return frame.frame, frame.t, kp, pitch, roll, known, frame_sigmas(frame, self.cfg), pair

    @staticmethod
    def _planar(R: np.ndarray, t: np.ndarray, h: float, Rbc_i: np.ndarray, Rbc_j: np.ndarray
                ) -> tuple[float, float, float]:
        c_i = -R.T @ t * h  # camera j's centre in camera i's frame, metres
        t_body = Rbc_i @ c_i
        R_bb = Rbc_i @ R.T @ Rbc_j.T
        return float(t_body[0]), float(t_body[1]), float(np.arctan2(R_bb[1, 0], R_bb[0, 0]))

    def register(self, fi: _Feat, fj: _Feat) -> OdometryResult:
        i, t_i, k_i, pitch_i, roll_i, known_i, sig_i, _ = fi
        j, t_j, k_j, pitch_j, roll_j, _known, _sig, pair = fj
        cfg = self.cfg
        Rbc_i, Rbc_j = R_body_from_cam(pitch_i, roll_i), R_body_from_cam(pitch_j, roll_j)
        n_prior = -Rbc_i[2]  # the body's down axis in camera i: (R_bc^T e_z) negated
        if pair is None or pair.k0 is not k_i or pair.k1 is not k_j:  # no fit of these two frames to reuse
            got = self.features_of.pair(k_i, k_j, cfg.min_inliers, cfg.ground_bootstrap, np.random.default_rng(0))
            if isinstance(got, str):
                return fail(i, j, got)
            pair = got
        fit, draws = pair.for_prior(n_prior, cfg.ground_bootstrap)
        if fit is None:
            return fail(i, j, "no-ground-plane", pair.inliers)
        if fit.inliers < cfg.min_inliers or fit.inliers < cfg.ground_min_inlier_ratio * fit.matches:
            return fail(i, j, "few-ground-matches", fit.inliers)
        h = self.camera.height_m
        x, cov = np.array(self._planar(fit.R, fit.t, h, Rbc_i, Rbc_j)), None
        if cfg.ground_solver != "plane":
            cov = self._bootstrap(draws, h, Rbc_i, Rbc_j, x)
        if cfg.ground_solver != "homography" and (known_i or cfg.ground_solver == "plane"):
            # (without an attitude the plane would be the level one: auto keeps the homography's own)
            got_plane = plane_motion(fit, h, pitch_i, roll_i, Rbc_j, sig_i, cfg.ground_bootstrap)
            apart = None if got_plane is None else float(np.hypot(*(got_plane[0][:2] - x[:2])))
            if apart is not None and apart > 0.5 * max(float(np.hypot(*x[:2])), 0.5):
                # the attitude's plane and the homography's give steps that differ by half: either is
                # wrong, and on sim kitti-like seed 12 the homography then erred by 0.37 m per 0.78 m
                return fail(i, j, "plane-mismatch", fit.inliers)
            if got_plane is not None and (cfg.ground_solver == "plane" or cov is None
                                          or np.trace(got_plane[1][:2, :2]) < np.trace(cov[:2, :2])):
                x, cov = got_plane
            elif cfg.ground_solver == "plane":
                return fail(i, j, "no-ground-plane", fit.inliers)
        dx, dy, dyaw = (float(v) for v in x)
        if not np.all(np.isfinite([dx, dy, dyaw])):
            return fail(i, j, "no-ground-plane", fit.inliers)
        step = float(np.hypot(dx, dy))
        dt = t_j - t_i
        if dt > 0 and step / dt > cfg.max_speed_mps:
            return fail(i, j, "implausible-motion", fit.inliers)
        residual = self._residual(fit)
        return OdometryResult(i, j, "ok", make_delta(cfg, i, j, dx, dy, dyaw, cov, self.name), fit.inliers, residual)

    def _bootstrap(self, draws: list[tuple[np.ndarray, np.ndarray, np.ndarray]], h: float, Rbc_i: np.ndarray,
                   Rbc_j: np.ndarray, x0: np.ndarray) -> np.ndarray | None:
        """Covariance (dx, dy, dyaw) from the spread over the bootstrap resamples' decompositions."""
        if len(draws) < 3:
            return None  # the floor alone
        d = np.array([self._planar(R, t, h, Rbc_i, Rbc_j) for R, t, _n in draws]) - x0
        d[:, 2] = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
        return d.T @ d / (len(d) - 1)

    @staticmethod
    def _residual(fit: GroundFit) -> float:
        """RMS transfer error of the inliers through the kept decomposition, pixels."""
        H = fit.R + np.outer(fit.t, fit.n)
        pa = np.concatenate([fit.a, np.ones((fit.inliers, 1))], axis=1) @ H.T
        pb = pa[:, :2] / pa[:, 2:3]
        return float(np.sqrt(np.mean(np.sum((pb - fit.b) ** 2, axis=1))) * fit.f)


def plane_motion(fit: GroundFit, h: float, pitch: float, roll: float, Rbc_j: np.ndarray,
                 sigma_rad: tuple[float, float], n_boot: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(dx, dy, dyaw) and its covariance from the inliers of ``fit`` with the ground plane *given* by the
    first frame's attitude (``pitch``, ``roll``, radians) and the camera height ``h``: the first frame's
    points are back-projected onto that plane and the second camera's pose is their PnP solution.

    The homography's own decomposition also estimates the plane (its normal and the translation over
    the distance), which a camera near level sees over a narrow band of rows: there the two trade off
    and the step's length scatters (sim kitti-like seed 12, 146 pairs, true attitude: median |length
    error| 4.3 %, p90 20 %, against 0.9 % and 2.6 % given the plane). Here the plane's error is the
    attitude's, which enters the covariance through ``sigma_rad`` (pitch, roll: central differences),
    the points' through ``n_boot`` bootstrap resamples of the inliers (seeded). None: no solution."""
    def solve(p: float, r: float, idx: np.ndarray | None, guess: tuple[np.ndarray, np.ndarray] | None
              ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]] | None:
        a, b = (fit.a, fit.b) if idx is None else (fit.a[idx], fit.b[idx])
        X = ground_points_cam(np.concatenate([a, np.ones((len(a), 1))], axis=1), h, p, r)
        keep = np.isfinite(X[:, 0])  # rays that meet the plane ahead
        if np.count_nonzero(keep) < 6:
            return None
        X = X[keep]
        uv = np.ascontiguousarray(b[keep], dtype=np.float64)
        if guess is None:
            ok, rv, tv = cv2.solvePnP(X, uv, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
            if not ok:
                return None
        else:
            rv, tv = guess[0].copy(), guess[1].copy()
        rv, tv = cv2.solvePnPRefineLM(X, uv, np.eye(3), None, rv, tv)
        R = cv2.Rodrigues(rv)[0]
        return np.array(GroundOdometry._planar(R, tv.ravel(), 1.0, R_body_from_cam(p, r), Rbc_j)), (rv, tv)

    main = solve(pitch, roll, None, None)
    if main is None or not np.all(np.isfinite(main[0])):
        return None
    x0, guess = main
    cov = np.zeros((3, 3))
    for k, s in enumerate(sigma_rad):
        dp, dr = (s, 0.0) if k == 0 else (0.0, s)
        up, down = solve(pitch + dp, roll + dr, None, guess), solve(pitch - dp, roll - dr, None, guess)
        if up is None or down is None:
            return None
        d = 0.5 * (up[0] - down[0])
        cov += np.outer(d, d)
    if n_boot >= 3:
        rng = np.random.default_rng(0)
        draws = [solve(pitch, roll, rng.integers(0, len(fit.a), len(fit.a)), guess) for _ in range(n_boot)]
        e = np.array([d[0] for d in draws if d is not None]) - x0
        if len(e) >= 3:
            e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
            cov += e.T @ e / (len(e) - 1)
    return x0, cov
