"""A causal estimator held to the GPS: never a placeholder, never a lock-in that GPS contradicts.

:class:`GpsGuard` wraps an online estimator (iSAM2's :class:`~backend.online.OnlineSmoother` or the
:class:`~backend.ekf.EkfFilter`) with the same interface and checks each frame's estimate against the
GPS alone: the last received fix moved to the frame's time by the velocity of the last two (causal), with
the receiver's reported accuracy as a per-axis sigma (at least the bias level) plus the extrapolation's.

- **Start-up.** Until the estimator knows the position at least as well as the GPS does (its largest
  position sigma below the GPS's) and its estimate is within the gate of the GPS, the output is the GPS
  estimate: the first frames are never a placeholder at the origin with a sigma of 100 m. The switch to the
  estimator is therefore never a jump beyond the gate (``GATE_CHI2``, 2 dof, 99.7 %: 3 sigma).
- **A lock is confirmed first.** Once visual fixes arrive, the estimator's output is used only after one
  fix has been confirmed by another at least ``CONFIRM_S`` and ``CONFIRM_M`` later that agrees with it
  through the odometry (the guard dead-reckons the odometry itself). Fixes closer in time share their
  error (an aliased view stays aliased for a few frames), so the first fixes of a run can agree with each
  other and all be metres off; until the confirmation the GPS estimate is output. Fixes that confirm
  each other but that the estimator refused (it holds an earlier, wrong lock) make it solve its history
  again with them (``relocalize``, where it has one).
- **Lock-in.** An estimate the GPS contradicts beyond the gate for ``PERSIST_S`` (a wrong heading carried
  by odometry, an aliased fix taken; a GPS burst is shorter), or for ``PERSIST_SMOOTH_S`` where the GPS
  has not jumped meanwhile (then it is no burst), is replaced by the GPS estimate, and the
  estimator solves its history again (``resolve()``, where it has one: the batch smoother's robust stages
  and the integrity screen over everything received); it is used again once it agrees with the GPS.
- **Displacement.** Once per GPS fix, the estimate's displacement over the last ``MOVE_S`` is tested
  against the GPS's, whose bias cancels in the difference (where the GPS has not jumped meanwhile). A wrong
  stretch of odometry under a lock on visual fixes (a VO pair metres short with a small sigma, its speed
  carried on) shows here within a frame or two, where the absolute gate waits for a GPS that is metres off
  anyway. The estimate gives way to the GPS at once, the estimator solves its history again without the
  odometry of that span, and it is used again only after a later span agrees and, for ``MOVE_RECOVER_S``,
  once a visual fix has anchored it again.

``n_gps_frames`` counts the frames output from the GPS, ``n_resolves`` the re-solves, ``n_moved_off`` the
displacement failures.
"""

from __future__ import annotations

import bisect
import math
from typing import Any

import numpy as np

from backend.graph import gps_white_sigma
from fusion.core.config import BackendConfig
from fusion.core.errors import SkyfixError
from fusion.core.types import AbsoluteFix, Estimate, GpsFix, OdometryDelta

#: chi-square, 2 dof, 99.73 % (3 sigma): the gate between an estimate and the GPS
GATE_CHI2 = 11.83
#: how long (s) the GPS must contradict a trusted estimate before the GPS's is used and the estimator
#: solves its history again: longer than a multipath burst (backend.screen.MAX_BURST_S), which
#: contradicts a good estimate for a few seconds (with 3 frames, a synthetic run with bursts re-solved
#: four times in 500 frames, 0.5-0.9 s each)
PERSIST_S = 12.0
#: ... but only this long (s) when the GPS has not jumped meanwhile (a wrong stretch of odometry, not a burst)
PERSIST_SMOOTH_S = 2.0
#: the span (s) over which the estimate's displacement is tested against the GPS's: the bias cancels in a
#: difference, so a wrong stretch of odometry shows in a few seconds, before the absolute gate sees it
MOVE_S = 3.0
#: per-axis sigma (m) of the GPS's displacement over MOVE_S where it has not jumped (the simulator's four
#: regimes: rms 1.0-1.55 m, largest 6.9 m)
MOVE_SIGMA_M = 1.5
#: chi-square, 2 dof, 1 - 1e-5: the displacement gate (a false alarm costs a re-solve)
MOVE_CHI2 = 23.0
#: how long (s) after a displacement failure the estimate needs a visual fix's certainty to be used again
MOVE_RECOVER_S = 30.0
#: a 68 % radius over the per-axis sigma of a 2-D Gaussian (sqrt(-2 ln 0.32))
REPORTED_TO_AXIS = 1.51
#: a GPS fix this far (m) from where the velocity of the two before it puts it is a jump (multipath)
GPS_JUMP_M = 3.0
#: the GPS velocity's uncertainty (m/s per axis) that grows the extrapolation's sigma
VELOCITY_SIGMA_MPS = 1.5
#: GPS fixes further apart than this (s) give no velocity
MAX_VELOCITY_GAP_S = 3.0
#: a fix confirms an earlier one at least this long (s) and this far (m) before it: the visual fixes'
#: errors are correlated over about 2.5 s (docs/tuning.md, "The fixes' correlation")
CONFIRM_S = 5.0
CONFIRM_M = 10.0
#: fixes older than this (s) are not used to confirm a new one
CONFIRM_WINDOW_S = 60.0
#: chi-square, 2 dof and 1 dof, 95 %: two fixes agree through the odometry between them (displacement,
#: distance)
CONFIRM_CHI2 = 5.99
CONFIRM_LEN_CHI2 = 3.84


def _velocity(later: GpsFix, earlier: GpsFix) -> np.ndarray | None:
    """The GPS's velocity (m/s) from two fixes, None where they are not 0-``MAX_VELOCITY_GAP_S`` apart."""
    dt = later.t - earlier.t
    return (later.xy - earlier.xy) / dt if 0 < dt <= MAX_VELOCITY_GAP_S else None


class GpsGuard:
    """``inner`` (any causal estimator with ``add_gps``, ``add_fix``, ``add_frame``, ``estimate``) checked
    against the GPS (module docstring)."""

    def __init__(self, inner: Any, cfg: BackendConfig) -> None:
        self.inner = inner
        self.cfg = cfg
        self._gps: list[GpsFix] = []
        self._gps_t: list[float] = []  # their times
        self._last_jump_t: float | None = None  # the last fix the GPS's own track did not predict
        self._trusted = False
        self._outside_since: float | None = None
        self.n_gps_frames = 0
        self.n_resolves = 0
        # the guard's own dead reckoning: frame -> (stretch, x, y, yaw, summed position and yaw variance)
        self._dr: dict[int, tuple[int, float, float, float, float, float]] = {}
        self._last_frame: int | None = None
        self._stretch = 0
        self._heading: dict[int, tuple[float, float]] = {}  # frame -> the estimator's yaw and its variance
        self._fixes: list[AbsoluteFix] = []  # received, not yet confirmed
        self._tested: set[int] = set()  # ids of those already tested against the ones before them
        self.confirmed = False
        self._any_fix = False
        self._recent: list[tuple[float, np.ndarray, np.ndarray]] = []  # the last frames' (t, xy, 2x2 cov)
        self._moved_at: float | None = None  # the GPS time last tested by :meth:`_moved_off`
        self._fail_t: float | None = None  # the end of the last span that failed it
        self._pass_t0: float | None = None  # the start of the last span that passed it
        self.n_moved_off = 0

    # -- the estimator's interface -----------------------------------------------------------------------

    def add_gps(self, fix: GpsFix) -> None:
        if self._gps and fix.t < self._gps[-1].t:  # out of order: keep the list sorted
            self._gps.append(fix)
            self._gps.sort(key=lambda g: g.t)
            self._gps_t = [g.t for g in self._gps]
        else:
            self._gps.append(fix)
            self._gps_t.append(fix.t)
            self._note_jump(fix)
        self.inner.add_gps(fix)

    def _note_jump(self, fix: GpsFix) -> None:
        """Whether the new fix is further than ``GPS_JUMP_M`` from where the two before it predict it."""
        if len(self._gps) < 3:
            return
        h, k = self._gps[-2], self._gps[-3]
        v = _velocity(h, k)
        if v is None or not 0 < fix.t - h.t <= MAX_VELOCITY_GAP_S:
            return
        if float(np.hypot(*(fix.xy - (h.xy + v * (fix.t - h.t))))) > GPS_JUMP_M:
            self._last_jump_t = fix.t

    def add_fix(self, fix: AbsoluteFix) -> None:
        if not self.confirmed:
            self._fixes.append(fix)
            self._any_fix = True
        self.inner.add_fix(fix)

    def add_frame(self, frame: int, t: float, odometry: OdometryDelta | None) -> Estimate:
        if self.confirmed:
            return self._checked(self.inner.add_frame(frame, t, odometry))
        self._dead_reckon(int(frame), odometry)
        e = self.inner.add_frame(frame, t, odometry)
        self._heading[int(frame)] = (e.yaw, float(np.asarray(e.cov)[2, 2]))
        pair = self._confirm(t)
        keep = {int(f.frame) for f in self._fixes} | {int(frame)}  # what later tests can still need
        self._dr = {k: v for k, v in self._dr.items() if k in keep}
        self._heading = {k: v for k, v in self._heading.items() if k in keep}
        if pair is not None:
            e = self._take(pair, int(frame), e)
        return self._checked(e)

    def estimate(self, frame: int) -> Estimate:
        return self._checked(self.inner.estimate(frame), count=False)

    def relocalize(self, fixes: list[AbsoluteFix]) -> int:
        return int(self.inner.relocalize(fixes)) if hasattr(self.inner, "relocalize") else 0

    def __getattr__(self, name: str) -> Any:  # n_fixes_rejected and the like
        return getattr(self.inner, name)

    # -- confirming the visual fixes ------------------------------------------------------------------

    def _dead_reckon(self, frame: int, d: OdometryDelta | None) -> None:
        prev = self._dr.get(self._last_frame) if self._last_frame is not None else None
        if prev is None or d is None or d.frame_i != self._last_frame:
            self._stretch += 1
            self._dr[frame] = (self._stretch, 0.0, 0.0, 0.0, 0.0, 0.0)
        else:
            s, x, y, yaw, vp, vy = prev
            c, sn = math.cos(yaw), math.sin(yaw)
            cov = np.asarray(d.cov)
            self._dr[frame] = (s, x + c * d.dx - sn * d.dy, y + sn * d.dx + c * d.dy, yaw + d.dyaw,
                               vp + 0.5 * float(cov[0, 0] + cov[1, 1]), vy + float(cov[2, 2]))
        self._last_frame = frame

    def _agree(self, a: AbsoluteFix, b: AbsoluteFix) -> bool:
        """Fix ``b`` confirms ``a``: far enough apart in time and space, and, on one stretch of odometry,
        their distance and difference are the dead reckoning's (turned onto the world by the estimator's
        heading at ``a``) within CONFIRM_LEN_CHI2 and CONFIRM_CHI2; across stretches, their difference is
        the GPS's (:meth:`_agree_by_gps`)."""
        da, db = self._dr[int(a.frame)], self._dr[int(b.frame)]
        if abs(b.t - a.t) < CONFIRM_S:
            return False
        if da[0] != db[0]:
            return self._agree_by_gps(a, b)
        yaw_a, var_a = self._heading.get(int(a.frame), (da[3], math.pi**2))
        th = yaw_a - da[3]
        local = np.array([db[1] - da[1], db[2] - da[2]])
        dist = float(np.hypot(*local))
        if dist < CONFIRM_M:
            return False
        c, sn = math.cos(th), math.sin(th)
        pred = np.array([c * local[0] - sn * local[1], sn * local[0] + c * local[1]])
        fixes = np.asarray(a.cov) + np.asarray(b.cov)
        # the distance between them, which no heading error changes (an alias along the road shows here
        # even where the heading is still uncertain): the odometry's variance and the fixes' along it
        seen = b.xy - a.xy
        u = seen / max(float(np.hypot(*seen)), 1e-9)
        var_len = abs(db[4] - da[4]) + float(u @ fixes @ u)
        if (float(np.hypot(*seen)) - dist) ** 2 > CONFIRM_LEN_CHI2 * var_len:
            return False
        # the displacement: the odometry's own variance, and its heading's at a (and, on average, a third
        # of the heading variance it accumulates between them) times the squared lever
        var = abs(db[4] - da[4]) + (var_a + abs(db[5] - da[5]) / 3.0) * dist**2
        r = seen - pred
        return float(r @ np.linalg.solve(fixes + var * np.eye(2), r)) <= CONFIRM_CHI2

    def _agree_by_gps(self, a: AbsoluteFix, b: AbsoluteFix) -> bool:
        """Without odometry between them: the fixes' difference against the GPS's displacement between
        their times, whose error is the white noise of both ends and the bias's change over the interval
        (the GPS model's Gauss-Markov bias)."""
        at_a, at_b = self._gps_xy(a.t), self._gps_xy(b.t)
        if at_a is None or at_b is None:
            return False
        (ga, va), (gb, vb) = at_a, at_b
        seen = b.xy - a.xy
        if float(np.hypot(*seen)) < CONFIRM_M:
            return False
        g = self._gps[-1]
        white = gps_white_sigma(self.cfg, g)
        bias = self.cfg.gps_bias_sigma_m**2 * 2.0 * (1.0 - math.exp(-abs(b.t - a.t) / self.cfg.gps_bias_tau_s)) \
            if self.cfg.gps_bias else 0.0
        r = seen - (gb - ga)
        S = np.asarray(a.cov) + np.asarray(b.cov) + (2.0 * white**2 + bias + va + vb) * np.eye(2)
        return float(r @ np.linalg.solve(S, r)) <= CONFIRM_CHI2

    def _gps_xy(self, t: float) -> tuple[np.ndarray, float] | None:
        """The received GPS at time ``t`` and the variance (m^2 per axis) that its interpolation adds:
        between the fixes around it, or past the last one by the velocity of the last two; else None."""
        ts = self._gps_t
        k = bisect.bisect_left(ts, t)
        if 0 < k < len(ts) and ts[k] - ts[k - 1] <= MAX_VELOCITY_GAP_S:
            w = (t - ts[k - 1]) / max(ts[k] - ts[k - 1], 1e-9)
            return (1.0 - w) * self._gps[k - 1].xy + w * self._gps[k].xy, 0.0
        v = _velocity(self._gps[-1], self._gps[-2]) if k == len(ts) and k >= 2 else None
        if v is not None and t - ts[-1] <= MAX_VELOCITY_GAP_S:
            dt = t - ts[-1]
            return self._gps[-1].xy + v * dt, (VELOCITY_SIGMA_MPS * dt) ** 2
        return None

    def _take(self, pair: tuple[AbsoluteFix, AbsoluteFix], frame: int, e: Estimate) -> Estimate:
        """Two fixes confirmed each other: the estimator must agree with them (where it can tell its
        estimate of their frames; ``e`` is this frame's). One that rejected them (it holds an earlier,
        wrong lock) solves its history again with them (``relocalize``); one that still disagrees is not
        trusted, and the pair is forgotten."""
        def agrees(f: AbsoluteFix, current: Estimate) -> bool:
            est: Estimate | None = current
            if int(f.frame) != frame:
                try:
                    est = self.inner.estimate(int(f.frame)) if hasattr(self.inner, "estimate") else None
                except SkyfixError:  # a frame the fixed-lag window has left
                    est = None
            if est is None:
                return True
            r = f.xy - est.xy
            return float(r @ np.linalg.solve(np.asarray(est.cov)[:2, :2] + np.asarray(f.cov), r)) <= GATE_CHI2

        a, b = pair
        if agrees(a, e) and agrees(b, e):
            self.confirmed = True
        elif hasattr(self.inner, "relocalize"):
            self.n_resolves += 1
            self.inner.relocalize([a, b])
            e = self.inner.estimate(frame)
            self.confirmed = agrees(a, e) and agrees(b, e)
        if self.confirmed:
            self._fixes, self._tested, self._dr, self._heading = [], set(), {}, {}
        else:
            self._fixes = [f for f in self._fixes if f is not a and f is not b]
        return e

    def _confirm(self, t: float) -> tuple[AbsoluteFix, AbsoluteFix] | None:
        """Test the fixes whose frames have been added against the ones tested before (those of the last
        CONFIRM_WINDOW_S: across longer stretches the dead reckoning's variance says little); the first
        pair that agrees, or None."""
        self._fixes = [f for f in self._fixes if f.t >= t - CONFIRM_WINDOW_S]
        self._tested &= {id(f) for f in self._fixes}
        ready = [f for f in self._fixes if int(f.frame) in self._dr]
        for f in ready:
            if id(f) in self._tested:
                continue
            for a in ready:
                if id(a) in self._tested and self._agree(a, f):
                    return a, f
            self._tested.add(id(f))
        return None

    # -- the check ---------------------------------------------------------------------------------------

    def gps_estimate(self, frame: int, t: float, yaw: float, yaw_var: float) -> Estimate | None:
        """The GPS alone at time ``t`` (causal: fixes received so far), or None before the first fix."""
        if not self._gps:
            return None
        g = self._gps[-1]
        dt = t - g.t
        # with one fix there is no velocity yet: the vehicle may move at any city speed
        s_v = VELOCITY_SIGMA_MPS if len(self._gps) > 1 else 10.0
        v = _velocity(g, self._gps[-2]) if len(self._gps) > 1 else None
        if v is None:
            v = np.zeros(2)
        elif float(np.hypot(*v)) > 1.0:
            yaw, yaw_var = math.atan2(v[1], v[0]), math.radians(20.0) ** 2
        s2 = self._gps_var(g) + (s_v * abs(dt)) ** 2
        xy = g.xy + v * dt
        return Estimate(frame, t, float(xy[0]), float(xy[1]), yaw, np.diag([s2, s2, yaw_var]))

    def _moved_off(self, e: Estimate) -> bool | None:
        """Whether the estimate's displacement over the last ``MOVE_S`` to the last GPS fix's time differs
        from the GPS's beyond ``MOVE_CHI2`` (the estimate interpolated between the frames around each time,
        the GPS between its fixes); None where not tested: once per GPS fix, and not where the GPS jumped.
        After a failure the estimate is clean again once a test over a later span passes."""
        self._recent.append((e.t, e.xy.copy(), np.asarray(e.cov)[:2, :2].copy()))
        while len(self._recent) > 2 and self._recent[1][0] < e.t - MOVE_S - MAX_VELOCITY_GAP_S:
            self._recent.pop(0)
        if not self._gps:
            return None
        t1 = self._gps[-1].t
        t0 = t1 - MOVE_S
        if t1 == self._moved_at or self._recent[0][0] > t0 or t1 > e.t:
            return None
        self._moved_at = t1
        if self._last_jump_t is not None and self._last_jump_t > t0 - 1.0:
            return None
        ends = [self._at(t0), self._at(t1)]
        g0, g1 = self._gps_xy(t0), self._gps_xy(t1)
        if ends[0] is None or ends[1] is None or g0 is None or g1 is None:
            return None
        (x0, p0), (x1, p1) = ends[0], ends[1]
        r = (x1 - x0) - (g1[0] - g0[0])
        S = p0 + p1 + (2.0 * MOVE_SIGMA_M**2 + g0[1] + g1[1]) * np.eye(2)
        if float(r @ np.linalg.solve(S, r)) <= MOVE_CHI2:
            self._pass_t0 = t0
            return False
        self._fail_t = t1
        self.n_moved_off += 1
        return True

    def _moves_with_gps(self) -> bool:
        """No displacement failure yet, or a span after the last one passed."""
        return self._fail_t is None or (self._pass_t0 is not None and self._pass_t0 > self._fail_t)

    def _anchored(self, e: Estimate, P: np.ndarray, G: np.ndarray) -> bool:
        """Within ``MOVE_RECOVER_S`` of a displacement failure the estimate is used again only once it knows
        the position to half the GPS's sigma (a visual fix has anchored it again): the odometry that failed
        has left it offset, moving in step with the GPS, and as unsure as the GPS."""
        if self._fail_t is None or e.t - self._fail_t >= MOVE_RECOVER_S:
            return True
        return float(np.linalg.eigvalsh(P).max()) <= 0.25 * float(G[0, 0])

    def _at(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The recent estimates at time ``t``: linear between the frames around it (their larger covariance)."""
        for (ta, xa, pa), (tb, xb, pb) in zip(self._recent, self._recent[1:], strict=False):
            if ta <= t <= tb:
                w = (t - ta) / max(tb - ta, 1e-9)
                return (1.0 - w) * xa + w * xb, pa if np.trace(pa) > np.trace(pb) else pb
        return None

    def _gps_var(self, g: GpsFix) -> float:
        """Per-axis variance (m^2) of a GPS fix: its reported accuracy (a 68 % radius, ``sigma_m``) as a
        per-axis sigma, at least the back end's bias level. The back end's model (bias plus what the
        reported figure leaves as white noise) counted the radius as a per-axis sigma: 8-9 m per axis in
        street canyons where the errors' rms was 4-6 m, and a gate that let the estimate drift 25 m off."""
        return max(g.sigma_m / REPORTED_TO_AXIS, self.cfg.gps_bias_sigma_m) ** 2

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
        # a GPS burst contradicts a good estimate for a few seconds; a lock-in lasts. A GPS that has not
        # jumped since (each fix where its predecessors' velocity put it) is no burst: the estimate left it
        smooth = self._last_jump_t is None or self._outside_since is None or self._last_jump_t < self._outside_since
        lasting = self._outside_since is not None and e.t - self._outside_since >= (
            PERSIST_SMOOTH_S if smooth else PERSIST_S)
        moved = self._moved_off(e) is True if count else False
        if self._trusted and (lasting or moved):
            self._trusted = False
            if count and hasattr(self.inner, "resolve"):
                self.n_resolves += 1
                # a displacement the GPS's contradicts: the odometry over it is wrong, and the estimate is
                # not used again before its displacement agrees with the GPS's over a later span
                span = (self._moved_at - MOVE_S - 1.0, e.t) if moved and self._moved_at is not None else None
                self.inner.resolve(drop_between=span)
                self._recent = []
                e2 = self.inner.estimate(e.frame)
                r = e2.xy - g.xy
                if not moved and float(r @ np.linalg.solve(np.asarray(e2.cov)[:2, :2] + G, r)) <= GATE_CHI2:
                    self._trusted = True
                    self._outside_since = None
                    return e2
        elif not self._trusted and inside and knows and self._moves_with_gps() and self._anchored(e, P, G):
            self._trusted = True
        # trusted, its fixes confirmed, and knowing the position at least as well as the GPS (a long stretch
        # without fixes on poor odometry can make it know less: the GPS is then the better answer)
        if self._trusted and (self.confirmed or not self._any_fix) and knows:
            return e
        if count:
            self.n_gps_frames += 1
        return g
