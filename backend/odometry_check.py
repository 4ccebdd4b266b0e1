"""Odometry the visual fixes contradict, found in the batch solve's convex (Huber) stage and down-weighted.

Each pair j-1 -> j is tested locally, not in the joint solution (which a few wrong pairs distort
everywhere): against every pair of fixes that brackets it, one at most ``ODOMETRY_BRACKET`` frames before j
and one at most that many - 1 after, through the odometry between them (the heading at the first from the
Huber-stage solution). A pair that all its brackets reject (chi-square, 2 dof, ``ODOMETRY_GATE``) has its
covariance scaled by the smallest of their chi-squares. A rejecting bracket counts only where both its
fixes agree with another fix on their side of the pair: a wrong fix agrees with none and would otherwise
condemn the good pairs around it. Nor is a pair condemned when two fixes farther out (up to
``ODOMETRY_SPAN`` frames either side) agree with each other through the odometry across it (within the
95 % quantile) while a fix between them is off that chain by more than ``ODOMETRY_SPAN_SIGMAS`` of their
test's sigma: then the fixes in between are wrong, not the pairs (a run of aliased fixes, shifted together
by a repeat of the road's markings, agrees with itself as well as a run of good ones; weak odometry, over
which two far fixes agree whatever lies between, clears nothing). Then, for at most ``ODOMETRY_ROUNDS``
rounds, the Huber stage is solved again and the pairs whose joint residual is beyond
``ODOMETRY_JOINT_GATE`` (3 dof) are scaled likewise (the pairs without brackets, which the ones found no
longer hide).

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
#: a pair is cleared when two fixes up to this many frames either side agree through the odometry across it
#: (chi-square within 2 dof's 95 %: agreement, not just no rejection) while a fix between them is off that
#: chain by more than this many of the agreeing test's sigmas
ODOMETRY_SPAN = 12
ODOMETRY_SPAN_SIGMAS = 3.0
ODOMETRY_SPAN_AGREE = 5.99
ODOMETRY_GATE = 13.82
ODOMETRY_JOINT_GATE = 16.27
ODOMETRY_ROUNDS = 4
#: the scale test: pairs per window (at least; more where the steps are short, so that a window spans
#: ``SCALE_MIN_LENGTH_M`` of median steps, up to ``SCALE_MAX_WINDOW`` pairs), fewest fixes in it, the 1-dof gate
#: of a free scale (1e-6), the false-alarm rate of the scaled fit's own gate, and the smallest scale error acted on
SCALE_WINDOW = 6
SCALE_MIN_LENGTH_M = 15.0
SCALE_MAX_WINDOW = 30
#: windows fitted at once (memory: windows x (pairs + 1) x 2 x 3 floats per array)
SCALE_CHUNK = 2048
SCALE_MIN_FIXES = 4
SCALE_GATE = 23.93
SCALE_ALPHA = 1e-3
SCALE_MIN = 0.1


def bracket_chi2(b: GraphBuilder, values: gtsam.Values, fa: FixSpec, fc: FixSpec, a: int, c: int
                 ) -> tuple[float, float, float]:
    """Chi-square (2 dof) of fix ``fc`` against fix ``fa`` moved by the odometry from frame a to c, the
    test's 1-sigma along its least certain axis (m: both fixes and the chain), and the offset (m)."""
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
    T = S + P[:2, :2]
    return float(r @ np.linalg.solve(T, r)), float(np.sqrt(np.linalg.eigvalsh(T)[-1])), float(np.hypot(*r))


def _fix_index(b: GraphBuilder) -> dict[int, FixSpec]:
    at: dict[int, FixSpec] = {}
    for slot in b.fix_slots:
        spec = b.specs[slot]
        assert isinstance(spec, FixSpec)
        at.setdefault(b.index_of[int(spec.fix.frame)], spec)
    return at


class _Brackets:
    """Fix against fix through the odometry between them (:func:`bracket_chi2`), each pair of fixes once."""

    def __init__(self, b: GraphBuilder, values: gtsam.Values) -> None:
        self.b, self.values, self.at = b, values, _fix_index(b)
        self._chi: dict[tuple[int, int], tuple[float, float, float]] = {}

    def test(self, a: int, c: int) -> tuple[float, float, float]:
        """Fix c against fix a (a < c) through the odometry: chi-square, sigma and offset
        (:func:`bracket_chi2`), or infinities where either fix is missing or a pair between them is."""
        if (a, c) not in self._chi:
            at, slots = self.at, self.b.odometry_slots
            linked = a in at and c in at and all(k in slots for k in range(a + 1, c + 1))
            self._chi[(a, c)] = (bracket_chi2(self.b, self.values, at[a], at[c], a, c) if linked
                                 else (math.inf, math.inf, math.inf))
        return self._chi[(a, c)]

    def between(self, a: int, c: int) -> float:
        return self.test(a, c)[0]

    def supported(self, a: int, j: int) -> bool:
        """Does another fix on the same side of pair j agree with fix a?"""
        side = range(max(a - 2 * ODOMETRY_BRACKET, 0), j) if a < j else range(j, a + 2 * ODOMETRY_BRACKET + 1)
        return any(self.between(min(a, o), max(a, o)) <= ODOMETRY_GATE for o in side if o != a)

    def cleared(self, k0: int, k1: int) -> bool:
        """Do a fix at most ``ODOMETRY_SPAN`` frames before frame k0 and one as far after frame k1 agree
        through the odometry across k0..k1 (``ODOMETRY_SPAN_AGREE``), while a fix between them is off that
        chain by more than ``ODOMETRY_SPAN_SIGMAS`` of the agreeing test's sigma (an offset it would see)?"""
        for a in range(k0 - ODOMETRY_SPAN, k0):
            if a in self.at:
                for c in range(k1 + 1, k1 + ODOMETRY_SPAN + 1):
                    if c in self.at:
                        c2, sigma, _ = self.test(a, c)
                        if c2 <= ODOMETRY_SPAN_AGREE and any(self._off(a, m, sigma) for m in range(a + 1, c)
                                                             if m in self.at):
                            return True
        return False

    def _off(self, a: int, m: int, sigma: float) -> bool:
        """Is fix m off fix a's chain by more than ``ODOMETRY_SPAN_SIGMAS`` x ``sigma``?"""
        return self.test(a, m)[2] > ODOMETRY_SPAN_SIGMAS * sigma


def bracketed_outliers(b: GraphBuilder, values: gtsam.Values, brackets: _Brackets | None = None
                       ) -> dict[int, float]:
    """Frame index j -> chi-square of each pair j-1 -> j that its brackets reject (module docstring)."""
    br = brackets or _Brackets(b, values)
    between, supported = br.between, br.supported

    bad: dict[int, float] = {}
    for j in b.odometry_slots:
        worst = math.inf
        for a in range(j - ODOMETRY_BRACKET, j):
            for c in range(j, j + ODOMETRY_BRACKET):
                c2 = between(a, c)
                if math.isfinite(c2) and c2 < worst and (c2 <= ODOMETRY_GATE or (supported(a, j) and supported(c, j))):
                    worst = c2
        if math.isfinite(worst) and worst > ODOMETRY_GATE and not br.cleared(j - 1, j):
            bad[j] = worst
    return bad


def scaled_stretches(b: GraphBuilder, values: gtsam.Values,
                     cleared: Callable[[int, int], bool] | None = None) -> dict[int, float]:
    """Frame index j -> covariance factor of each pair j-1 -> j in a window of ``SCALE_WINDOW`` pairs or more whose
    fixes (at least ``SCALE_MIN_FIXES``) the odometry fits only once stretched or shrunk: the weighted fit
    of the fixes to the dead reckoning (its heading from the Huber stage) with a free scale beats the fit
    without by ``SCALE_GATE`` (1 dof), passes its own gate, and the scale is ``SCALE_MIN`` or more from 1.
    Within such a stretch no fix agrees with another through the odometry, so the brackets' test cannot
    condemn it. The factor makes each pair's share of the misfit one sigma. A window that ``cleared(first,
    last frame index)`` clears is left alone: a run of aliased fixes fits a scale as well, and the fixes
    around it then agree across it (:meth:`_Brackets.cleared`)."""
    at = _fix_index(b)
    out: dict[int, float] = {}
    n = b.n_frames
    # the dead reckoning once (restarted where a pair is missing: those windows are skipped), each window's
    # positions then a rotation of its differences; the odometry's variance summed along it
    has = np.zeros(n, bool)
    has[list(at)] = True
    linked = np.zeros(n, bool)
    G = np.zeros((n, 3))
    step = np.zeros((n, 2))
    V = np.zeros(n)
    for j in range(1, n):
        slot = b.odometry_slots.get(j)
        if slot is None:
            G[j], V[j] = G[j - 1], V[j - 1]
            continue
        spec = b.specs[slot]
        assert isinstance(spec, BetweenSpec)
        c, sn = math.cos(G[j - 1, 2]), math.sin(G[j - 1, 2])
        rx, ry = spec.rel.x(), spec.rel.y()
        G[j] = G[j - 1, 0] + c * rx - sn * ry, G[j - 1, 1] + sn * rx + c * ry, G[j - 1, 2] + spec.rel.theta()
        linked[j], step[j] = True, (rx**2 + ry**2, 0.5 * float(spec.cov[0, 0] + spec.cov[1, 1]))
        V[j] = V[j - 1] + step[j, 1]
    n_fix = np.concatenate([[0], np.cumsum(has)])
    n_linked = np.concatenate([[0], np.cumsum(linked)])
    moving = np.sqrt(step[linked, 0])
    moving = moving[moving > 0.05]
    w = SCALE_WINDOW  # at 10 Hz six pairs are 5 m, over which a 20 % scale moves the fixes by 1 m: too little
    if len(moving):
        w = int(np.clip(math.ceil(SCALE_MIN_LENGTH_M / float(np.median(moving))), SCALE_WINDOW, SCALE_MAX_WINDOW))
    K = np.arange(max(n - w, 0))
    K = K[(n_linked[K + w + 1] - n_linked[K + 1] == w) & (n_fix[K + w + 1] - n_fix[K] >= SCALE_MIN_FIXES)]
    if not len(K):
        return out
    # the windows a chunk at a time (_scale_fits): q_i = t + s p_i over each window's fixes, each weighted by
    # its covariance plus the odometry's variance from the window's start
    q = np.zeros((n, 2))
    C = np.tile(np.eye(2), (n, 1, 1))
    for i, spec in at.items():
        q[i] = spec.fix.x - spec.origin[0], spec.fix.y - spec.origin[1]
        C[i] = np.asarray(spec.fix.cov)
    found: list[tuple[int, float]] = []
    for c0 in range(0, len(K), SCALE_CHUNK):
        Kc = K[c0:c0 + SCALE_CHUNK]
        chi_1, chi_s, scale, dof = _scale_fits(Kc, w, has, q, C, V, G, values)
        hit = ((chi_1 - chi_s > SCALE_GATE) & (np.abs(scale - 1.0) >= SCALE_MIN)
               & (chi_s <= chi2.ppf(1.0 - SCALE_ALPHA, dof)))
        found += [(int(k), float(s_)) for k, s_ in zip(Kc[hit], scale[hit], strict=True)]
    for k, s_ in found:
        if cleared is not None and cleared(k, k + w):
            continue
        for j in range(k + 1, k + w + 1):  # each pair's share of the misfit at one sigma
            out[j] = max(out.get(j, 1.0), 1.0 + (s_ - 1.0) ** 2 * step[j, 0] / step[j, 1])
    return out


def _scale_fits(K: np.ndarray, w: int, has: np.ndarray, q: np.ndarray, C: np.ndarray, V: np.ndarray, G: np.ndarray,
                values: gtsam.Values) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """For the windows starting at frames ``K`` (``w`` pairs each): the fixes' chi-square against the dead
    reckoning ``G`` without and with a free scale, the scale, and the degrees of freedom."""
    Ii = K[:, None] + np.arange(w + 1)[None, :]
    m = has[Ii].astype(float)[:, :, None, None]
    W = np.linalg.inv(C[Ii] + (V[Ii] - V[K][:, None])[:, :, None, None] * np.eye(2)) * m
    th = np.array([values.atPose2(fx.frame_key(int(k))).theta() for k in K]) - G[K, 2]
    c, sn = np.cos(th)[:, None], np.sin(th)[:, None]
    d = G[Ii, :2] - G[K, None, :2]
    P = np.stack([c * d[..., 0] - sn * d[..., 1], sn * d[..., 0] + c * d[..., 1]], axis=-1)
    J = np.zeros(Ii.shape + (2, 3))
    J[..., 0, 0] = J[..., 1, 1] = 1.0
    J[..., :, 2] = P
    JW = np.swapaxes(J, -1, -2) @ W
    Q = q[Ii][..., None]
    sol = np.linalg.solve((JW @ J).sum(1), (JW @ Q).sum(1))
    qWq = (np.swapaxes(Q, -1, -2) @ W @ Q).sum(1)[:, 0, 0]
    chi_s = qWq - (np.swapaxes(sol, -1, -2) @ (JW @ Q).sum(1))[:, 0, 0]
    Y = Q - P[..., None]  # s = 1: translation only
    b1 = (W @ Y).sum(1)
    chi_1 = (np.swapaxes(Y, -1, -2) @ W @ Y).sum(1)[:, 0, 0] - (np.swapaxes(b1, -1, -2)
                                                              @ np.linalg.solve(W.sum(1), b1))[:, 0, 0]
    return chi_1, chi_s, sol[:, 2, 0], 2 * has[Ii].sum(1) - 3


def reweight(b: GraphBuilder, values: gtsam.Values, solve: Callable[[gtsam.Values], gtsam.Values],
             downweighted: dict[int, float]) -> gtsam.Values:
    """Down-weight the odometry pairs the fixes contradict (module docstring), solving the Huber stage again
    with ``solve`` after each round; returns the last solution. ``downweighted`` (frame index -> the total
    factor its covariance was scaled by) is filled in."""
    br = _Brackets(b, values)
    bad = bracketed_outliers(b, values, br)
    for j, k in scaled_stretches(b, values, br.cleared).items():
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
