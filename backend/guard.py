"""A causal estimator held to the GPS: never a placeholder, never a lock-in that GPS contradicts.

:class:`GpsGuard` wraps an online estimator (iSAM2's :class:`~backend.online.OnlineSmoother` or the
:class:`~backend.ekf.EkfFilter`) with the same interface and checks each frame's estimate against the
GPS alone: the last received fix moved to the frame's time by the velocity of the last two (causal), with
the GPS model's sigma (bias and white noise, per axis) plus the extrapolation's.

- **Start-up.** Until the estimator knows the position at least as well as the GPS does (its largest
  position sigma below the GPS's) and its estimate is within the gate of the GPS, the output is the GPS
  estimate: the first frames are never a placeholder at the origin with a sigma of 100 m. The switch to the
  estimator is therefore never a jump beyond the gate (``GATE_CHI2``, 2 dof, 99.7 %: 3 sigma).
- **Lock-in.** An estimate the GPS contradicts beyond the gate for ``PERSIST_S`` (a wrong heading carried
  by odometry, an aliased fix taken; a GPS burst is shorter) is replaced by the GPS estimate, and the
  estimator solves its history again (``resolve()``, where it has one: the batch smoother's robust stages
  and the integrity screen over everything received); it is used again once it agrees with the GPS.

``n_gps_frames`` counts the frames output from the GPS, ``n_resolves`` the re-solves.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from backend.graph import gps_white_sigma
from fusion.core.config import BackendConfig
from fusion.core.types import AbsoluteFix, Estimate, GpsFix, OdometryDelta

#: chi-square, 2 dof, 99.73 % (3 sigma): the gate between an estimate and the GPS
GATE_CHI2 = 11.83
#: how long (s) the GPS must contradict a trusted estimate before the GPS's is used and the estimator
#: solves its history again: longer than a multipath burst (backend.screen.MAX_BURST_S), which
#: contradicts a good estimate for a few seconds (with 3 frames, a synthetic run with bursts re-solved
#: four times in 500 frames, 0.5-0.9 s each)
PERSIST_S = 12.0
#: the GPS velocity's uncertainty (m/s per axis) that grows the extrapolation's sigma
VELOCITY_SIGMA_MPS = 1.5
#: GPS fixes further apart than this (s) give no velocity
MAX_VELOCITY_GAP_S = 3.0


class GpsGuard:
    """``inner`` (any causal estimator with ``add_gps``, ``add_fix``, ``add_frame``, ``estimate``) checked
    against the GPS (module docstring)."""

    def __init__(self, inner: Any, cfg: BackendConfig) -> None:
        self.inner = inner
        self.cfg = cfg
        self._gps: list[GpsFix] = []
        self._trusted = False
        self._outside_since: float | None = None
        self.n_gps_frames = 0
        self.n_resolves = 0

    # -- the estimator's interface -----------------------------------------------------------------------

    def add_gps(self, fix: GpsFix) -> None:
        if self._gps and fix.t < self._gps[-1].t:  # out of order: keep the list sorted
            self._gps.append(fix)
            self._gps.sort(key=lambda g: g.t)
        else:
            self._gps.append(fix)
        self.inner.add_gps(fix)

    def add_fix(self, fix: AbsoluteFix) -> None:
        self.inner.add_fix(fix)

    def add_frame(self, frame: int, t: float, odometry: OdometryDelta | None) -> Estimate:
        return self._checked(self.inner.add_frame(frame, t, odometry))

    def estimate(self, frame: int) -> Estimate:
        return self._checked(self.inner.estimate(frame), count=False)

    def relocalize(self, fixes: list[AbsoluteFix]) -> int:
        return int(self.inner.relocalize(fixes)) if hasattr(self.inner, "relocalize") else 0

    def __getattr__(self, name: str) -> Any:  # n_fixes_rejected and the like
        return getattr(self.inner, name)

    # -- the check ---------------------------------------------------------------------------------------

    def gps_estimate(self, frame: int, t: float, yaw: float, yaw_var: float) -> Estimate | None:
        """The GPS alone at time ``t`` (causal: fixes received so far), or None before the first fix."""
        if not self._gps:
            return None
        g = self._gps[-1]
        dt = t - g.t
        v = np.zeros(2)
        s_v = VELOCITY_SIGMA_MPS
        if len(self._gps) > 1:
            h = self._gps[-2]
            if 0 < g.t - h.t <= MAX_VELOCITY_GAP_S:
                v = (g.xy - h.xy) / (g.t - h.t)
                if float(np.hypot(*v)) > 1.0:
                    yaw, yaw_var = math.atan2(v[1], v[0]), math.radians(20.0) ** 2
        else:
            s_v = 10.0  # no velocity yet: the vehicle may move at any city speed
        s2 = self._gps_var(g) + (s_v * abs(dt)) ** 2
        xy = g.xy + v * dt
        return Estimate(frame, t, float(xy[0]), float(xy[1]), yaw, np.diag([s2, s2, yaw_var]))

    def _gps_var(self, g: GpsFix) -> float:
        """Per-axis variance (m^2) of a GPS fix in the back end's model: bias and white noise."""
        white = gps_white_sigma(self.cfg, g)
        return self.cfg.gps_bias_sigma_m**2 + white**2 if self.cfg.gps_bias else white**2

    def _checked(self, e: Estimate, count: bool = True) -> Estimate:
        yaw_var = float(np.asarray(e.cov)[2, 2])
        g = self.gps_estimate(e.frame, e.t, e.yaw, yaw_var)
        if g is None:
            return e
        P = np.asarray(e.cov)[:2, :2]
        G = np.asarray(g.cov)[:2, :2]
        r = e.xy - g.xy
        inside = float(r @ np.linalg.solve(P + G, r)) <= GATE_CHI2
        knows = float(np.linalg.eigvalsh(P).max()) <= float(G[0, 0])
        if inside:
            self._outside_since = None
        elif self._outside_since is None:
            self._outside_since = e.t
        # a GPS burst contradicts a good estimate for a few seconds; a lock-in lasts
        lasting = self._outside_since is not None and e.t - self._outside_since >= PERSIST_S
        if self._trusted and lasting:
            self._trusted = False
            if count and hasattr(self.inner, "resolve"):
                self.n_resolves += 1
                self.inner.resolve()
                e2 = self.inner.estimate(e.frame)
                r = e2.xy - g.xy
                if float(r @ np.linalg.solve(np.asarray(e2.cov)[:2, :2] + G, r)) <= GATE_CHI2:
                    self._trusted = True
                    self._outside_since = None
                    return e2
        elif not self._trusted and inside and knows:
            self._trusted = True
        if self._trusted:
            return e
        if count:
            self.n_gps_frames += 1
        return g
