"""Odometry pairs that their neighbours' motion contradicts, found from the odometry alone.

A vehicle cannot change its velocity by metres per second between two frames: a pair whose step is far
from the mean velocity of the pairs either side (times its own interval), beyond its own and their
covariances and a kinematic tolerance, is wrong (a fallback locked on the wrong texture, a corrupted line
of a pose file). Velocities are compared in each pair's own body frame, where a steady turn leaves them
nearly unchanged. The pairs are found one at a time, the most inconsistent first, its neighbours then
tested against the next pairs out; each is replaced by the neighbours' mean velocity times its interval,
with their covariance and the tolerance (its heading change is kept, with its covariance).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from fusion.core.types import OdometryDelta

#: the velocity change (m/s per axis, per s of the span compared) the tolerance allows: real motion (the
#: simulator's stops, starts and turns at 1.6 and 10 Hz) stays within it with the front end's own sigmas
KIN_ACCEL_MPS2 = 0.5
#: the tolerance's floor (m per axis)
KIN_FLOOR_M = 0.1
#: the false-alarm rate of each pair's test (chi-square, 2 dof)
KIN_ALPHA = 1e-4
#: how many pairs out a neighbour may be (past ones already found wrong)
KIN_REACH = 2


def _velocity(d: OdometryDelta, dt: float) -> tuple[np.ndarray, np.ndarray]:
    return np.array([d.dx, d.dy]) / dt, np.asarray(d.cov)[:2, :2] / dt**2


def kinematic_outliers(t: np.ndarray, chain: list[OdometryDelta | None]
                       ) -> dict[int, tuple[OdometryDelta, float]]:
    """``chain[i]``: the pair from frame i-1 to i (None where there is none), ``t`` the frames' times (s).
    Returns frame index i -> (the replacement pair, the chi-square the original failed with)."""
    n = len(chain)
    bad: dict[int, tuple[OdometryDelta, float]] = {}
    gate = float(chi2.ppf(1.0 - KIN_ALPHA, 2))

    def side(k: int, step: int) -> int | None:
        for q in range(1, KIN_REACH + 1):
            j = k + step * q
            if not (1 <= j < n) or chain[j] is None:
                return None
            if j not in bad:
                return j
        return None

    def test(k: int) -> tuple[float, OdometryDelta] | None:
        d = chain[k]
        a, b = side(k, -1), side(k, +1)
        if d is None or a is None or b is None:
            return None
        dt = float(t[k] - t[k - 1])
        dta, dtb = float(t[a] - t[a - 1]), float(t[b] - t[b - 1])
        if min(dt, dta, dtb) <= 0:
            return None
        va, ca = _velocity(chain[a], dta)  # type: ignore[arg-type]
        vb, cb = _velocity(chain[b], dtb)  # type: ignore[arg-type]
        pred = 0.5 * (va + vb) * dt
        pred_cov = 0.25 * (ca + cb) * dt**2
        span = 0.5 * float(t[b] - t[a - 1])
        tol = max(KIN_FLOOR_M, KIN_ACCEL_MPS2 * dt * span)
        r = np.array([d.dx, d.dy]) - pred
        S = np.asarray(d.cov)[:2, :2] + pred_cov + tol**2 * np.eye(2)
        c2 = float(r @ np.linalg.solve(S, r))
        cov = np.array(d.cov, dtype=np.float64)
        cov[:2, :2] = pred_cov + tol**2 * np.eye(2)
        cov[:2, 2] = cov[2, :2] = 0.0
        return c2, OdometryDelta(d.frame_i, d.frame_j, float(pred[0]), float(pred[1]), d.dyaw, cov, d.source)

    stats = {k: test(k) for k in range(1, n)}
    while True:
        cand = [(st[0], k) for k, st in stats.items() if st is not None and k not in bad and st[0] > gate]
        if not cand:
            return bad
        c2, k = max(cand)
        bad[k] = (stats[k][1], c2)  # type: ignore[index]
        for j in range(k - KIN_REACH, k + KIN_REACH + 1):
            if j != k and 1 <= j < n:
                stats[j] = test(j)
                if j in bad and stats[j] is not None:  # a replacement made from a pair now found wrong
                    bad[j] = (stats[j][1], bad[j][1])  # type: ignore[index]
