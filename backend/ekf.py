"""An extended Kalman filter (filterpy) over the same measurement models as the factor graph.

State (local frame = working CRS - origin): ``[x_m, y_m, yaw_rad, bias_x_m, bias_y_m]`` (the bias only
with ``backend.gps_bias``), kept as a column (n, 1) as filterpy's ExtendedKalmanFilter wants; every z is
passed as (2, 1) (a (2,) z silently broadcasts the state to (n, 2)), and yaw is wrapped after predict and
update.

- Predict, per frame: the odometry (dx, dy, dyaw) in the body frame, process noise = its covariance
  rotated into the world; no odometry: zero motion with ``no_odometry_sigma_*``. The bias decays by
  phi = exp(-dt/tau) with process noise s^2 (1 - phi^2) (first-order Gauss-Markov, as in the graph).
- GPS at time t_g in (t_{k-1}, t_k] is applied after predicting to frame k, as
  ``z = p_k + R(yaw_k) u + bias + white``, where ``u`` is the translation of Exp(-(1 - alpha) xi), the
  odometry's share from t_g to t_k seen from frame k (the same interpolation as the graph's GPS node); its
  share of the odometry covariance is added to R. Innovations beyond ``online.gps_gate_sigma`` are
  rejected, those beyond ``backend.kernel_k`` down-weighted (Huber: R scaled by d/k).
- A visual fix of the current frame: ``z = p_k``, gated by ``online.fix_gate_sigma``, Huber-weighted.
  A fix for an earlier frame cannot be applied by a filter and is counted in ``n_fixes_late``.
- Heading bootstrap as in backend.online (``backend.causal.bootstrap_done``, path and frame rules only): until then,
  the start pose comes from the batch smoother on the history so far, and the filter is re-run over the
  (short) history from it, without the fixes the batch rejected.
"""

from __future__ import annotations

import math
from typing import Any

import gtsam
import numpy as np

from backend import factors as fx
from backend.batch import BatchSmoother, check_frames
from backend.causal import CausalInputs, bootstrap_done
from backend.graph import gps_white_sigma
from backend.motion_prior import RECENT_GPS, causal_prior
from fusion.core.config import BackendConfig, OnlineConfig
from fusion.core.errors import InputError
from fusion.core.types import AbsoluteFix, Estimate, GpsFix, OdometryDelta, wrap_angle

INITIAL_POSITION_SIGMA_M = 100.0
#: the start heading comes from the batch smoother on the same history: its sigma is that batch marginal
#: doubled (the filter re-uses those measurements), and at least this
START_HEADING_MIN_SIGMA_DEG = 2.0


class EkfFilter(CausalInputs):
    """Causal EKF with the interface of :class:`backend.online.OnlineSmoother`
    (add_gps, add_fix, add_frame)."""

    def __init__(
        self,
        cfg: BackendConfig | None = None,
        online: OnlineConfig | None = None,
        origin_xy: np.ndarray | tuple[float, float] | None = None,
    ) -> None:
        self.cfg = cfg or BackendConfig()
        self.online = online or OnlineConfig()
        self.origin: np.ndarray | None = (
            None if origin_xy is None else np.round(np.asarray(origin_xy, dtype=np.float64))
        )
        self.dim = 5 if self.cfg.gps_bias else 3
        self.kf: Any = None  # filterpy.kalman.ExtendedKalmanFilter, made on the first frame
        self._pending_gps: list[GpsFix] = []
        self._recent_gps: list[GpsFix] = []  # the GPS fixes applied last, for a pair without odometry
        self._pending_fixes: list[AbsoluteFix] = []
        self._history: list[tuple[int, float, OdometryDelta | None, list[GpsFix], list[AbsoluteFix]]] = []
        self._path_m = 0.0
        self._bootstrapping = True
        self._last_t: float | None = None
        self._last_rel: tuple[gtsam.Pose2, np.ndarray] | None = None
        self.n_fixes_rejected = 0
        self.n_fixes_late = 0
        self.n_gps_rejected = 0
        self.n_odometry_unmatched = 0
        self._start_yaw_sigma = math.radians(self.cfg.heading_prior_sigma_deg)
        self._frame: int | None = None

    # -- inputs --------------------------------------------------------------------------------------

    def add_frame(self, frame: int, t: float, odometry: OdometryDelta | None) -> Estimate:
        """Predict to the frame, apply its GPS and fixes; returns the filtered estimate (world frame)."""
        if self.origin is None:
            self.origin = np.zeros(2)
        if (
            self._frame is not None
            and self._history
            and t <= self._history[-1][1]
            or (self._last_t is not None and t <= self._last_t)
        ):
            raise InputError(None, f"frame {frame}: time {t!r} s does not increase", field="t")
        if odometry is not None and not (
            self._frame is not None and odometry.frame_i == self._frame and odometry.frame_j == int(frame)
        ):
            self.n_odometry_unmatched += (
                1  # not from the previous frame to this one: the motion prior instead
            )
            odometry = None
        gps_now = sorted(
            [g for g in self._pending_gps if g.t <= t + self.cfg.gps_time_tol_s], key=lambda g: g.t
        )
        self._pending_gps = [g for g in self._pending_gps if g.t > t + self.cfg.gps_time_tol_s]
        fixes_now = [f for f in self._pending_fixes if f.frame == frame]
        self.n_fixes_late += sum(1 for f in self._pending_fixes if f.frame != frame)
        self._pending_fixes = []
        self._history.append((int(frame), float(t), odometry, gps_now, fixes_now))
        self._frame = int(frame)
        if odometry is not None:
            self._path_m += math.hypot(odometry.dx, odometry.dy)
        if self._bootstrapping:
            if not any(h[3] or h[4] for h in self._history):
                # nothing absolute yet: no start to solve for (an ill-posed system); a wide placeholder
                s = fx.FIRST_POSITION_SIGMA_M
                o = self.origin if self.origin is not None else np.zeros(2)
                return Estimate(int(frame), float(t), float(o[0]), float(o[1]), 0.0,
                                np.diag([s * s, s * s, math.pi**2]))
            self._rerun_history()
            # path and frame rules only: the EKF's own heading sigma is linearised at the (maybe wrong)
            # heading and was measured to end the bootstrap too early (diverged on one of 10 set-like seeds)
            if bootstrap_done(self._path_m, len(self._history), float("inf")):
                self._bootstrapping = False
                self._history = []
        else:
            self._step(frame, t, odometry, gps_now, fixes_now)
        return self._estimate(frame, t)

    # -- filter --------------------------------------------------------------------------------------

    def _rerun_history(self) -> None:
        """Re-run the filter over the short history from the start heading of the batch smoother on it
        (robust: staged kernels and the inlier refit), leaving out the fixes the batch rejected."""
        assert self.origin is not None
        ids = np.array([h[0] for h in self._history])
        ts = np.array([h[1] for h in self._history])
        ids, ts = check_frames(ids, ts)
        odometry = [h[2] for h in self._history if h[2] is not None]
        gps = [g for h in self._history for g in h[3]]
        fixes = [f for h in self._history for f in h[4]]
        bs = BatchSmoother(self.cfg)
        bs.build(ids, ts, gps, fixes, odometry, origin_xy=self.origin)
        bs.optimize(covariances=False)
        assert bs.builder is not None and bs.result is not None and bs.graph is not None
        start = bs.result.atPose2(fx.frame_key(0))
        try:
            yaw_var = gtsam.Marginals(bs.graph, bs.result).marginalCovariance(fx.frame_key(0))[2, 2]
        except RuntimeError:  # one GPS fix and no fix yet: the heading is not determined at all
            yaw_var = math.radians(self.cfg.heading_prior_sigma_deg) ** 2
        self._start_yaw_sigma = float(
            np.clip(
                2.0 * np.sqrt(yaw_var),
                math.radians(START_HEADING_MIN_SIGMA_DEG),
                math.radians(self.cfg.heading_prior_sigma_deg),
            )
        )
        rejected = {id(bs.builder.specs[s].fix) for s in bs.fix_outlier_slots}  # type: ignore[union-attr]
        self.kf = None
        self._last_t = None
        self._recent_gps = []
        self.n_fixes_rejected = len(rejected)  # the re-run counts the whole history again
        self.n_gps_rejected = 0
        for frame, t, odo, g, f in self._history:
            self._step(
                frame,
                t,
                odo,
                g,
                [x for x in f if id(x) not in rejected],
                start=start if self.kf is None else None,
            )

    def _init(self, start: gtsam.Pose2) -> None:
        from filterpy.kalman import ExtendedKalmanFilter  # here: its import (scipy, matplotlib) takes ~1.4 s

        kf = ExtendedKalmanFilter(dim_x=self.dim, dim_z=2)
        kf.x = np.zeros((self.dim, 1))
        kf.x[0, 0], kf.x[1, 0], kf.x[2, 0] = start.x(), start.y(), start.theta()
        sp = INITIAL_POSITION_SIGMA_M
        diag = [sp**2, sp**2, self._start_yaw_sigma**2]
        if self.dim == 5:
            diag += [self.cfg.gps_bias_sigma_m**2] * 2
        kf.P = np.diag(diag)
        self.kf = kf

    def _predict(self, rel: gtsam.Pose2, cov: np.ndarray, dt: float) -> None:
        kf = self.kf
        assert kf is not None
        x = kf.x[:, 0]
        c, s = math.cos(x[2]), math.sin(x[2])
        dx, dy = rel.x(), rel.y()
        F = np.eye(self.dim)
        F[0, 2] = -s * dx - c * dy
        F[1, 2] = c * dx - s * dy
        J = np.eye(3)
        J[:2, :2] = [[c, -s], [s, c]]
        Q = np.zeros((self.dim, self.dim))
        Q[:3, :3] = J @ cov @ J.T
        xn = x.copy()
        xn[0] += c * dx - s * dy
        xn[1] += s * dx + c * dy
        xn[2] = float(wrap_angle(x[2] + rel.theta()))
        if self.dim == 5:
            phi = math.exp(-max(dt, 0.0) / self.cfg.gps_bias_tau_s)
            F[3, 3] = F[4, 4] = phi
            xn[3:] *= phi
            Q[3, 3] = Q[4, 4] = self.cfg.gps_bias_sigma_m**2 * (1 - phi * phi)
        kf.F, kf.Q = F, Q
        kf.P = F @ kf.P @ F.T + Q
        kf.x = xn.reshape(-1, 1)

    def _robust_update(
        self, z: np.ndarray, H: np.ndarray, hx: np.ndarray, R: np.ndarray, gate: float
    ) -> bool:
        kf = self.kf
        assert kf is not None
        r = z - hx
        S = H @ kf.P @ H.T + R
        d = float(np.sqrt(r @ np.linalg.solve(S, r)))
        if d > gate:
            return False
        k = self.cfg.kernel_k
        if d > k:
            R = R * (d / k)
        kf.update(z.reshape(2, 1), HJacobian=lambda _x: H, Hx=lambda _x: hx.reshape(2, 1), R=R)
        kf.x[2, 0] = float(wrap_angle(kf.x[2, 0]))
        return True

    def _step(
        self,
        frame: int,
        t: float,
        odometry: OdometryDelta | None,
        gps: list[GpsFix],
        fixes: list[AbsoluteFix],
        start: gtsam.Pose2 | None = None,
    ) -> None:
        assert self.origin is not None
        if self.kf is None:
            self._init(start or gtsam.Pose2())
            rel_cov = None
        else:
            assert self._last_t is not None
            yaw_sigma = math.radians(self.cfg.no_odometry_sigma_yaw_deg)
            if odometry is not None:
                rel_cov = (gtsam.Pose2(odometry.dx, odometry.dy, odometry.dyaw), np.asarray(odometry.cov))
            else:
                rel_cov = (causal_prior(self._recent_gps + gps, self._last_t, t, yaw_sigma)
                           if self.cfg.gps_motion_prior else None) or (
                    gtsam.Pose2(), fx.motion_prior_cov(self.cfg.no_odometry_sigma_m, yaw_sigma))
            self._predict(rel_cov[0], rel_cov[1], t - self._last_t)
        self._recent_gps = (self._recent_gps + list(gps))[-RECENT_GPS:]
        kf = self.kf
        assert kf is not None
        for g in gps:
            x = kf.x[:, 0]
            c, s = math.cos(x[2]), math.sin(x[2])
            u = np.zeros(2)
            R = np.eye(2) * gps_white_sigma(self.cfg, g) ** 2
            if abs(g.t - t) > self.cfg.gps_time_tol_s:
                if rel_cov is None or self._last_t is None:
                    continue  # before the first frame: not used
                alpha = (g.t - self._last_t) / (t - self._last_t)
                back = gtsam.Pose2.Expmap(-(1.0 - alpha) * gtsam.Pose2.Logmap(rel_cov[0]))
                u = np.array([back.x(), back.y()])
                Rw = np.array([[c, -s], [s, c]])
                R = R + (1.0 - alpha) * (Rw @ rel_cov[1][:2, :2] @ Rw.T)
            H = np.zeros((2, self.dim))
            H[0, 0] = H[1, 1] = 1.0
            H[0, 2] = -s * u[0] - c * u[1]
            H[1, 2] = c * u[0] - s * u[1]
            hx = np.array([x[0] + c * u[0] - s * u[1], x[1] + s * u[0] + c * u[1]])
            if self.dim == 5:
                H[0, 3] = H[1, 4] = 1.0
                hx = hx + x[3:5]
            z = g.xy - self.origin
            if not self._robust_update(z, H, hx, R, self.online.gps_gate_sigma):
                self.n_gps_rejected += 1
        for f in fixes:
            x = kf.x[:, 0]
            H = np.zeros((2, self.dim))
            H[0, 0] = H[1, 1] = 1.0
            if not self._robust_update(
                f.xy - self.origin, H, x[:2].copy(), np.asarray(f.cov), self.online.fix_gate_sigma
            ):
                self.n_fixes_rejected += 1
        self._last_t = t

    def _estimate(self, frame: int, t: float) -> Estimate:
        kf = self.kf
        assert kf is not None and self.origin is not None
        x = kf.x[:, 0]
        P = kf.P[:3, :3]
        return Estimate(
            frame=int(frame),
            t=float(t),
            x=float(x[0] + self.origin[0]),
            y=float(x[1] + self.origin[1]),
            yaw=float(wrap_angle(x[2])),
            cov=0.5 * (P + P.T),
        )
