"""Odometry the visual fixes contradict, found in the batch solve's convex (Huber) stage and down-weighted.

Each pair j-1 -> j is tested locally, not in the joint solution (which a few wrong pairs distort
everywhere): against every pair of fixes that brackets it, one at most ``ODOMETRY_BRACKET`` frames before j
and one at most that many - 1 after, through the odometry between them (the heading at the first from the
Huber-stage solution). A pair that all its brackets reject (chi-square, 2 dof, ``ODOMETRY_GATE``) has its
covariance scaled by the smallest of their chi-squares. A rejecting bracket counts only where both its
fixes agree with another fix on their side of the pair: a wrong fix agrees with none and would otherwise
condemn the good pairs around it. Then, for at most ``ODOMETRY_ROUNDS`` rounds, the Huber stage is solved
again and the pairs whose joint residual is beyond ``ODOMETRY_JOINT_GATE`` (3 dof) are scaled likewise
(the pairs without brackets, which the ones found no longer hide).

A stretch of wrong pairs that share one error, a scale (a VO scale carried on by the constant-speed guess,
a wrong camera height, a pose file's scale), leaves no fix agreeing with another through the odometry
inside it, so no bracket there counts. :func:`scaled_stretches` tests windows of fixes for a scale of the
odometry instead, and its pairs join the first round.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import gtsam
import numpy as np
from scipy.stats import chi2

from backend import factors as fx
from backend.graph import BetweenSpec, FixSpec, GraphBuilder

#: brackets reach this many frames from the pair; chi-square gates (2 dof and 3 dof, 99.9 %); joint rounds
ODOMETRY_BRACKET = 3
ODOMETRY_GATE = 13.82
ODOMETRY_JOINT_GATE = 16.27
ODOMETRY_ROUNDS = 4
#: the scale test: pairs per window, fewest fixes in it, the 1-dof gate of a free scale (1e-6), the false-alarm
#: rate of the scaled fit's own gate, and the smallest scale error acted on
SCALE_WINDOW = 6
SCALE_MIN_FIXES = 4
SCALE_GATE = 23.93
SCALE_ALPHA = 1e-3
SCALE_MIN = 0.1


def bracket_chi2(b: GraphBuilder, values: gtsam.Values, fa: FixSpec, fc: FixSpec, a: int, c: int) -> float:
    """Chi-square (2 dof) of fix ``fc`` against fix ``fa`` moved by the odometry from frame a to c."""
    pose = gtsam.Pose2(fa.fix.x - fa.origin[0], fa.fix.y - fa.origin[1], values.atPose2(fx.frame_key(a)).theta())
    S = np.asarray(fa.fix.cov) + np.asarray(fc.fix.cov)
    P = np.zeros((3, 3))  # the chain's own covariance, in the frame of a's pose
    for k in range(a + 1, c + 1):
        spec = b.specs[b.odometry_slots[k]]
        assert isinstance(spec, BetweenSpec)
        th = pose.theta()
        R = np.array([[math.cos(th), -math.sin(th), 0.0], [math.sin(th), math.cos(th), 0.0], [0.0, 0.0, 1.0]])
        d = R @ np.array([spec.rel.x(), spec.rel.y(), 0.0])
        J = np.array([[1.0, 0.0, -d[1]], [0.0, 1.0, d[0]], [0.0, 0.0, 1.0]])
        P = J @ P @ J.T + R @ spec.cov @ R.T
        pose = pose.compose(spec.rel)
    r = np.array([fc.fix.x - fc.origin[0] - pose.x(), fc.fix.y - fc.origin[1] - pose.y()])
    return float(r @ np.linalg.solve(S + P[:2, :2], r))


def _fix_index(b: GraphBuilder) -> dict[int, FixSpec]:
    at: dict[int, FixSpec] = {}
    for slot in b.fix_slots:
        spec = b.specs[slot]
        assert isinstance(spec, FixSpec)
        at.setdefault(b.index_of[int(spec.fix.frame)], spec)
    return at


def bracketed_outliers(b: GraphBuilder, values: gtsam.Values) -> dict[int, float]:
    """Frame index j -> chi-square of each pair j-1 -> j that its brackets reject (module docstring)."""
    at = _fix_index(b)
    chi: dict[tuple[int, int], float] = {}

    def between(a: int, c: int) -> float:  # fix c against fix a through the odometry (a < c), or inf
        if (a, c) not in chi:
            linked = a in at and c in at and all(k in b.odometry_slots for k in range(a + 1, c + 1))
            chi[(a, c)] = bracket_chi2(b, values, at[a], at[c], a, c) if linked else math.inf
        return chi[(a, c)]

    def supported(a: int, j: int) -> bool:
        """Does another fix on the same side of pair j agree with fix a?"""
        side = range(max(a - 2 * ODOMETRY_BRACKET, 0), j) if a < j else range(j, a + 2 * ODOMETRY_BRACKET + 1)
        return any(between(min(a, o), max(a, o)) <= ODOMETRY_GATE for o in side if o != a)

    bad: dict[int, float] = {}
    for j in b.odometry_slots:
        worst = math.inf
        for a in range(j - ODOMETRY_BRACKET, j):
            for c in range(j, j + ODOMETRY_BRACKET):
                c2 = between(a, c)
                if math.isfinite(c2) and c2 < worst and (c2 <= ODOMETRY_GATE or (supported(a, j) and supported(c, j))):
                    worst = c2
        if math.isfinite(worst) and worst > ODOMETRY_GATE:
            bad[j] = worst
    return bad


def scaled_stretches(b: GraphBuilder, values: gtsam.Values) -> dict[int, float]:
    """Frame index j -> covariance factor of each pair j-1 -> j in a window of ``SCALE_WINDOW`` pairs whose
    fixes (at least ``SCALE_MIN_FIXES``) the odometry fits only once stretched or shrunk: the weighted fit
    of the fixes to the dead reckoning (its heading from the Huber stage) with a free scale beats the fit
    without by ``SCALE_GATE`` (1 dof), passes its own gate, and the scale is ``SCALE_MIN`` or more from 1.
    Within such a stretch no fix agrees with another through the odometry, so the brackets' test cannot
    condemn it. The factor makes each pair's share of the misfit one sigma."""
    at = _fix_index(b)
    out: dict[int, float] = {}
    n = b.n_frames
    for k in range(n - SCALE_WINDOW):
        pairs = range(k + 1, k + SCALE_WINDOW + 1)
        if not all(j in b.odometry_slots for j in pairs):
            continue
        idx = [i for i in range(k, k + SCALE_WINDOW + 1) if i in at]
        if len(idx) < SCALE_MIN_FIXES:
            continue
        pose = gtsam.Pose2(0.0, 0.0, values.atPose2(fx.frame_key(k)).theta())
        dr = {k: np.zeros(2)}
        var = {k: 0.0}
        for j in pairs:
            spec = b.specs[b.odometry_slots[j]]
            assert isinstance(spec, BetweenSpec)
            pose = pose.compose(spec.rel)
            dr[j] = np.array([pose.x(), pose.y()])
            var[j] = var[j - 1] + 0.5 * float(spec.cov[0, 0] + spec.cov[1, 1])
        # q_i = t + s p_i, weighted by each fix's covariance plus the odometry's from the window's start
        rows, rhs = [], []
        for i in idx:
            f = at[i].fix
            W = np.linalg.inv(np.asarray(f.cov) + var[i] * np.eye(2))
            L = np.linalg.cholesky(W).T
            A = np.array([[1.0, 0.0, dr[i][0]], [0.0, 1.0, dr[i][1]]])
            rows.append(L @ A)
            rhs.append(L @ np.array([f.x - at[i].origin[0], f.y - at[i].origin[1]]))
        A, y = np.vstack(rows), np.concatenate(rhs)
        sol, *_ = np.linalg.lstsq(A, y, rcond=None)
        chi_s = float(np.sum((A @ sol - y) ** 2))
        y1 = y - A[:, 2]  # s = 1: translation only
        sol1, *_ = np.linalg.lstsq(A[:, :2], y1, rcond=None)
        chi_1 = float(np.sum((A[:, :2] @ sol1 - y1) ** 2))
        scale = float(sol[2])
        dof = 2 * len(idx) - 3
        if (chi_1 - chi_s > SCALE_GATE and chi_s <= chi2.ppf(1.0 - SCALE_ALPHA, dof) and abs(scale - 1.0) >= SCALE_MIN):
            for j in pairs:
                spec = b.specs[b.odometry_slots[j]]
                assert isinstance(spec, BetweenSpec)
                miss = (scale - 1.0) ** 2 * (spec.rel.x() ** 2 + spec.rel.y() ** 2)
                out[j] = max(out.get(j, 1.0), 1.0 + miss / (0.5 * float(spec.cov[0, 0] + spec.cov[1, 1])))
    return out


def reweight(b: GraphBuilder, values: gtsam.Values, solve: Callable[[gtsam.Values], gtsam.Values],
             downweighted: dict[int, float]) -> gtsam.Values:
    """Down-weight the odometry pairs the fixes contradict (module docstring), solving the Huber stage again
    with ``solve`` after each round; returns the last solution. ``downweighted`` (frame index -> the total
    factor its covariance was scaled by) is filled in."""
    bad = bracketed_outliers(b, values)
    for j, k in scaled_stretches(b, values).items():
        bad[j] = max(bad.get(j, 1.0), k)
    for _round in range(ODOMETRY_ROUNDS):
        if not bad:
            break
        for j, c2 in bad.items():
            slot = b.odometry_slots[j]
            spec = b.specs[slot]
            assert isinstance(spec, BetweenSpec)
            b.specs[slot] = BetweenSpec(spec.key_i, spec.key_j, spec.rel, spec.cov * c2)
            downweighted[j] = downweighted.get(j, 1.0) * c2
        values = solve(values)
        bad = {}
        for j, slot in b.odometry_slots.items():
            spec = b.specs[slot]
            assert isinstance(spec, BetweenSpec)
            c2 = spec.chi2(values)
            if c2 > ODOMETRY_JOINT_GATE:
                bad[j] = c2
    return values
