"""Causal estimation, frame by frame: iSAM2 (or gtsam's IncrementalFixedLagSmoother) over the same graph
as the batch smoother (backend.graph), and the driver :func:`filter_online` for both online estimators.

Per frame (:meth:`OnlineSmoother.add_frame`): the frame's node and its odometry (or the weak motion prior)
and every buffered GPS fix up to the frame's time enter in one update; then the buffered visual fixes of
frames already in the graph are gated against the current estimate (Mahalanobis innovation with the
current marginal covariance plus the fix's own, ``online.fix_gate_sigma``) and the accepted ones enter
with a Huber kernel in a second update. A redescending kernel is not used online: from a GPS-level
linearisation point a correct fix can sit 20 sigma away and a Cauchy kernel would ignore it.

Heading bootstrap: the first frame's heading is unknown (a weak prior around 0). Until the dead-reckoned
path is longer than ``BOOTSTRAP_PATH_M`` (or ``BOOTSTRAP_MAX_FRAMES`` frames have passed, or the path is past
``BOOTSTRAP_MIN_PATH_M`` with a heading sigma below ``BOOTSTRAP_HEADING_SIGMA_DEG``), each frame
solves the whole short history with the batch smoother (backend.batch: closed-form initialisation, staged
robust kernels, inlier refit) and restarts iSAM2 from its solution with the fixes it kept, so a wrong
start heading or an early wrong fix cannot trap the incremental solver. Causal: only measurements
already received are used. After a gated fix that enters beyond the Huber threshold, ``EXTRA_ITERATIONS``
more iSAM2 steps let the reweighting converge (no partial jump).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np

from backend import factors as fx
from backend.batch import BatchSmoother, check_frames, split_odometry
from backend.causal import CausalInputs, bootstrap_done
from backend.ekf import EkfFilter
from backend.graph import GraphBuilder
from backend.guard import GpsGuard
from backend.motion_prior import RECENT_GPS, causal_prior
from fusion.core.config import BackendConfig, OnlineConfig
from fusion.core.errors import SkyfixError
from fusion.core.types import AbsoluteFix, Estimate, GpsFix, OdometryDelta, wrap_angle

#: extra iSAM2 updates after a fix that enters far (beyond the Huber threshold) from the estimate
EXTRA_ITERATIONS = 3


class OnlineSmoother(CausalInputs):
    """Incremental smoother for a live system: feed ``add_gps``/``add_fix`` as measurements arrive and
    ``add_frame`` per camera frame; each ``add_frame`` returns the causal estimate of that frame.

    Positions in the working CRS (m); ``origin_xy`` (any point near the trajectory) keeps gtsam's numbers
    small; None takes the first GPS or visual fix seen."""

    def __init__(
        self,
        cfg: BackendConfig | None = None,
        online: OnlineConfig | None = None,
        origin_xy: np.ndarray | tuple[float, float] | None = None,
    ) -> None:
        self.cfg = cfg or BackendConfig()
        self.online = online or OnlineConfig()
        self.origin = None if origin_xy is None else np.round(np.asarray(origin_xy, dtype=np.float64))
        self.builder: GraphBuilder | None = None
        self._pending_gps: list[GpsFix] = []
        self._pending_fixes: list[AbsoluteFix] = []
        self._all_gps: list[GpsFix] = []
        self._all_fixes: list[AbsoluteFix] = []  # accepted fixes (for the bootstrap)
        self._odometry: list[OdometryDelta | None] = []
        self._slot_index: dict[int, int] = {}
        self._path_m = 0.0
        self._bootstrapping = True
        self.n_fixes_rejected = 0
        self.n_odometry_unmatched = 0
        self._solver: Any = None  # gtsam.ISAM2, or gtsam.IncrementalFixedLagSmoother with online.lag_s
        self._new_solver()

    # -- inputs --------------------------------------------------------------------------------------


    def add_frame(self, frame: int, t: float, odometry: OdometryDelta | None) -> Estimate:
        """Add a frame at time ``t`` (s) with the odometry from the previous frame (None: no odometry);
        returns its estimate given everything received so far (world frame, covariance 3x3 x, y, yaw).
        Odometry between other frames than (previous, this) is not used (counted in n_odometry_unmatched)."""
        if self.builder is None:
            self.builder = GraphBuilder(
                self.cfg, self.origin if self.origin is not None else np.zeros(2), causal=True
            )
        b = self.builder
        if odometry is not None and not (
            b.n_frames and odometry.frame_i == b.frame_ids[-1] and odometry.frame_j == int(frame)
        ):
            self.n_odometry_unmatched += (
                1  # not from the previous frame to this one: the motion prior instead
            )
            odometry = None
        guess = None
        prior = None
        if b.n_frames == 0:
            xy = self._first_position(t, frame)
            guess = gtsam.Pose2(float(xy[0]), float(xy[1]), 0.0)
        elif odometry is None and self.cfg.gps_motion_prior:
            now = self._all_gps[-RECENT_GPS:] + [g for g in self._pending_gps if g.t <= t + self.cfg.gps_time_tol_s]
            prior = causal_prior(sorted(now, key=lambda g: g.t), b.frame_t[-1], t,
                                 math.radians(self.cfg.no_odometry_sigma_yaw_deg))
        b.add_frame(frame, t, odometry, guess, motion_prior=prior)
        self._odometry.append(odometry)
        if odometry is not None:
            self._path_m += math.hypot(odometry.dx, odometry.dy)
        keep = []
        for g in sorted(self._pending_gps, key=lambda g: g.t):
            if g.t <= t + self.cfg.gps_time_tol_s:
                if b.add_gps(g):
                    self._all_gps.append(g)
            else:
                keep.append(g)
        self._pending_gps = keep
        if self._bootstrapping:
            self._admit_pending()
            if not self._all_gps and not self._all_fixes:
                # nothing absolute yet: the dead-reckoned guess, as unknown as the first frame's prior (the
                # solve would be an ill-posed system of a 100 m prior against centimetre odometry)
                guess_pose = b.guess[-1]
                s = fx.FIRST_POSITION_SIGMA_M
                return Estimate(frame=int(frame), t=float(t), x=guess_pose.x() + b.origin[0],
                                y=guess_pose.y() + b.origin[1], yaw=float(wrap_angle(guess_pose.theta())),
                                cov=np.diag([s * s, s * s, math.pi**2]))
            self._rebootstrap()
            est = self.estimate_index(b.n_frames - 1)
            if bootstrap_done(self._path_m, b.n_frames, float(np.sqrt(est.cov[2, 2]))):
                self._bootstrapping = False
            return est
        else:
            self._update()
            self.flush_fixes()
        return self.estimate_index(b.n_frames - 1)

    def flush_fixes(self) -> int:
        """Gate and add the buffered visual fixes whose frames are in the graph; returns how many entered."""
        b = self.builder
        if b is None or not self._pending_fixes:
            return 0
        keep, n_in, d_max = [], 0, 0.0
        for f in self._pending_fixes:
            i = b.index_of.get(int(f.frame))
            if i is None:
                keep.append(f)
                continue
            if self._is_lag_expired(i):
                self.n_fixes_rejected += 1
                continue
            est = self.estimate_index(i)
            r = f.xy - est.xy
            S = est.cov[:2, :2] + f.cov
            if float(np.sqrt(r @ np.linalg.solve(S, r))) > self.online.fix_gate_sigma:
                self.n_fixes_rejected += 1
                continue
            b.add_fix(f, kernel="huber")
            self._all_fixes.append(f)
            n_in += 1
            d_max = max(d_max, float(np.sqrt(r @ np.linalg.solve(f.cov, r))))
        self._pending_fixes = keep
        if n_in:
            self._update()
            # iSAM2 takes one Gauss-Newton step per update; a Huber-weighted fix far from the estimate
            # needs a few reweighting steps to be followed fully
            for _ in range(EXTRA_ITERATIONS if d_max > self.cfg.kernel_k else 0):
                self._solver.update()  # type: ignore[union-attr]
        return n_in

    # -- estimates -----------------------------------------------------------------------------------

    def estimate_index(self, i: int) -> Estimate:
        """Current estimate of the i-th frame (time order)."""
        b = self.builder
        assert b is not None and self._solver is not None
        key = fx.frame_key(i)
        pose = self._solver.calculateEstimatePose2(key)
        cov = fx.world_covariance(pose, self._solver.marginalCovariance(key))
        return Estimate(
            frame=b.frame_ids[i],
            t=b.frame_t[i],
            x=pose.x() + b.origin[0],
            y=pose.y() + b.origin[1],
            yaw=float(wrap_angle(pose.theta())),
            cov=cov,
        )

    def estimate(self, frame: int) -> Estimate:
        """Current (smoothed, given all received) estimate of a frame still in the solver."""
        if self.builder is None or int(frame) not in self.builder.index_of:
            raise SkyfixError(f"frame {frame} has not been added")
        i = self.builder.index_of[int(frame)]
        if self._is_lag_expired(i):
            raise SkyfixError(
                f"frame {frame} left the fixed-lag window (online.lag_s = {self.online.lag_s} s)"
            )
        return self.estimate_index(i)

    def relocalize(self, fixes: list[AbsoluteFix]) -> int:
        """Let fixes the gates rejected (their frames already added) into the history and solve it
        again with the batch smoother, as the bootstrap does: its staged robust kernels and inlier refit
        choose between them and the fixes accepted before, and iSAM2 restarts from its solution. For a
        caller that found several rejected fixes agreeing with each other, the sign that the estimate,
        not they, is off. Returns how many of them the batch kept."""
        if self.builder is None:
            return 0
        for f in sorted(fixes, key=lambda f: f.t):
            self.add_fix(f)
        new = self._admit_pending()
        if not new:
            return 0
        self._rebootstrap()
        kept = {id(f) for f in self._all_fixes}
        return sum(1 for f in new if id(f) in kept)

    def resolve(self, drop_between: tuple[float, float] | None = None) -> None:
        """Solve the whole history received so far again with the batch smoother (its integrity screen
        and robust stages) and restart iSAM2 from it: for a caller that finds the estimate contradicted by
        the GPS (backend.guard). ``drop_between`` (t0, t1), s: the odometry pairs that overlap it are left
        out from now on (the caller found the estimate's displacement over it wrong)."""
        if self.builder is not None and self.builder.n_frames:
            if drop_between is not None:
                t = self.builder.frame_t
                for i in range(1, len(self._odometry)):
                    if self._odometry[i] is not None and t[i] > drop_between[0] and t[i - 1] < drop_between[1]:
                        self._odometry[i] = None
            self._admit_pending()
            self._rebootstrap()

    # -- internals -----------------------------------------------------------------------------------

    def _admit_pending(self) -> list[AbsoluteFix]:
        """Move the buffered fixes whose frames are in the graph into the history ungated (the batch
        solve that follows judges them); returns them."""
        b = self.builder
        assert b is not None
        keep: list[AbsoluteFix] = []
        moved: list[AbsoluteFix] = []
        for f in self._pending_fixes:
            (moved if int(f.frame) in b.index_of else keep).append(f)
        self._pending_fixes = keep
        self._all_fixes.extend(moved)
        return moved

    def _first_position(self, t: float, frame: int) -> np.ndarray:
        assert self.builder is not None
        cands = [f.xy for f in self._pending_fixes if f.frame == frame]
        if not cands and self._pending_gps:
            g = min(self._pending_gps, key=lambda g: abs(g.t - t))
            cands = [g.xy]
        return (cands[0] - self.builder.origin) if cands else np.zeros(2)

    def _new_solver(self) -> None:
        p = gtsam.ISAM2Params()
        p.setRelinearizeThreshold(self.online.relinearize_threshold)
        p.relinearizeSkip = 1
        if self.online.lag_s is None:
            self._solver = gtsam.ISAM2(p)
        else:
            self._solver = gtsam.IncrementalFixedLagSmoother(self.online.lag_s, p)
        self._slot_index = {}
        self._stamps: dict[int, float] = {}

    def _is_lag_expired(self, i: int) -> bool:
        if self.online.lag_s is None or self.builder is None:
            return False
        return self.builder.frame_t[i] < self.builder.frame_t[-1] - self.online.lag_s

    def _key_time(self, key: int) -> float:
        b = self.builder
        assert b is not None
        sym = gtsam.Symbol(key)
        if chr(sym.chr()) == "x":
            return b.frame_t[sym.index()]
        return b.frame_t[-1]

    def _update(
        self, slots: list[int] | None = None, replaced: list[int] | None = None, keys: list[int] | None = None
    ) -> None:
        b = self.builder
        assert b is not None and self._solver is not None
        if slots is None:
            slots, replaced, keys = b.pop_changes()
        assert replaced is not None and keys is not None
        pairs = [(s, self._slot_index.pop(s)) for s in replaced if s in self._slot_index]
        if self.online.lag_s is not None and pairs:  # a factor on a marginalised node is gone already
            alive = self._solver.getLinearizationPoint()
            dead = {s for s, _ in pairs if not alive.exists(b.specs[s].key)}  # type: ignore[union-attr]
            pairs = [(s, i) for s, i in pairs if s not in dead]
            replaced = [s for s in replaced if s not in dead]
        remove = [i for _, i in pairs]
        todo = sorted(set(slots) | set(replaced))
        graph = gtsam.NonlinearFactorGraph()
        for s in todo:
            graph.add(b.make_factor(s, "huber", self.cfg.gps_kernel))
        values = gtsam.Values()
        for k in keys:
            values.insert(k, b.values[k])
        if self.online.lag_s is None:
            res = self._solver.update(graph, values, remove)
        else:
            stamps = {k: self._key_time(k) for k in keys}
            for fi in range(
                graph.size()
            ):  # nodes touched by a new factor stay in the window (bias and GPS nodes)
                for k in graph.at(fi).keys():
                    if chr(gtsam.Symbol(k).chr()) != "x":
                        stamps[k] = b.frame_t[-1]
            self._solver.update(graph, values, stamps, remove)
            res = self._solver.getISAM2Result()
        for s, idx in zip(todo, res.getNewFactorsIndices(), strict=True):
            self._slot_index[s] = int(idx)

    def _rebootstrap(self) -> None:
        """Solve the short history so far with the batch smoother (causal: only what was received) and
        restart the incremental solver from its solution, with the fixes it kept as inliers."""
        b = self.builder
        assert b is not None
        b.pop_changes()
        gps = sorted(self._all_gps, key=lambda g: g.t)
        chain = [o for o in self._odometry if o is not None]
        # the receiver's accuracy model, as the pipeline's offline priors (fusion.pipeline): the causal
        # estimate cuts the next frame's aerial window
        bs = BatchSmoother(self.cfg.model_copy(update={"gps_noise_from_run": False}))
        bs.build(np.array(b.frame_ids), np.array(b.frame_t), gps, self._all_fixes, chain, origin_xy=b.origin)
        bs.optimize(covariances=False)
        assert bs.builder is not None and bs.result is not None
        outliers = {id(bs.builder.specs[s].fix) for s in bs.fix_outlier_slots}  # type: ignore[union-attr]
        self._all_fixes = [f for f in self._all_fixes if id(f) not in outliers]
        self.n_fixes_rejected = len(outliers)
        # the history as the batch smoother used it (the integrity screen's choices and GPS model)
        nb = GraphBuilder(bs.cfg, b.origin, causal=True)
        for i in range(b.n_frames):
            odo = bs.used_chain[i] if i else None
            nb.add_frame(b.frame_ids[i], b.frame_t[i], odo, bs.result.atPose2(fx.frame_key(i)),
                         motion_prior=bs.builder.interval[i] if i and odo is None else None)
        for g in bs.used_gps:
            nb.add_gps(g)
        for f in self._all_fixes:
            nb.add_fix(f, kernel="huber")
        for k in nb.values:
            if bs.result.exists(k):
                nb.values[k] = bs.result.atPose2(k)
        self.builder = nb
        self._new_solver()
        self._update()


def _events(
    frame_ids: np.ndarray, frame_t: np.ndarray, gps: list[GpsFix], fixes: list[AbsoluteFix]
) -> tuple[list[GpsFix], dict[int, list[AbsoluteFix]]]:
    by_frame: dict[int, list[AbsoluteFix]] = {}
    for f in fixes:
        by_frame.setdefault(int(f.frame), []).append(f)
    return sorted(gps, key=lambda g: g.t), by_frame


def filter_online(
    frame_ids: np.ndarray,
    frame_t: np.ndarray,
    gps: list[GpsFix],
    fixes: list[AbsoluteFix],
    odometry: list[OdometryDelta],
    cfg: BackendConfig | None = None,
    estimator: str = "isam2",
    online: OnlineConfig | None = None,
) -> tuple[list[Estimate], np.ndarray]:
    """Causal estimation: frames in time order; each frame's estimate uses only the GPS fixes with
    time <= the frame's time, the visual fixes of that frame and earlier ones, and the odometry up to it.

    ``estimator``: ``isam2`` (:class:`OnlineSmoother`) or ``ekf`` (:class:`backend.ekf.EkfFilter`).
    Returns (one Estimate per frame in frame order, world frame; latency_s (N,) of each frame's update:
    the wall time of feeding its measurements and reading its estimate)."""
    ids, t = check_frames(frame_ids, frame_t)
    chain, _extra = split_odometry(
        ids, odometry
    )  # odometry between non-consecutive frames is not used online
    # the local frame's origin (a numerical shift only; the estimates do not depend on it): the first
    # absolute measurement in time, so that a first frame before any of them is still near the origin
    first: list[tuple[float, float, float]] = []
    if gps:
        g0 = min(gps, key=lambda g: g.t)
        first = [(g0.t, g0.x, g0.y)]
    if fixes:
        f0 = min(fixes, key=lambda f: f.t)
        first = sorted(first + [(f0.t, f0.x, f0.y)])
    origin = np.array(first[0][1:]) if first else None
    factories: dict[str, Callable[[], OnlineSmoother | EkfFilter]] = {
        "isam2": lambda: OnlineSmoother(cfg, online, origin),
        "ekf": lambda: EkfFilter(cfg, online, origin),
    }
    if estimator not in factories:
        raise SkyfixError(f"unknown online estimator {estimator!r}; supported: {', '.join(factories)}")
    est_obj = GpsGuard(factories[estimator](), cfg or BackendConfig())
    gps_sorted, fixes_by_frame = _events(ids, t, gps, fixes)
    out: list[Estimate] = []
    lat = np.zeros(len(ids))
    gi = 0
    for i in range(len(ids)):
        t_start = time.perf_counter()
        while gi < len(gps_sorted) and gps_sorted[gi].t <= t[i]:
            est_obj.add_gps(gps_sorted[gi])
            gi += 1
        for f in fixes_by_frame.get(int(ids[i]), []):
            est_obj.add_fix(f)
        out.append(est_obj.add_frame(int(ids[i]), float(t[i]), chain[i]))
        lat[i] = time.perf_counter() - t_start
    return out, lat
