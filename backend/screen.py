"""Which measurements the others contradict, before the graph is solved: GPS against its own track and
odometry against GPS.

A factor graph trusts every measurement by its covariance. Odometry that is wrong with a small sigma (a
fallback pair off by metres, a frozen camera's zero motion, a pose file in the wrong frame) is absorbed by
the GPS bias states and drags the whole track; one GPS fix a kilometre off moves the initialisation. So
:func:`screen` looks first, and says what it found (:class:`Finding`):

0. **Odometry against its own neighbours** (backend.kinematics): a pair whose step the motion of the pairs
   either side cannot give is replaced by that motion, before anything is tested against the GPS (at
   10 Hz a GPS interval holds ten pairs and cannot tell which one is wrong).
1. **GPS point outliers.** Each fix against the robust line of its neighbours within ``LOCAL_S``: a fix
   further than ``GPS_JUMP_M`` (and ``GPS_JUMP_SIGMAS`` of the track's own scatter) is rejected.
2. **Steps between consecutive fixes.** The GPS displacement less the odometry's (rotated onto the GPS by
   a rigid fit of the window around it), against its robust spread: a jump away and a jump back of at least
   ``MIN_BURST_M`` that cancel within ``MAX_BURST_S`` are a GPS burst (an edge may ramp over two steps; the
   largest burst first: backend.bursts; its fixes rejected, and the neighbours on its ramps that are still
   off, ``GROW_ALPHA``); other flagged steps are suspects for 4.
3. **The GPS noise** (:class:`GpsNoise`): a Gauss-Markov bias (its level from the receiver's reported
   accuracy, at least the configured prior) under white noise; the white part and the time constant are
   read from the unflagged steps one fix and about ``WALK_LAG_S`` apart (medians, the odometry's own
   variance taken off).
4. **Windows** of ``WINDOW_LENGTHS_S``: the dead reckoning fitted rigidly onto the GPS by generalised least
   squares with that noise (plus the odometry's propagated covariance); the chi-square of the fit and a
   score test of a scale error (a stretched or shrunk dead reckoning, which a long window shows best).
   Windows beyond the gate (``alpha``), or holding a suspect step, are joined into stretches, and each is
   attributed on a window ``WINDOW_S`` wider, the first hypothesis that makes it consistent winning: a
   GPS burst (fixes rejected; not where the GPS less the odometry moves one way across it, which is a
   wrong stretch of odometry), wrong pairs between one or two pairs of consecutive fixes, the shortest run
   of wrong pairs up to ``MAX_RUN_S`` (dropped, widened over flagged neighbouring steps), else the
   stretch's pairs down-weighted by the smallest factor that makes it consistent (dropped beyond
   ``MAX_INFLATION``). This repeats on what is left, up to ``STAGE3_PASSES`` times.

The result is a plan (fixes to leave out, pairs to drop or down-weight) and the findings; :func:`apply_screen`
returns the inputs with the plan applied and :func:`gps_model` the graph's GPS model from the measured
noise. Dropped pairs get the graph's weak motion prior, so the GPS carries those frames. With GPS alone,
single wrong pairs of 2-4 m are within the GPS's own short-term noise and cannot be told from it here; the
batch solve tests the pairs against the visual fixes where there are any (backend.batch).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.stats import chi2

from backend.bursts import burst_pairs
from backend.dead_reckoning import (
    MIN_WINDOW_FIXES,
    WALK_LAG_S,
    WINDOW_S,
    GpsNoise,
    Steps,
    Track,
    Window,
    differences,
    fit_windows,
    gps_noise,
    per_axis_variance,
    windows,
)
from backend.kinematics import kinematic_outliers, runs
from fusion.core.config import BackendConfig
from fusion.core.types import GpsFix, OdometryDelta

#: neighbours (s either side) whose median velocity predicts a GPS fix
LOCAL_S = 5.0
#: a GPS fix this far (m) from its neighbours' line, and GPS_JUMP_SIGMAS of their scatter, is an outlier
GPS_JUMP_M = 30.0
GPS_JUMP_SIGMAS = 8.0
#: replaced pairs this many frames apart or fewer make one finding
KIN_GROUP = 20
#: a stretch needs this many agreeing GPS fixes before and after a suspected burst to blame the GPS
BURST_SIDE_FIXES = 3
#: the lengths (s) of the windows tested
WINDOW_LENGTHS_S = (10.0, 30.0)
#: the longest run of wrong pairs (s) the attribution drops; a longer stretch is down-weighted instead
MAX_RUN_S = 30.0
#: the largest factor the covariances of a stretch's pairs are scaled by before they are dropped
MAX_INFLATION = 1e4
#: passes of the window stage (each on what the previous ones left)
STAGE3_PASSES = 3
#: a jump away and one back are a burst's edges when they cancel to this share of their size
BURST_CANCEL = 0.35
#: most single pairs tried as the cause of one inconsistent stretch
MAX_BREAKS = 2
#: smallest edge (m) of a burst that stage 1 rejects: a step of a metre or two is within what the bias's
#: own wander and a fallback pair's error do in a few seconds, and blaming the GPS for it lets the odometry
#: carry the frames (car-open seed 6: good GPS at a stop rejected as two 1.2-1.4 m bursts, GPS + odometry
#: p95 7.35 m against the GPS's 6.66)
MIN_BURST_M = 2.5
#: longest GPS burst (s) the attribution considers
MAX_BURST_S = 12.0
#: a receiver's reported accuracy (a 68 % radius) over the per-axis sigma of its bias
REPORTED_TO_BIAS = 1.5
#: a fix next to a rejected burst joins it when leaving it out too lowers the window's chi-square by more
#: than the 2-dof gate at this level (multipath ramps in and out: the steep part is found, the ramp is not)
GROW_ALPHA = 0.01


@dataclass
class Finding:
    """One thing the integrity checks found: ``source`` (gps, odometry) inconsistent with ``against``, the
    frames it spans (ids, first and last), what was done (``action``: rejected, dropped, down-weighted), a
    plain-language ``detail`` and how many measurements."""

    source: str
    first_frame: int
    last_frame: int
    action: str
    detail: str
    n: int = 0
    against: str = "GPS"

    def text(self) -> str:
        """The verdict's line: "odometry inconsistent with GPS on frames 40-62 (dropped)"."""
        what = "GPS" if self.source == "gps" else self.source
        where = (f"frame {self.first_frame}" if self.first_frame == self.last_frame
                 else f"frames {self.first_frame}-{self.last_frame}")
        if self.source == "camera":  # the front end's: a frozen feed
            return f"camera frozen on {where}: {self.detail} ({self.action})"
        return f"{what} inconsistent with {self.against} on {where} ({self.action})"


@dataclass
class Screen:
    """What :func:`screen` decided: GPS fixes to leave out (indices into the time-sorted list), chain
    pairs to drop (frame index j of the pair j-1 -> j), the estimated short-term GPS noise (m per axis,
    None without enough windows) and the findings, in time order."""

    gps_rejected: set[int] = field(default_factory=set)
    odometry_dropped: set[int] = field(default_factory=set)
    #: chain pair -> its replacement from the neighbours' motion (backend.kinematics), found first
    odometry_replaced: dict[int, OdometryDelta] = field(default_factory=dict)
    #: chain pair -> factor its covariance is scaled by (the pairs of a stretch no single cause explains)
    odometry_scaled: dict[int, float] = field(default_factory=dict)
    gps_noise: GpsNoise | None = None
    #: the steps between consecutive fixes of stage 1: first fix -> (GPS step less the odometry's (m), its
    #: variance per axis (m^2))
    steps: dict[int, tuple[np.ndarray, float]] = field(default_factory=dict)
    n_windows: int = 0
    n_windows_flagged: int = 0
    findings: list[Finding] = field(default_factory=list)


# ---------------------------------------------------------------------------------------------------
# geometry


def gps_point_outliers(t: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, float]:
    """Indices of GPS fixes far from their neighbours' track (module docstring, 1) and the track's scatter
    about it (m, a robust sigma per axis). A fix is predicted by linear interpolation of its neighbours one
    and two fixes away on each side; the better of the two is its residual (one wrong neighbour spoils one
    prediction, not both)."""
    n = len(t)
    if n < 5:
        return np.zeros(0, dtype=int), float("nan")
    resid = np.full(n, np.inf)
    for k in (1, 2):
        i = np.arange(k, n - k)
        lo, hi = i - k, i + k
        span = t[hi] - t[lo]
        near = (span > 1e-6) & (span <= 2 * LOCAL_S)
        w = np.clip((t[i] - t[lo]) / np.maximum(span, 1e-6), 0.0, 1.0)[:, None]
        pred = (1 - w) * z[lo] + w * z[hi]
        r = np.where(near, np.hypot(*(z[i] - pred).T), np.inf)
        resid[i] = np.minimum(resid[i], r)
    for e, a, b in ((0, 1, 2), (1, 2, 3), (n - 1, n - 2, n - 3), (n - 2, n - 3, n - 4)):  # the ends: extrapolated
        if t[b] != t[a] and abs(t[e] - t[a]) <= LOCAL_S:
            end = z[a] + (z[a] - z[b]) * (t[e] - t[a]) / (t[a] - t[b])
            resid[e] = min(resid[e], float(np.hypot(*(z[e] - end))))
    ok = np.isfinite(resid)
    if ok.sum() < 3:
        return np.zeros(0, dtype=int), float("nan")
    scatter = float(np.median(resid[ok]) / math.sqrt(2 * math.log(2)))  # Rayleigh median -> sigma
    bad = np.flatnonzero(ok & (resid > max(GPS_JUMP_M, GPS_JUMP_SIGMAS * scatter)))
    return bad, scatter


# ---------------------------------------------------------------------------------------------------
# odometry against GPS


@functools.lru_cache(maxsize=4096)
def _gate(dof: int, alpha: float) -> float:
    return float(chi2.ppf(1.0 - alpha, max(dof, 1)))


def _pieces(n: int, cuts: list[int], free: tuple[int, int] | None = None) -> list[np.ndarray]:
    """The pieces (positions in a window of n fixes) when the dead reckoning is cut after fix ``m`` for every
    m in ``cuts``; ``free`` (u, v): fixes u..v are not tested and the dead reckoning is cut before u and after
    v (the pairs between them dropped). Pieces of one fix are left out: they fit anything."""
    keep = np.ones(n, bool)
    edges = set(cuts)
    if free is not None:
        keep[free[0]:free[1] + 1] = False
        edges |= {free[0] - 1, free[1]}
    piece = np.searchsorted(np.array(sorted(edges)), np.arange(n), side="left")
    out = [np.flatnonzero(keep & (piece == p)) for p in np.unique(piece[keep])]
    return [q for q in out if len(q) >= 2]


def _hypotheses(track: Track, gi: np.ndarray, noise: GpsNoise, cases: list[list[np.ndarray]]
                ) -> list[tuple[float, int, float]]:
    """For each case (its pieces: positions in ``gi``, each fitted on its own), the summed chi-square, its
    dof and the largest scale score; all pieces of all cases in one batched fit."""
    groups = [gi[q] for c in cases for q in c]
    if not groups:
        return [(0.0, 0, 0.0) for _ in cases]
    chi, score, _ = fit_windows(track, groups, noise)
    out, k = [], 0
    for c in cases:
        m = len(c)
        out.append((float(chi[k:k + m].sum()), sum(2 * len(q) - 3 for q in c),
                    float(score[k:k + m].max()) if m else 0.0))
        k += m
    return out


def _consistent(stat: float, dof: int, scale: float, alpha: float) -> bool:
    return dof > 0 and stat <= _gate(dof, alpha) and scale <= _gate(1, alpha)


def _pairs_between(track: Track, gi: np.ndarray, m0: int, m1: int) -> list[int]:
    """The chain pairs (frame index j of pair j-1 -> j) after GPS fix gi[m0] and up to fix gi[m1]'s frame."""
    j0, j1 = int(track.k[gi[m0]]) + 1, int(track.k[gi[m1]])
    return [j for j in range(j0, max(j1, j0) + 1) if track.chain[j] is not None]


def screen(frame_ids: np.ndarray, frame_t: np.ndarray, chain: list[OdometryDelta | None], gps: list[GpsFix],
           alpha: float = 1e-3, bias_m: float = 3.0, tau_s: float = 60.0) -> Screen:
    """The integrity screen of the module docstring. ``chain[i]``: the odometry from frame i-1 to i (None
    where there is none); ``gps`` sorted by time, working CRS (m); ``alpha``: the false-alarm rate of each
    chi-square test; ``bias_m``, ``tau_s``: the prior GPS bias level (per axis, m; raised to what the fixes'
    reported sigmas say) and time constant."""
    out = Screen()
    ids = np.asarray(frame_ids)
    t = np.asarray(frame_t, dtype=np.float64)
    chain = _kinematic_stage(ids, t, chain, out)
    if not gps:
        return out
    tg = np.array([g.t for g in gps])
    zg = np.array([[g.x, g.y] for g in gps])
    bad, _scatter = gps_point_outliers(tg, zg)
    for k in bad:
        out.gps_rejected.add(int(k))
        f = _frame_near(ids, t, tg[k])
        out.findings.append(Finding("gps", f, f, "rejected",
                                    f"fix at t={tg[k] - t[0]:.1f} s is {_jump(tg, zg, int(k)):.0f} m from its "
                                    "neighbours' track", 1, against="its neighbours"))
    if len(t) < 3 or all(d is None for d in chain[1:]):
        return out
    track = Track(t, chain, tg, zg, _usable(len(tg), out))
    wins = windows(track)
    out.n_windows = len(wins)
    if len(wins) < 3:
        return out
    # 1. steps between consecutive fixes: a single wrong fix or the edges of a burst (a jump away and one back)
    st = differences(track, wins, 1)
    v1 = per_axis_variance(st, np.ones(len(st.m), bool))
    if not math.isfinite(v1):
        return out
    flag = np.sum(st.d**2, axis=1) / np.maximum(v1 + st.var, 1e-6) > _gate(2, alpha)
    out.steps = {int(m): (d, v1 + float(var)) for m, d, var in zip(st.m, st.d, st.var, strict=True)}
    suspects, bursts = _gps_bursts(track, st, flag, v1, alpha, out)
    # 2. the GPS noise, from the steps not flagged
    dt_gps = float(np.median(np.diff(tg))) if len(tg) > 1 else 1.0
    lag = max(2, int(round(WALK_LAG_S / max(dt_gps, 1e-3))))
    stl = differences(track, wins, lag)
    flagged_m = set(st.m[flag].tolist())
    clean_l = np.array([not any(m + q in flagged_m for q in range(lag)) for m in stl.m], dtype=bool)
    reported = float(np.median([g.sigma_m for g in gps])) / REPORTED_TO_BIAS
    noise = gps_noise(st, stl, ~flag, clean_l, max(bias_m, reported), tau_s)
    out.gps_noise = noise
    for rej, size in bursts:  # the bursts of the steps, widened over their ramps now that the noise is known
        rej = _grow_burst(track.with_usable(_usable(len(tg), out)), noise, rej, out)
        out.findings.append(_burst_finding(ids, t, tg, rej, f"{size:.1f} m "))
    # 3. windows of two lengths (a drift such as a scale error shows over the long ones)
    _window_stage(t, ids, chain, tg, zg, noise, alpha, suspects, out)
    out.findings.sort(key=lambda f: f.first_frame)
    return out


def _window_stage(t: np.ndarray, ids: np.ndarray, chain: list[OdometryDelta | None], tg: np.ndarray, zg: np.ndarray,
                  noise: GpsNoise, alpha: float, suspects: set[int], out: Screen) -> None:
    """Stage 3 of the module docstring: the windows of both lengths tested against ``noise``, those beyond
    the gate (and those holding a step stage 1 flagged but did not explain) attributed; then again around
    the pairs just dropped, until nothing more is found (a stretch's edges can pass while its middle fails)."""
    near: set[int] | None = None  # after the first pass: the frames next to the pairs the last pass dropped
    for rnd in range(STAGE3_PASSES):
        before = set(out.odometry_dropped)
        chain3 = [None if i in out.odometry_dropped else d for i, d in enumerate(chain)]
        track = Track(t, chain3, tg, zg, _usable(len(tg), out))
        flagged: list[Window] = []
        n_win = 0
        for length in sorted(WINDOW_LENGTHS_S):
            wins = windows(track, length)
            if not wins:
                continue
            n_win += len(wins)
            chi, score, _ = fit_windows(track, [w.gi for w in wins], noise)
            for w, c2, sc in zip(wins, chi, score, strict=True):
                w.stat, w.scale, w.dof = float(c2), float(sc), 2 * len(w.gi) - 3
                if near is not None and not (near & set(range(w.a, w.b + 2))):
                    continue
                if (w.stat > _gate(w.dof, alpha) or w.scale > _gate(1, alpha)
                        or (rnd == 0 and any(int(m) in suspects for m in w.gi[:-1]))):
                    # a long window only where no shorter one already holds the fault: its stretch is then
                    # attributed on as few fixes as tell it
                    if not any(f.a <= w.b and w.a <= f.b for f in flagged if len(f.gi) < len(w.gi)):
                        flagged.append(w)
        if rnd == 0:
            out.n_windows, out.n_windows_flagged = n_win, len(flagged)
        for a, b in _stretches(flagged):
            _attribute(track, ids, a, b, noise, alpha, out, suspects, bursts=rnd == 0)
        new = out.odometry_dropped - before
        if not new:
            break
        near = {j + d for j in new for d in (-1, 0, 1)} - out.odometry_dropped


def _kinematic_stage(ids: np.ndarray, t: np.ndarray, chain: list[OdometryDelta | None], out: Screen
                     ) -> list[OdometryDelta | None]:
    """Stage 0: the pairs their neighbours' motion contradicts (backend.kinematics) replaced, one finding per
    group of them no more than ``KIN_GROUP`` frames apart; returns the chain with the replacements."""
    bad = kinematic_outliers(t, chain)
    if not bad:
        return chain
    out.odometry_replaced = {k: d for k, (d, _c2) in bad.items()}
    for g in runs(sorted(bad), KIN_GROUP):
        off = max(math.hypot(chain[k].dx - bad[k][0].dx, chain[k].dy - bad[k][0].dy) for k in g)  # type: ignore[union-attr]
        srcs = sorted({chain[k].source for k in g})  # type: ignore[union-attr]
        out.findings.append(Finding("odometry", int(ids[g[0] - 1]), int(ids[g[-1]]), "replaced",
                                    f"{len(g)} pair(s) ({', '.join(srcs)}) up to {off:.1f} m off the motion of "
                                    "the pairs either side; replaced by it", len(g), against="its neighbours"))
    return [out.odometry_replaced.get(i, d) for i, d in enumerate(chain)]


def _usable(n: int, out: Screen) -> np.ndarray:
    u = np.ones(n, bool)
    u[list(out.gps_rejected)] = False
    return u


def _gps_bursts(track: Track, st: Steps, flag: np.ndarray, v1: float, alpha: float, out: Screen
                ) -> tuple[set[int], list[tuple[list[int], float]]]:
    """Flagged steps between consecutive fixes: a jump away and a jump back within ``MAX_BURST_S`` that
    cancel (to ``BURST_CANCEL`` of their size and within the gate), the larger at least ``MIN_BURST_M``, are
    a GPS burst, whose fixes are rejected (backend.bursts: an edge may ramp over two steps; the largest
    burst first). Returns the first fixes of the other flagged steps (for the windows' attribution) and the
    bursts (their fixes, their size in m)."""
    ks = [int(k) for k in np.flatnonzero(flag)]
    pairs = burst_pairs(track.tg, st, ks, v1, _gate(2, alpha), min_size_m=MIN_BURST_M, cancel=BURST_CANCEL,
                        max_s=MAX_BURST_S)
    bursts: list[tuple[list[int], float]] = []
    for k, k2, size in pairs:
        rej = list(range(int(st.m[k]) + 1, int(st.m[k2]) + 1))
        out.gps_rejected.update(rej)
        bursts.append((rej, size))
    done = {k for k, _, _ in pairs} | {k2 for _, k2, _ in pairs}
    return {int(st.m[k]) for k in ks if k not in done}, bursts


def _grow_burst(track: Track, noise: GpsNoise, fixes: list[int], out: Screen) -> list[int]:
    """The rejected burst ``fixes`` (already in ``out.gps_rejected``, left out of ``track``) widened by the
    neighbouring fixes that are off too: one at a time, the side whose fix lowers the chi-square of the
    window around the burst most, while that drop passes the 2-dof gate at ``GROW_ALPHA`` and the burst
    stays within ``MAX_BURST_S``."""
    rej = sorted(fixes)
    seg = track.seg[track.k[rej[0]]]
    gate = _gate(2, GROW_ALPHA)
    while True:
        lo, hi = track.tg[rej[0]] - WINDOW_S, track.tg[rej[-1]] + WINDOW_S
        gi = np.flatnonzero(track.inside & (track.tg >= lo) & (track.tg <= hi) & (track.seg[track.k] == seg))
        before, after = gi[gi < rej[0]], gi[gi > rej[-1]]
        # a side may be used up (the burst then reaches the stretch's end) while the other holds the fit
        cand = [c for c, other in ((before[-1] if len(before) else None, after),
                                   (after[0] if len(after) else None, before))
                if c is not None and len(other) >= BURST_SIDE_FIXES
                and max(track.tg[rej[-1]], track.tg[c]) - min(track.tg[rej[0]], track.tg[c]) <= MAX_BURST_S]
        if not cand:
            break
        base = _hypotheses(track, gi, noise, [[np.arange(len(gi))]])[0][0]
        trials = _hypotheses(track, gi, noise, [[np.flatnonzero(gi != c)] for c in cand])
        drop, c = max(zip([base - x[0] for x in trials], cand, strict=True), key=lambda z: z[0])
        if drop <= gate:
            break
        rej = sorted(rej + [int(c)])
        track.inside[c] = False
        out.gps_rejected.add(int(c))
    return rej


def _burst_finding(ids: np.ndarray, t: np.ndarray, tg: np.ndarray, rej: list[int], size: str = "") -> Finding:
    """The finding of a rejected GPS burst (fixes ``rej``; ``size``: "9.1 m " where the steps measured it)."""
    return Finding("gps", _frame_near(ids, t, tg[rej[0]]), _frame_near(ids, t, tg[rej[-1]]), "rejected",
                   f"{len(rej)} fix(es) {size}off the odometry's track, which the fixes before and after agree "
                   "with", len(rej), against="the odometry")


def _frame_near(ids: np.ndarray, t: np.ndarray, tq: float) -> int:
    return int(ids[int(np.argmin(np.abs(t - tq)))])


def _jump(tg: np.ndarray, zg: np.ndarray, k: int) -> float:
    nb = [j for j in (k - 1, k + 1) if 0 <= j < len(tg)]
    return float(min(np.hypot(*(zg[k] - zg[j])) for j in nb)) if nb else 0.0


def _stretches(flagged: list[Window]) -> list[tuple[int, int]]:
    """Overlapping flagged windows joined: (first, last frame index)."""
    spans = sorted((w.a, w.b) for w in flagged)
    out: list[tuple[int, int]] = []
    for a, b in spans:
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _attribute(track: Track, ids: np.ndarray, a: int, b: int, noise: GpsNoise, alpha: float, out: Screen,
               suspects: set[int] | None = None, bursts: bool = True) -> None:
    """Blame the GPS or the odometry for the inconsistent stretch of frames a..b (module docstring, 3): the
    first of these hypotheses that makes the extended window consistent wins: a burst of GPS fixes (at most
    ``MAX_BURST_S``, agreeing fixes on both sides), wrong pairs between one or two pairs of consecutive GPS
    fixes, the shortest run of wrong pairs; else every pair of the stretch is dropped. Positions are
    resolved to the GPS's rate: the pairs between two consecutive fixes are one unit. A run is widened over
    the neighbouring steps that stage 1 flagged (``suspects``: the first fix of each): the shortest run
    that makes the window consistent can leave a frozen stretch's last pairs out."""
    t = track.t
    lo, hi = t[a] - WINDOW_S, t[b] + WINDOW_S
    gi = np.flatnonzero(track.inside & (track.tg >= lo) & (track.tg <= hi))
    gi = gi[track.seg[track.k[gi]] == track.seg[a]]
    n = len(gi)
    if n < MIN_WINDOW_FIXES:
        return
    # 1. a burst of GPS fixes u..v, the shortest that explains the misfit (first pass only: a window still
    # inconsistent once its burst is gone is the odometry's)
    burst = _burst_hypothesis(track, gi, noise, alpha) if bursts else None
    if burst is not None and _one_way(out.steps, gi[max(burst[0] - 1 - BURST_SIDE_FIXES, 0)],
                                      gi[min(burst[1] + BURST_SIDE_FIXES, n - 1)], alpha):
        burst = None
    if burst is not None:
        rej = [int(k) for k in gi[burst[0]:burst[1] + 1]]
        out.gps_rejected.update(rej)
        rej = _grow_burst(track.with_usable(_usable(len(track.tg), out)), noise, rej, out)
        out.findings.append(_burst_finding(ids, t, track.tg, rej))
        return
    # 2. wrong pairs between one or two pairs of consecutive fixes (greedy)
    cuts: list[int] = []
    for _ in range(MAX_BREAKS):
        ms = [m for m in range(n - 1) if m not in cuts]
        if not ms:
            break
        trial = list(zip(_hypotheses(track, gi, noise, [_pieces(n, cuts + [m]) for m in ms]), ms, strict=True))
        (st, dof, sc), m = min(trial, key=lambda x: x[0][0] - x[0][1])
        cuts.append(m)
        if _consistent(st, dof, sc, alpha):
            for m in sorted(cuts):
                _drop(track, ids, _pairs_between(track, gi, m, m + 1), out, "breaks the agreement with GPS")
            return
    # 3. the shortest run of wrong pairs (at most MAX_RUN_S), fixes u..v left free
    run = _run_hypothesis(track, gi, noise, alpha)
    if run is not None:
        u, v = run
        sus = suspects or set()
        while u > 1 and int(gi[u - 2]) in sus:  # the step from fix u-2 to u-1 was flagged too
            u -= 1
        while v < n - 2 and int(gi[v + 1]) in sus:
            v += 1
        _drop(track, ids, _pairs_between(track, gi, u - 1, v + 1), out, "disagree with GPS beyond their covariance")
        return
    _inflate(track, ids, gi, [j for j in range(a + 1, b + 1) if track.chain[j] is not None], noise, alpha, out)


def _one_way(steps: dict[int, tuple[np.ndarray, float]], m0: int, m1: int, alpha: float) -> bool:
    """Whether the GPS, less the odometry, moves one way from fix ``m0`` to fix ``m1`` (a suspected burst
    and a few fixes either side): the steps' sum at the end is beyond the chi-square gate of their summed
    variance and more than half the largest it reached on the way. A burst jumps or ramps away and back; a
    wrong stretch of odometry (a wrong scale carried on by the constant-speed guess: car-canyon seed 5, 25
    m short over five pairs, passed for a 12-s burst, car-open seed 5, 19 m over four, for a 10-s one)
    shifts the rest one way, and leaving the GPS out there made the windows consistent too: the track then
    followed the short odometry 16-25 m off."""
    rows = [steps[m] for m in sorted(steps) if m0 <= m <= m1]
    if not rows:
        return False
    c = np.cumsum([d for d, _ in rows], axis=0)
    total = c[-1]
    var = sum(v for _, v in rows)
    return bool(float(total @ total) > _gate(2, alpha) * var and np.hypot(*total) > 0.5 * np.hypot(*c.T).max())


def _run_hypothesis(track: Track, gi: np.ndarray, noise: GpsNoise, alpha: float) -> tuple[int, int] | None:
    """The shortest run of wrong pairs (at most ``MAX_RUN_S``) whose dropping, with the fixes u..v between
    them left free, makes the window consistent: (u, v) or None."""
    n, tg = len(gi), track.tg[gi]
    for length in range(n - 2):
        us = [u for u in range(1, n - 1 - length) if tg[u + length + 1] - tg[u - 1] <= MAX_RUN_S]
        res = _hypotheses(track, gi, noise, [_pieces(n, [], free=(u, u + length)) for u in us])
        for u, (st, dof, sc) in zip(us, res, strict=True):
            if _consistent(st, dof, sc, alpha):
                return u, u + length
    return None


def _burst_hypothesis(track: Track, gi: np.ndarray, noise: GpsNoise, alpha: float) -> tuple[int, int] | None:
    """The shortest burst of fixes u..v (positions in ``gi``, at most ``MAX_BURST_S``, ``BURST_SIDE_FIXES``
    agreeing fixes on both sides) whose removal makes the window consistent: (u, v) or None."""
    n, tg = len(gi), track.tg[gi]
    for length in range(n - 2 * BURST_SIDE_FIXES):
        us = [u for u in range(BURST_SIDE_FIXES, n - BURST_SIDE_FIXES - length) if tg[u + length] - tg[u] <= MAX_BURST_S]
        res = _hypotheses(track, gi, noise, [[np.r_[0:u, u + length + 1:n]] for u in us])
        for u, (st, dof, sc) in zip(us, res, strict=True):
            if _consistent(st, dof, sc, alpha):
                return u, u + length
    return None


def _inflate(track: Track, ids: np.ndarray, gi: np.ndarray, pairs: list[int], noise: GpsNoise, alpha: float,
             out: Screen) -> None:
    """No short explanation: the pairs' covariances scaled by the smallest factor (bisected on a log scale,
    at most ``MAX_INFLATION``) that makes the window consistent; dropped where even that does not.
    Scaled pairs still carry the shape the visual fixes need to tell a wrong fix from a right one."""
    if not pairs:
        return
    def ok(k: float) -> bool:
        chain = [replace(d, cov=np.asarray(d.cov) * k) if (j in pairs and d is not None) else d
                 for j, d in enumerate(track.chain)]
        st, sc, _ = track.with_covariances(chain).stat(gi, noise)
        return _consistent(st, 2 * len(gi) - 3, sc, alpha)

    if not ok(MAX_INFLATION):
        _drop(track, ids, pairs, out, "disagree with GPS beyond their covariance")
        return
    lo, hi = 0.0, math.log(MAX_INFLATION)
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if ok(math.exp(mid)) else (mid, hi)
    k = math.exp(hi)
    for j in pairs:
        out.odometry_scaled[j] = max(out.odometry_scaled.get(j, 1.0), k)
    srcs = sorted({track.chain[j].source for j in pairs})  # type: ignore[union-attr]
    out.findings.append(Finding("odometry", int(ids[pairs[0] - 1]), int(ids[pairs[-1]]), "down-weighted",
                                f"{len(pairs)} pairs ({', '.join(srcs)}) disagree with GPS; their covariance "
                                f"scaled by {k:.0f}", len(pairs)))


def _drop(track: Track, ids: np.ndarray, pairs: list[int], out: Screen, why: str) -> None:
    if not pairs:
        return
    out.odometry_dropped.update(pairs)
    srcs = sorted({track.chain[j].source for j in pairs})  # type: ignore[union-attr]
    what = f"pair {ids[pairs[0] - 1]}->{ids[pairs[0]]}" if len(pairs) == 1 else f"{len(pairs)} pairs"
    out.findings.append(Finding("odometry", int(ids[pairs[0] - 1]), int(ids[pairs[-1]]), "dropped",
                                f"{what} ({', '.join(srcs)}) {why}", len(pairs)))


def apply_screen(chain: list[OdometryDelta | None], gps: list[GpsFix], s: Screen
                 ) -> tuple[list[OdometryDelta | None], list[GpsFix]]:
    """The chain with the dropped pairs removed (None) and the scaled ones' covariances scaled, and the
    time-sorted GPS without the rejected fixes."""
    chain = [s.odometry_replaced.get(i, d) for i, d in enumerate(chain)]
    new_chain = [None if (d is None or i in s.odometry_dropped) else
                 replace(d, cov=np.asarray(d.cov) * s.odometry_scaled[i]) if i in s.odometry_scaled else d
                 for i, d in enumerate(chain)]
    kept = [g for k, g in enumerate(gps) if k not in s.gps_rejected]
    return new_chain, kept


def gps_model(cfg: BackendConfig, s: Screen) -> BackendConfig:
    """``cfg`` with the graph's GPS model from the screen's noise (``backend.gps_noise_from_run``, and no
    ``gps_white_sigma_m`` set): the white sigma is the measured white noise plus the bias's wander within one
    bias block (the graph holds the bias constant over ``gps_bias_step_s``), the bias level and time
    constant those of :class:`GpsNoise`."""
    n = s.gps_noise
    if n is None or not cfg.gps_noise_from_run or cfg.gps_white_sigma_m is not None or not cfg.gps_bias:
        return cfg
    # a random walk's variance about its mean over a block of length T is D T / 6, D = 2 bias^2 / tau
    within = 2.0 * n.bias_m**2 / n.tau_s * cfg.gps_bias_step_s / 6.0
    white = math.sqrt(n.white_m**2 + within)
    return cfg.model_copy(update={"gps_white_sigma_m": white, "gps_bias_sigma_m": n.bias_m, "gps_bias_tau_s": n.tau_s})
