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


def runs(ks: list[int], max_gap: int = 1) -> list[list[int]]:
    """Sorted integers split where two neighbours are more than ``max_gap`` apart."""
    out: list[list[int]] = []
    for k in ks:
        if out and k - out[-1][-1] <= max_gap:
            out[-1].append(k)
        else:
            out.append([k])
    return out


class _Pairs:
    """The chain's steps (n, 2), their 2x2 covariances and intervals as arrays, and the test of pairs ``k``
    against the mean velocity of pairs ``a`` and ``b`` (index arrays of one length)."""

    def __init__(self, t: np.ndarray, chain: list[OdometryDelta | None]) -> None:
        n = len(chain)
        self.t = t
        self.ok = np.array([d is not None for d in chain])
        self.D = np.array([[d.dx, d.dy] if d is not None else [0.0, 0.0] for d in chain]).reshape(n, 2)
        self.C = np.array([np.asarray(d.cov)[:2, :2] if d is not None else np.eye(2) for d in chain]).reshape(n, 2, 2)
        self.dt = np.diff(t, prepend=t[0])

    def test(self, k: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Chi-square of each pair k, and the prediction (n, 2) with its covariance and the tolerance (n, 2, 2)."""
        D, C, dt, dk = self.D, self.C, self.dt, self.dt[k]
        pred = 0.5 * (D[a] / dt[a, None] + D[b] / dt[b, None]) * dk[:, None]
        tol = np.maximum(KIN_FLOOR_M, KIN_ACCEL_MPS2 * dk * 0.5 * (self.t[b] - self.t[a - 1]))
        pred_cov = (0.25 * (C[a] / dt[a, None, None] ** 2 + C[b] / dt[b, None, None] ** 2) * dk[:, None, None] ** 2
                    + tol[:, None, None] ** 2 * np.eye(2))
        r = D[k] - pred
        return np.einsum("ni,nij,nj->n", r, np.linalg.inv(C[k] + pred_cov), r), pred, pred_cov


def _first_pass(p: _Pairs) -> np.ndarray:
    """Chi-square of every pair against its immediate neighbours, all at once (NaN where a neighbour is
    missing): the test of :func:`kinematic_outliers` before anything is found."""
    n, ok, dt = len(p.ok), p.ok, p.dt
    out = np.full(n, np.nan)
    k = np.arange(2, n - 1)
    k = k[ok[k - 1] & ok[k] & ok[k + 1] & (np.minimum(np.minimum(dt[k - 1], dt[k]), dt[k + 1]) > 0)]
    if len(k):
        out[k] = p.test(k, k - 1, k + 1)[0]
    return out


def kinematic_outliers(t: np.ndarray, chain: list[OdometryDelta | None]
                       ) -> dict[int, tuple[OdometryDelta, float]]:
    """``chain[i]``: the pair from frame i-1 to i (None where there is none), ``t`` the frames' times (s).
    Returns frame index i -> (the replacement pair, the chi-square the original failed with)."""
    n = len(chain)
    t = np.asarray(t, dtype=np.float64)
    pairs = _Pairs(t, chain)
    bad: dict[int, float] = {}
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
        """Pair k against its nearest neighbours not found wrong: chi-square and the replacement."""
        d = chain[k]
        a, b = side(k, -1), side(k, +1)
        if d is None or a is None or b is None or min(pairs.dt[k], pairs.dt[a], pairs.dt[b]) <= 0:
            return None
        c2, pred, pred_cov = pairs.test(np.array([k]), np.array([a]), np.array([b]))
        cov = np.array(d.cov, dtype=np.float64)
        cov[:2, :2] = pred_cov[0]
        cov[:2, 2] = cov[2, :2] = 0.0
        return float(c2[0]), OdometryDelta(d.frame_i, d.frame_j, float(pred[0, 0]), float(pred[0, 1]), d.dyaw, cov,
                                           d.source)

    held: dict[int, OdometryDelta] = {}  # each found pair's replacement when it was found
    first = _first_pass(pairs)
    stats = {int(k): float(first[k]) for k in np.flatnonzero(first > gate)}
    while True:
        cand = [(c2, k) for k, c2 in stats.items() if k not in bad and c2 > gate]
        if not cand:
            break
        c2, k = max(cand)
        bad[k] = c2
        found = test(k)
        if found is not None:
            held[k] = found[1]
        for j in range(k - KIN_REACH, k + KIN_REACH + 1):  # its neighbours, against the next pairs out
            if j != k and 1 <= j < n and j not in bad:
                st = test(j)
                if st is not None:
                    stats[j] = st[0]
                else:
                    stats.pop(j, None)
    out: dict[int, tuple[OdometryDelta, float]] = {}
    for k, c2 in bad.items():  # each replaced from the neighbours that are not wrong themselves
        st = test(k)
        if st is not None or k in held:
            out[k] = (st[1] if st is not None else held[k], c2)
    return out
