"""Offline smoothing: the whole trajectory at once, batch Levenberg-Marquardt in gtsam.

Stages (each starts from the previous solution):

1. Huber on the visual fixes (convex: it converges from a GPS-level start even when the fixes are
   20 sigma away from it) and ``backend.gps_kernel`` on GPS.
2. Only when fewer than half of the fixes lie within ``fix_gate_sigma`` of that solution (it may have been
   dragged by a majority of wrong fixes): ``backend.fix_kernel`` (Cauchy by default), non-convex, started
   from stage 1 and from the solution without any fix (GPS + odometry); the lower robust cost wins. On
   set-like data (a few % to 20 % wrong fixes) running it always changed no median error by more than
   1 cm, and it costs half the batch time, so it is kept for the case that needs it.
3. With ``refit_inliers``: the fixes whose residual is within ``fix_gate_sigma`` (Mahalanobis, their
   own covariance) and have another such fix within ``fix_support_s`` enter Gaussian, the others
   are dropped (a lone fitted fix is more likely a wrong one the non-convex stage settled on); only
   where there are fewer than 3 fixes in all, a lone one is kept if it lies within 2 sigma (its own and
   the GPS's) of the solution without fixes; one Gauss-Newton step (LM if it moved far), and the marginal covariances
   come from this graph, so they are not inflated by the down-weighting of good fixes.

Initial values: odometry dead reckoning per connected stretch, placed and rotated onto the GPS (interpolated
to the frame times) and the fixes by a robust weighted 2-D Procrustes fit (closed form, so a wrong first
heading cannot trap the solver); stretches without absolute data are chained to their neighbour.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import gtsam
import numpy as np

from backend import factors as fx
from backend import odometry_check
from backend import screen as screening
from backend.graph import FixSpec, GraphBuilder
from backend.integrity import IntegrityReport, assess
from backend.motion_prior import GpsVelocity
from fusion.core.config import BackendConfig
from fusion.core.errors import InputError
from fusion.core.types import AbsoluteFix, Estimate, GpsFix, OdometryDelta, wrap_angle


def check_frames(frame_ids: np.ndarray, frame_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Validated (ids int64 (N,), times float64 (N,)): same length, finite, times strictly increasing."""
    ids = np.asarray(frame_ids)
    t = np.asarray(frame_t, dtype=np.float64)
    if ids.ndim != 1 or t.ndim != 1 or ids.shape != t.shape:
        raise InputError(
            None, f"frame_ids {ids.shape} and frame_t {t.shape} must be 1-D of one length", field="frame_t"
        )
    if ids.size == 0:
        raise InputError(None, "no frames", field="frame_ids")
    if not np.all(np.isfinite(t)):
        raise InputError(
            None, f"frame_t has non-finite entries at {np.flatnonzero(~np.isfinite(t))[:5]}", field="frame_t"
        )
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise InputError(
            None,
            f"frame_t must increase strictly; frame {ids[bad[0] + 1]} at {t[bad[0] + 1]!r} s "
            f"follows {t[bad[0]]!r} s",
            field="frame_t",
        )
    if np.unique(ids).size != ids.size:
        raise InputError(None, "frame_ids are not unique", field="frame_ids")
    return ids.astype(np.int64), t


def split_odometry(
    ids: np.ndarray, odometry: list[OdometryDelta]
) -> tuple[list[OdometryDelta | None], list[OdometryDelta]]:
    """(per frame index i: the odometry from frame i-1 to i or None, the records between other pairs)."""
    index = {int(f): i for i, f in enumerate(ids)}
    chain: list[OdometryDelta | None] = [None] * len(ids)
    extra: list[OdometryDelta] = []
    for o in odometry:
        for name, fid in (("frame_i", o.frame_i), ("frame_j", o.frame_j)):
            if fid not in index:
                raise InputError(
                    None,
                    f"odometry {o.frame_i}->{o.frame_j}: frame {fid} is not among the frames",
                    field=name,
                )
        i, j = index[o.frame_i], index[o.frame_j]
        if j == i + 1 and chain[j] is None:
            chain[j] = o
        else:
            extra.append(o)
    return chain, extra


#: longest time span (s) fitted as one rigid piece by the initialiser
INIT_CHUNK_S = 60.0


def _procrustes(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle and translation minimising sum w |R p + t - q|^2 (2-D, no scale)."""
    wn = w / w.sum()
    pc, qc = wn @ p, wn @ q
    a, b = p - pc, q - qc
    h00 = np.sum(wn * a[:, 0] * b[:, 0]) + np.sum(wn * a[:, 1] * b[:, 1])
    h01 = np.sum(wn * a[:, 0] * b[:, 1]) - np.sum(wn * a[:, 1] * b[:, 0])
    th = math.atan2(h01, h00)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return th, qc - R @ pc


def _gps_anchors(
    t: np.ndarray, gps: list[GpsFix], origin: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """GPS at the frame times (local m): interpolated across gaps <= 3 s, else the fixes within 0.5 s.
    Returns (frame index (K,), xy (K, 2), sigma (K,))."""
    if not gps:
        return np.zeros(0, dtype=int), np.zeros((0, 2)), np.zeros(0)
    gt = np.array([g.t for g in gps])
    order = np.argsort(gt, kind="stable")
    gt = gt[order]
    gz = np.array([[gps[i].x - origin[0], gps[i].y - origin[1]] for i in order])
    gs = np.array([gps[i].sigma_m for i in order])
    k = np.searchsorted(gt, t)
    lo, hi = k - 1, k
    ok_lo, ok_hi = lo >= 0, hi < gt.size
    lo_c, hi_c = np.clip(lo, 0, gt.size - 1), np.clip(hi, 0, gt.size - 1)
    interp = ok_lo & ok_hi & (gt[hi_c] - gt[lo_c] <= 3.0)
    idx, xy, sg = [], [], []
    fi = np.flatnonzero(interp)
    a = (t[fi] - gt[lo_c[fi]]) / np.maximum(gt[hi_c[fi]] - gt[lo_c[fi]], 1e-9)
    idx.append(fi)
    xy.append((1 - a)[:, None] * gz[lo_c[fi]] + a[:, None] * gz[hi_c[fi]])
    sg.append(np.maximum(gs[lo_c[fi]], gs[hi_c[fi]]))
    for ok, j in ((ok_lo, lo_c), (ok_hi, hi_c)):
        near = np.flatnonzero(~interp & ok & (np.abs(gt[j] - t) <= 0.5))
        idx.append(near)
        xy.append(gz[j[near]])
        sg.append(gs[j[near]])
    return np.concatenate(idx), np.concatenate(xy), np.concatenate(sg)


def _rigid(th: float, tr: np.ndarray, xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses (xy (N, 2), yaw (N,)) rotated by ``th`` about the origin, then shifted by ``tr``."""
    c, s = math.cos(th), math.sin(th)
    return np.column_stack(
        [c * xy[:, 0] - s * xy[:, 1] + tr[0], s * xy[:, 0] + c * xy[:, 1] + tr[1]]
    ), yaw + th


def initial_poses(
    ids: np.ndarray,
    t: np.ndarray,
    chain: list[OdometryDelta | None],
    gps: list[GpsFix],
    fixes: list[AbsoluteFix],
    origin: np.ndarray,
    no_odo_sigma_m: float,
) -> list[gtsam.Pose2]:
    """Initial Pose2 per frame (local frame = world - origin): dead reckoning per connected stretch, fitted
    onto the absolute data (module docstring)."""
    n = len(ids)
    a_i, a_xy, a_s = _anchors(ids, t, gps, fixes, origin)
    brk, dr_xy, dr_yaw = _dead_reckoning(chain)
    # chunks fitted separately (at most INIT_CHUNK_S long: over a long stretch the dead reckoning drifts, and
    # one rigid fit leaves LM more iterations); a chunk may continue the previous one's dead reckoning
    chunk_of = np.zeros(n, dtype=int)
    continued = [False]
    c0 = 0
    for i in range(1, n):
        if brk[i] or t[i] - t[c0] > INIT_CHUNK_S:
            continued.append(not brk[i])
            c0 = i
        chunk_of[i] = len(continued) - 1
    n_chunks = len(continued)
    bounds = np.searchsorted(chunk_of, np.arange(n_chunks + 1))
    out_xy = np.full((n, 2), np.nan)
    out_yaw = np.full(n, np.nan)
    order = np.argsort(chunk_of[a_i], kind="stable")
    a_i, a_xy, a_s = a_i[order], a_xy[order], a_s[order]
    a_bounds = np.searchsorted(chunk_of[a_i], np.arange(n_chunks + 1))
    for ci in range(n_chunks):
        sl = slice(a_bounds[ci], a_bounds[ci + 1])
        if sl.start == sl.stop:
            continue
        fit = _fit_chunk(dr_xy[a_i[sl]], a_xy[sl], a_s[sl], continued[ci])
        if fit is not None:
            fs = slice(bounds[ci], bounds[ci + 1])
            out_xy[fs], out_yaw[fs] = _rigid(fit[0], fit[1], dr_xy[fs], dr_yaw[fs])
    placed = _follow_neighbours(out_xy, out_yaw, dr_xy, dr_yaw, bounds, continued)
    out_xy[~placed], out_yaw[~placed] = dr_xy[~placed], dr_yaw[~placed]
    yaw_w = np.asarray(wrap_angle(out_yaw))
    return [gtsam.Pose2(float(x), float(y), float(th)) for (x, y), th in zip(out_xy, yaw_w, strict=True)]


def _anchors(ids: np.ndarray, t: np.ndarray, gps: list[GpsFix], fixes: list[AbsoluteFix], origin: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The absolute anchors at frames, GPS then visual fixes: (frame index, local xy, sigma m)."""
    a_i, a_xy, a_s = _gps_anchors(t, gps, origin)
    index = {int(f): i for i, f in enumerate(ids)}
    f_rows = [
        (
            index[int(f.frame)],
            f.x - origin[0],
            f.y - origin[1],
            math.sqrt(max(float(np.linalg.eigvalsh(f.cov).max()), 1e-6)),
        )
        for f in fixes
        if int(f.frame) in index
    ]
    if f_rows:
        fr = np.array(f_rows)
        a_i = np.concatenate([a_i, fr[:, 0].astype(int)])
        a_xy = np.concatenate([a_xy, fr[:, 1:3]])
        a_s = np.concatenate([a_s, fr[:, 3]])
    return a_i, a_xy, a_s


def _dead_reckoning(chain: list[OdometryDelta | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(break before frame i, dead-reckoned xy (n, 2), yaw (n,)), restarted where odometry is missing
    (vectorised x_i = x_{i-1} (+) odometry_i)."""
    n = len(chain)
    brk = np.array([i == 0 or chain[i] is None for i in range(n)])
    d = np.array([[o.dx, o.dy, o.dyaw] if o is not None else [0.0, 0.0, 0.0] for o in chain]).reshape(n, 3)
    d[brk] = 0.0
    start = np.maximum.accumulate(np.where(brk, np.arange(n), 0))  # first frame of each frame's stretch
    yc = np.cumsum(d[:, 2])
    dr_yaw = yc - yc[start]
    yprev = np.concatenate([[0.0], dr_yaw[:-1]])
    inc = np.column_stack(
        [np.cos(yprev) * d[:, 0] - np.sin(yprev) * d[:, 1], np.sin(yprev) * d[:, 0] + np.cos(yprev) * d[:, 1]]
    )
    pc = np.cumsum(inc, axis=0)
    return brk, pc - pc[start], dr_yaw


def _fit_chunk(P: np.ndarray, Q: np.ndarray, S: np.ndarray, continued: bool) -> tuple[float, np.ndarray] | None:
    """The rotation and translation that put a chunk's dead-reckoned anchors ``P`` onto their absolute
    positions ``Q`` (sigmas ``S``); None for a chunk too short to see a heading that continues the
    previous one's dead reckoning (it follows that chunk)."""
    extent = float(np.ptp(P, axis=0).max()) if len(P) > 1 else 0.0
    w0 = 1.0 / S**2
    if extent > max(3.0, 0.5 * float(np.median(S))):
        w = w0.copy()
        for _ in range(8):  # IRLS with Huber weights (k = 2 sigma) against wrong fixes and bursts
            th, tr = _procrustes(P, Q, w)
            R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
            r = np.linalg.norm(P @ R.T + tr - Q, axis=1) / S
            w = w0 * np.minimum(1.0, 2.0 / np.maximum(r, 1e-9))
        return th, tr
    if continued:  # too short to see a heading: follow the previous chunk's dead reckoning
        return None
    # too short to see a heading: keep 0, place by a robust centre
    return 0.0, np.median(Q - P, axis=0) if len(Q) > 2 else (w0 @ (Q - P)) / w0.sum()


def _follow_neighbours(out_xy: np.ndarray, out_yaw: np.ndarray, dr_xy: np.ndarray, dr_yaw: np.ndarray,
                       bounds: np.ndarray, continued: list[bool]) -> np.ndarray:
    """Chunks without a fit follow their neighbour, continuing its odometry or standing still at a break
    (``out_xy``/``out_yaw`` filled in place); returns the frames placed."""
    n, n_chunks = len(out_yaw), len(continued)
    placed = ~np.isnan(out_yaw)
    for forward in (True, False):
        for ci in range(n_chunks) if forward else range(n_chunks - 1, -1, -1):
            fs = slice(bounds[ci], bounds[ci + 1])
            if placed[fs.start]:
                continue
            if forward and fs.start > 0 and placed[fs.start - 1]:
                ref = fs.start - 1
                at = fs.start - 1 if continued[ci] else fs.start
            elif not forward and fs.stop < n and placed[fs.stop]:
                ref = fs.stop
                at = fs.stop if continued[ci + 1] else fs.stop - 1
            else:
                continue
            th = float(out_yaw[ref] - dr_yaw[at])
            tr = out_xy[ref] - _rigid(th, np.zeros(2), dr_xy[at : at + 1], dr_yaw[at : at + 1])[0][0]
            out_xy[fs], out_yaw[fs] = _rigid(th, tr, dr_xy[fs], dr_yaw[fs])
            placed[fs] = True
    return placed


@dataclass
class SolveReport:
    """What the last solve did: iterations per stage, fixes kept, time (s)."""

    iterations: list[int] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    n_fixes: int = 0
    n_fix_inliers: int = 0
    n_gps_used: int = 0
    n_gps_skipped: int = 0
    time_s: dict[str, float] = field(default_factory=dict)


#: relative error decrease at which an intermediate LM stage stops, and the last one (gtsam's default: 1e-5;
#: at 50k frames 1e-4 saves two iterations, 0.6 s each, for position changes below 1 mm)
STAGE_RELATIVE_TOL = 1e-3
FINAL_RELATIVE_TOL = 1e-4
#: relative cost change of the refit's single Gauss-Newton step beyond which LM continues
REFIT_GN_MAX_CHANGE = 0.05


class BatchSmoother:
    """Offline smoother: ``build(...)`` the graph, then ``optimize()`` -> one Estimate per frame."""

    def __init__(self, cfg: BackendConfig | None = None) -> None:
        #: the configuration as given; ``cfg`` is the one the last build used (its GPS model from the run)
        self.base_cfg = cfg or BackendConfig()
        self.cfg = self.base_cfg
        self.builder: GraphBuilder | None = None
        self.report = SolveReport()
        self.graph: gtsam.NonlinearFactorGraph | None = None
        #: the graph whose marginals are reported (``graph`` with the fixes' correlation counted)
        self.cov_graph: gtsam.NonlinearFactorGraph | None = None
        self.result: gtsam.Values | None = None
        self.fix_outlier_slots: set[int] = set()
        self._gps_sigma = 0.0
        #: what the integrity screen found and left out (backend.screen), None when it is off
        self.screen: screening.Screen | None = None
        #: odometry pairs the fixes contradicted (frame index -> the factor their covariance was scaled by)
        self.odometry_downweighted: dict[int, float] = {}
        #: what the graph was built from after the screen: the chain (per frame index) and the GPS fixes
        self.used_chain: list[OdometryDelta | None] = []
        self.used_gps: list[GpsFix] = []

    def build(
        self,
        frame_ids: np.ndarray,
        frame_t: np.ndarray,
        gps: list[GpsFix],
        fixes: list[AbsoluteFix],
        odometry: list[OdometryDelta],
        origin_xy: np.ndarray | None = None,
    ) -> GraphBuilder:
        """Validate the inputs, compute initial values and record every factor. Returns the builder.
        ``origin_xy``: the local frame's origin (default: the first GPS fix or visual fix, rounded)."""
        t0 = time.perf_counter()
        self.odometry_downweighted = {}
        ids, t = check_frames(frame_ids, frame_t)
        chain, extra = split_odometry(ids, odometry)
        gps_sorted = sorted(gps, key=lambda g: g.t)
        self.screen = None
        self.cfg = self.base_cfg
        self.screen = _screen(self.cfg, ids, t, chain, gps_sorted)
        if self.screen is not None:
            chain, gps_sorted = screening.apply_screen(chain, gps_sorted, self.screen)
            self.cfg = screening.gps_model(self.cfg, self.screen)
        self.used_chain, self.used_gps = chain, gps_sorted
        first = gps_sorted[0].xy if gps_sorted else (fixes[0].xy if fixes else np.zeros(2))
        origin = np.round(np.asarray(first if origin_xy is None else origin_xy, dtype=np.float64))
        poses = initial_poses(ids, t, chain, gps_sorted, fixes, origin, self.cfg.no_odometry_sigma_m)
        b = GraphBuilder(self.cfg, origin)
        vel = GpsVelocity(gps_sorted) if self.cfg.gps_motion_prior else None
        yaw_sigma = math.radians(self.cfg.no_odometry_sigma_yaw_deg)
        for i in range(len(ids)):
            prior = (vel.prior(float(t[i - 1]), float(t[i]), yaw_sigma)
                     if vel is not None and i > 0 and chain[i] is None else None)
            b.add_frame(int(ids[i]), float(t[i]), chain[i], poses[i], motion_prior=prior)
        for o in extra:
            b.add_extra_odometry(o)
        for g in gps_sorted:
            b.add_gps(g)
        for f in fixes:
            b.add_fix(f)
        if self.cfg.accel_sigma_mps2 is not None:
            b.add_accel_priors(self.cfg.accel_sigma_mps2, np.array([f.t for f in fixes]), self.cfg.accel_fix_window_s)
        self.builder = b
        self._gps_sigma = float(np.median([g.sigma_m for g in gps])) if gps else 0.0
        self.report = SolveReport(
            n_fixes=len(fixes), n_gps_used=len(b.gps_slots), n_gps_skipped=b.n_gps_skipped
        )
        self.report.time_s["build"] = time.perf_counter() - t0
        return b

    def initial_values(self) -> gtsam.Values:
        """The initial guess (local frame; keys from backend.factors)."""
        if self.builder is None:
            raise RuntimeError("call build() first")
        return self.builder.initial_values()

    def _lm(self, graph: gtsam.NonlinearFactorGraph, init: gtsam.Values, final: bool = False) -> gtsam.Values:
        p = gtsam.LevenbergMarquardtParams()
        p.setMaxIterations(self.cfg.max_iterations)
        # intermediate stages only have to get close: the next stage starts from them
        p.setRelativeErrorTol(FINAL_RELATIVE_TOL if final else STAGE_RELATIVE_TOL)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, init, p)
        res = opt.optimize()
        self.report.iterations.append(int(opt.iterations()))
        self.report.errors.append(float(graph.error(res)))
        return res

    def _refit(self, graph: gtsam.NonlinearFactorGraph, init: gtsam.Values) -> gtsam.Values:
        """The inlier refit starts next to its optimum and the problem is nearly linear there: one Gauss-Newton
        step (measured within 0.9 mm of the converged LM at 10k frames, one linearisation instead of two);
        LM to convergence when that step changed the cost by more than REFIT_GN_MAX_CHANGE."""
        p = gtsam.GaussNewtonParams()
        p.setMaxIterations(1)
        res = gtsam.GaussNewtonOptimizer(graph, init, p).optimize()
        e0, e1 = graph.error(init), graph.error(res)
        if not (e1 <= e0 and e0 - e1 <= REFIT_GN_MAX_CHANGE * e0):
            return self._lm(graph, res, final=True)
        self.report.iterations.append(1)
        self.report.errors.append(float(e1))
        return res

    def _reweight_odometry(self, values: gtsam.Values) -> gtsam.Values:
        """Odometry the visual fixes contradict, down-weighted (backend.odometry_check); returns the Huber
        stage's solution after it."""
        b = self.builder
        assert b is not None
        return odometry_check.reweight(b, values, lambda v: self._lm(b.graph("huber", self.cfg.gps_kernel), v),
                                       self.odometry_downweighted)

    def _inlier_fraction(self, values: gtsam.Values) -> float:
        b = self.builder
        assert b is not None
        n_in = 0
        for slot in b.fix_slots:
            spec = b.specs[slot]
            assert isinstance(spec, FixSpec)
            n_in += int(spec.mahalanobis(values.atPose2(spec.key)) <= self.cfg.fix_gate_sigma)
        return n_in / max(len(b.fix_slots), 1)

    def _fix_outliers(self, values: gtsam.Values, without: gtsam.Values | None) -> set[int]:
        """The fix slots the refit leaves out: beyond ``fix_gate_sigma`` of ``values``, or (with
        ``fix_support_s``) an inlier with no other inlier near it in time."""
        b, cfg = self.builder, self.cfg
        assert b is not None
        out: set[int] = set()
        for slot in b.fix_slots:
            spec = b.specs[slot]
            assert isinstance(spec, FixSpec)
            if spec.mahalanobis(values.atPose2(spec.key)) > cfg.fix_gate_sigma:
                out.add(slot)
        if cfg.fix_support_s > 0:  # an inlier with no other inlier near it in time is not trusted
            t_in = np.sort([b.specs[s].fix.t for s in b.fix_slots if s not in out])  # type: ignore[union-attr]
            for slot in b.fix_slots:
                if slot in out:
                    continue
                tf = b.specs[slot].fix.t  # type: ignore[union-attr]
                lo = np.searchsorted(t_in, tf - cfg.fix_support_s, side="left")
                hi = np.searchsorted(t_in, tf + cfg.fix_support_s, side="right")
                lone_ok = len(b.fix_slots) < 3 and self._near_without(b.specs[slot], without)  # type: ignore[arg-type]
                if hi - lo < 2 and not lone_ok:
                    out.add(slot)
        return out

    def _world_covariances(self, g: gtsam.NonlinearFactorGraph, g_kernel: str, g_out: set[int],
                           values: gtsam.Values, poses: list[gtsam.Pose2]) -> np.ndarray:
        """(n, 3, 3) marginal covariances of the frames, in the world frame, from the solved graph ``g``
        with the fixes' correlation counted (sets ``cov_graph``)."""
        b, cfg = self.builder, self.cfg
        assert b is not None
        n = b.n_frames
        g_cov = g
        if cfg.fix_error_corr > 0 and b.fix_slots:
            # the solution weighs each fix by its own covariance; the covariance reported counts the
            # fixes' correlation in time (backend.factors.decorrelated_fixes): n fixes a second apart
            # are not n independent measurements
            kept = [s for s in b.fix_slots if s not in g_out]
            scaled = fx.decorrelated_fixes([b.specs[s].fix for s in kept],  # type: ignore[union-attr]
                                           cfg.fix_error_corr, cfg.fix_error_corr_tau_s)
            g_cov = b.graph(g_kernel, cfg.gps_kernel, exclude=g_out, fixes=dict(zip(kept, scaled, strict=True)))
        self.cov_graph = g_cov
        marg = gtsam.Marginals(g_cov, values)
        covs = np.tile(np.eye(3), (n, 1, 1))
        for i in range(n - 1, -1, -1):  # from the end: nearer the Bayes tree's root, half the cost per call
            covs[i] = marg.marginalCovariance(fx.frame_key(i))
        th = np.array([p.theta() for p in poses])
        J = np.zeros((n, 3, 3))
        J[:, 0, 0] = J[:, 1, 1] = np.cos(th)
        J[:, 0, 1], J[:, 1, 0] = -np.sin(th), np.sin(th)
        J[:, 2, 2] = 1.0
        covs = J @ covs @ J.transpose(0, 2, 1)  # body -> world, as backend.factors.world_covariance
        return 0.5 * (covs + covs.transpose(0, 2, 1))

    def _near_without(self, spec: FixSpec, without: gtsam.Values | None) -> bool:
        """Is a fix within 2 sigma (its own and the GPS's) of the solution without any fix?"""
        if without is None or not self._gps_sigma:
            return True
        p = without.atPose2(spec.key)
        r = np.array([p.x() + spec.origin[0] - spec.fix.x, p.y() + spec.origin[1] - spec.fix.y])
        return float(np.linalg.norm(r)) <= 2.0 * math.sqrt(
            self._gps_sigma**2 + np.linalg.eigvalsh(spec.fix.cov).max()
        )

    def optimize(self, initial: gtsam.Values | None = None, covariances: bool = True) -> list[Estimate]:
        """Run the stages (module docstring) from ``initial`` (default: the built initial values).
        Returns one Estimate per frame in frame order, covariance rotated into the world frame
        (identity-scaled placeholder where ``covariances`` is False)."""
        b = self.builder
        if b is None:
            raise RuntimeError("call build() first")
        cfg = self.cfg
        values = initial if initial is not None else b.initial_values()
        tt = time.perf_counter()
        g = b.graph("huber", cfg.gps_kernel)
        g_kernel, g_out = "huber", set()
        values = self._lm(g, values)
        if b.fix_slots:
            # odometry the fixes contradict: with fixes on both sides a wrong pair shows in its own residual
            # in this convex stage (with GPS alone the bias states absorb it; the screen looked for those)
            values = self._reweight_odometry(values)
        without: gtsam.Values | None = None
        if cfg.fix_kernel != "huber" and b.fix_slots and self._inlier_fraction(values) < 0.5:
            # most fixes disagree with the Huber solution: it may have been dragged by a majority of wrong
            # fixes. The redescending kernel, from there and from the solution without fixes; keep the
            # lower robust cost
            g = b.graph(cfg.fix_kernel, cfg.gps_kernel)
            from_huber = self._lm(g, values)
            without = self._lm(b.graph(cfg.fix_kernel, cfg.gps_kernel, exclude=set(b.fix_slots)), values)
            from_without = self._lm(g, without)
            values = from_huber if g.error(from_huber) <= g.error(from_without) else from_without
            g_kernel = cfg.fix_kernel
        n_in = len(b.fix_slots)
        out: set[int] = set()
        if cfg.refit_inliers and b.fix_slots:
            out = self._fix_outliers(values, without)
            n_in = len(b.fix_slots) - len(out)
            g = b.graph("gaussian", cfg.gps_kernel, exclude=out)
            g_kernel, g_out = "gaussian", out
            values = self._refit(g, values)
        self.report.n_fix_inliers = n_in
        self.fix_outlier_slots = out if cfg.refit_inliers and b.fix_slots else set()
        self.report.time_s["optimize"] = time.perf_counter() - tt
        self.graph, self.result = g, values
        tc = time.perf_counter()
        n = b.n_frames
        covs = np.tile(np.eye(3), (n, 1, 1))
        poses = [values.atPose2(fx.frame_key(i)) for i in range(n)]
        if covariances:
            covs = self._world_covariances(g, g_kernel, g_out, values, poses)
        self.report.time_s["covariance"] = time.perf_counter() - tc
        te = time.perf_counter()
        est = [
            Estimate(
                frame=int(fid),
                t=float(t),
                x=p.x() + b.origin[0],
                y=p.y() + b.origin[1],
                yaw=float(wrap_angle(p.theta())),
                cov=c,
            )
            for fid, t, p, c in zip(b.frame_ids, b.frame_t, poses, covs, strict=True)
        ]
        self.report.time_s["estimates"] = time.perf_counter() - te
        return est


    def integrity(self, estimates: list[Estimate], gps: list[GpsFix], fixes: list[AbsoluteFix],
                  odometry: list[OdometryDelta]) -> IntegrityReport:
        """The integrity report (backend.integrity) of ``estimates``, the last :meth:`optimize`'s output, with
        what the screen and the solve left out."""
        b = self.builder
        if b is None:
            raise RuntimeError("call build() and optimize() first")
        down = {int(b.frame_ids[i]): c2 for i, c2 in self.odometry_downweighted.items()}
        return assess(np.array(b.frame_ids), estimates, gps, fixes, odometry, screen=self.screen,
                      downweighted=down, fix_outliers=len(self.fix_outlier_slots))


def smooth(
    frame_ids: np.ndarray,
    frame_t: np.ndarray,
    gps: list[GpsFix],
    fixes: list[AbsoluteFix],
    odometry: list[OdometryDelta],
    cfg: BackendConfig | None = None,
) -> list[Estimate]:
    """Offline smoothing of a whole trajectory (batch LM; see the module docstring).

    ``frame_ids`` (N,) int, ``frame_t`` (N,) s, strictly increasing; GPS and visual fixes in the working CRS
    (m); odometry in the body frame of its first frame. Returns one :class:`Estimate` per frame, in frame
    order, position in the working CRS (m), yaw (rad, CCW from east), covariance 3x3 (x, y, yaw) in the
    world frame. Raises InputError naming the field for inconsistent input."""
    s = BatchSmoother(cfg)
    s.build(frame_ids, frame_t, gps, fixes, odometry)
    return s.optimize()


def integrity_of(frame_ids: np.ndarray, frame_t: np.ndarray, estimates: list[Estimate], gps: list[GpsFix],
                 fixes: list[AbsoluteFix], odometry: list[OdometryDelta], cfg: BackendConfig | None = None
                 ) -> IntegrityReport:
    """The integrity report of a causal estimator's ``estimates``: the screen of backend.screen over the
    measurements it was given, and the GPS's and fixes' residuals against the estimates (not the
    odometry's: a causal track jumps where a measurement corrects it)."""
    cfg = cfg or BackendConfig()
    ids, t = check_frames(frame_ids, frame_t)
    chain, _extra = split_odometry(ids, odometry)
    gps_sorted = sorted(gps, key=lambda g: g.t)
    return assess(ids, estimates, gps_sorted, fixes, odometry, screen=_screen(cfg, ids, t, chain, gps_sorted),
                  relative=False)


def _screen(cfg: BackendConfig, ids: np.ndarray, t: np.ndarray, chain: list[OdometryDelta | None],
            gps_sorted: list[GpsFix]) -> screening.Screen | None:
    """The integrity screen with the configured gate and GPS prior, None when ``backend.integrity`` is off."""
    if not cfg.integrity:
        return None
    return screening.screen(ids, t, chain, gps_sorted, cfg.integrity_alpha, cfg.gps_bias_sigma_m, cfg.gps_bias_tau_s)
