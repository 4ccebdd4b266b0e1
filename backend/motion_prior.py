"""The motion between two frames that have no odometry, from the GPS's velocity.

Where no odometry source registered a pair (a featureless road, a frozen or missing image), the graph
used to tie the frames by a zero-motion prior of ``no_odometry_sigma_m`` (5 m). A car at 10 m/s and
1.6 Hz moves 6 m between frames: the prior was wrong by more than its sigma on every such pair, and a
frame with no GPS fix of its own (the first one, the GPS's fixes a second apart) was pulled onto its
neighbour. The GPS's velocity is much better than that: its bias cancels in a difference, and over a few
seconds its white noise leaves a few decimetres per second.

The prior: the straight-line GPS velocity fitted over ``WINDOW_S`` either side of the pair (online: the
window ends at the later frame), times the interval, as a forward step in the earlier frame's axes
(x forward; the vehicle moves along its heading), with a translation sigma of ``FLOOR_M`` plus
``REL`` of the step (a heading off the course, a turn inside the pair, the fit's noise) and the
zero-motion prior's heading sigma. None (the zero-motion prior stays) where fewer than two GPS fixes
fall in the window, they span less than ``MIN_SPAN_S``, the fit's residuals exceed ``MAX_RMS_M`` (a
multipath jump inside the window) or the speed exceeds ``MAX_SPEED_MPS``.
"""

from __future__ import annotations

import bisect

import gtsam
import numpy as np

from fusion.core.types import GpsFix

#: GPS fixes within this of the pair's ends (s) enter the velocity fit
WINDOW_S = 1.5
#: the fixes of the fit must span at least this (s)
MIN_SPAN_S = 0.5
#: the prior's translation sigma: FLOOR_M + REL x the step (m per axis)
FLOOR_M = 1.0
REL = 0.25
#: residual rms of the straight-line fit beyond which the GPS is not trusted for the motion (m)
MAX_RMS_M = 2.0
#: a faster GPS velocity is not a vehicle's (m/s)
MAX_SPEED_MPS = 60.0


class GpsVelocity:
    """The GPS fixes (time-sorted) as arrays, for :meth:`prior` over many frame pairs."""

    def __init__(self, gps: list[GpsFix]) -> None:
        g = sorted(gps, key=lambda f: f.t)
        self.t = [f.t for f in g]
        self.xy = np.array([[f.x, f.y] for f in g], dtype=np.float64).reshape(-1, 2)

    def velocity(self, t0: float, t1: float) -> np.ndarray | None:
        """The straight-line velocity (m/s, world) of the fixes in [t0, t1], or None (module docstring)."""
        a, b = bisect.bisect_left(self.t, t0), bisect.bisect_right(self.t, t1)
        if b - a < 2:
            return None
        tt = np.asarray(self.t[a:b]) - t0
        if tt[-1] - tt[0] < MIN_SPAN_S:
            return None
        A = np.column_stack([np.ones_like(tt), tt])
        coef, *_ = np.linalg.lstsq(A, self.xy[a:b], rcond=None)
        res = self.xy[a:b] - A @ coef
        if b - a > 2 and float(np.sqrt(np.mean(np.sum(res**2, axis=1)))) > MAX_RMS_M:
            return None
        v = coef[1]
        return v if float(np.hypot(*v)) <= MAX_SPEED_MPS else None

    def prior(self, t_i: float, t_j: float, sigma_yaw_rad: float, *,
              causal: bool = False) -> tuple[gtsam.Pose2, np.ndarray] | None:
        """(the step from frame time ``t_i`` to ``t_j`` in the first frame's axes, its 3x3 covariance) or
        None. ``causal``: only fixes up to ``t_j``."""
        dt = t_j - t_i
        t0 = t_i - (2 * WINDOW_S if causal else WINDOW_S)
        v = self.velocity(t0, t_j if causal else t_j + WINDOW_S)
        if v is None:
            return None
        d = float(np.hypot(*v)) * dt
        s = FLOOR_M + REL * d
        return gtsam.Pose2(d, 0.0, 0.0), np.diag([s * s, s * s, sigma_yaw_rad**2])


#: GPS fixes a causal estimator keeps for its velocity (the window holds three at 1 Hz)
RECENT_GPS = 8


def causal_prior(recent: list[GpsFix], t_i: float, t_j: float,
                 sigma_yaw_rad: float) -> tuple[gtsam.Pose2, np.ndarray] | None:
    """:meth:`GpsVelocity.prior` from the GPS fixes received so far (``recent``: the latest ones, up to
    ``t_j``), for an online estimator's pair without odometry."""
    return GpsVelocity(recent[-RECENT_GPS:]).prior(t_i, t_j, sigma_yaw_rad, causal=True) if recent else None
