"""The factor graph of a trajectory, built frame by frame in time order (batch and online share it).

The graph has a Pose2 per frame. Between consecutive frames: the odometry (a BetweenFactorPose2 with
its covariance) or, where there is none, a weak zero-motion prior (``backend.no_odometry_sigma_m``,
``no_odometry_sigma_yaw_deg``) so the graph stays connected. The first frame gets a weak heading prior
(``heading_prior_sigma_deg``): heading is unobservable without motion.

GPS fixes are not at frame times, and are not moved to them. A fix within ``gps_time_tol_s`` of a frame
acts on that frame. Any other fix between frames i and i+1 (at the fraction alpha of the interval) gets
its own Pose2 node G at its time, hung off the *nearer* of the two frames by the part of the interval's
motion that leads to it: with xi = Log(odometry i->i+1), X_i^-1 G = Exp(alpha xi) (or, from frame i+1,
X_{i+1}^-1 G = Exp(-(1 - alpha) xi)), with alpha (or 1 - alpha) times the interval's covariance. The
rotation of that offset into the world is then exact at every iteration (no heading frozen in), and
the extra uncertainty of the interpolation is carried by the node. The node hangs off one frame only,
so the interval's odometry is not counted twice; the small correlation between the sub-motion and the
full motion is ignored (it is cm-level against a metre-level GPS noise). Fixes before the first or
after the last frame are not used (online they wait for the next frame).

With ``gps_bias`` the GPS measurement is z = t + bias + white noise, with one bias node per
``gps_bias_step_s`` block and the exact Gauss-Markov prior between blocks (backend.factors).

Visual fixes are position priors (PoseTranslationPrior2D) on their frame with their 2x2 covariance
and a robust kernel chosen when the graph is made (the batch solver changes kernels between stages).

The builder records factor *specifications* in slots; :meth:`GraphBuilder.graph` makes gtsam factors
from them. An incremental consumer reads :meth:`GraphBuilder.pop_changes` for new and replaced slots
(a bias node's prior changes when the next block is linked to it).
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import gtsam
import numpy as np

from backend import factors as fx
from fusion.core.config import BackendConfig
from fusion.core.errors import InputError
from fusion.core.types import AbsoluteFix, GpsFix, OdometryDelta


@dataclass
class BetweenSpec:
    key_i: int
    key_j: int
    rel: gtsam.Pose2
    cov: np.ndarray

    def make(self, fix_kernel: str, gps_kernel: str, k: float) -> gtsam.NonlinearFactor:
        return fx.between_factor(self.key_i, self.key_j, self.rel, self.cov)

    def chi2(self, values: gtsam.Values) -> float:
        """Squared Mahalanobis residual (3 dof) of this factor at ``values``."""
        e = gtsam.Pose2.Logmap(self.rel.between(values.atPose2(self.key_i).between(values.atPose2(self.key_j))))
        return float(e @ np.linalg.solve(self.cov, e))


@dataclass
class HeadingPriorSpec:
    key: int
    guess: gtsam.Pose2
    sigma_rad: float

    def make(self, fix_kernel: str, gps_kernel: str, k: float) -> gtsam.NonlinearFactor:
        return fx.heading_prior_factor(self.key, self.guess, self.sigma_rad)


@dataclass
class BiasPriorSpec:
    key: int
    anchor: np.ndarray
    sigma_m: float

    def make(self, fix_kernel: str, gps_kernel: str, k: float) -> gtsam.NonlinearFactor:
        return fx.bias_prior_factor(self.key, self.anchor, self.sigma_m)


@dataclass
class BiasLinkSpec:
    key_a: int
    key_b: int
    anchor_a: np.ndarray
    anchor_b: np.ndarray
    sigma_m: float

    def make(self, fix_kernel: str, gps_kernel: str, k: float) -> gtsam.NonlinearFactor:
        return fx.bias_link_factor(self.key_a, self.key_b, self.anchor_a, self.anchor_b, self.sigma_m)


@dataclass
class GpsSpec:
    key: int
    z_local: np.ndarray
    sigma_m: float
    t: float
    bias_key: int | None = None
    anchor: np.ndarray | None = None
    yaw_hint_rad: float = 0.0

    def make(self, fix_kernel: str, gps_kernel: str, k: float) -> gtsam.NonlinearFactor:
        if self.bias_key is None:
            return fx.gps_position_factor(self.key, self.z_local, self.sigma_m, gps_kernel, k)
        assert self.anchor is not None
        return fx.gps_biased_factor(
            self.bias_key, self.key, self.z_local, self.anchor, self.yaw_hint_rad, self.sigma_m, gps_kernel, k
        )


@dataclass
class FixSpec:
    key: int
    fix: AbsoluteFix
    origin: np.ndarray
    kernel: str | None = None  # None: the kernel asked for when the graph is made

    def make(self, fix_kernel: str, gps_kernel: str, k: float) -> gtsam.NonlinearFactor:
        return fx.fix_factor(self.key, self.fix, self.origin, self.kernel or fix_kernel, k)

    def mahalanobis(self, pose: gtsam.Pose2) -> float:
        """Residual of the fix against a pose (local frame), in sigmas of the fix's covariance."""
        r = np.array([pose.x() + self.origin[0] - self.fix.x, pose.y() + self.origin[1] - self.fix.y])
        return float(np.sqrt(r @ np.linalg.solve(self.fix.cov, r)))


@dataclass
class AccelSpec:
    """Three consecutive frames: their change of velocity, ``v(1->2) - v(0->1)`` (m/s), is zero with
    ``sigma_mps`` (a vehicle's acceleration times the interval), Huber-robust so that a real hard
    braking is only down-weighted."""

    keys: tuple[int, int, int]
    dt: tuple[float, float]
    sigma_mps: float

    def make(self, fix_kernel: str, gps_kernel: str, k: float) -> gtsam.NonlinearFactor:
        return fx.acceleration_factor(self.keys, self.dt, self.sigma_mps, k)


Spec = BetweenSpec | HeadingPriorSpec | BiasPriorSpec | BiasLinkSpec | GpsSpec | FixSpec | AccelSpec


def gps_white_sigma(cfg: BackendConfig, fix: GpsFix) -> float:
    """The white-noise sigma (m, per axis) of a GPS fix in this model (see BackendConfig): the fix's own
    sigma without a bias state; with one, ``gps_white_sigma_m`` or what the bias leaves of the fix's sigma."""
    if not cfg.gps_bias:
        return fix.sigma_m
    if cfg.gps_white_sigma_m is not None:
        return cfg.gps_white_sigma_m
    return max(math.sqrt(max(fix.sigma_m**2 - cfg.gps_bias_sigma_m**2, 0.0)), 0.3 * fix.sigma_m)


@dataclass
class _Block:
    index: int
    key: int
    anchor: np.ndarray
    t_first: float
    prior_slot: int
    phi_left: float | None = None
    phi_right: float | None = None


class GraphBuilder:
    """Factor specifications and initial guesses of a trajectory, in a local frame ``world - origin_xy``.

    Frames must be added in time order; GPS fixes in time order, each after the frame at or after its
    time; visual fixes after their frame. ``causal`` (online use): a GPS node in an interval without
    odometry hangs off the later frame instead of the nearer one."""

    def __init__(
        self,
        cfg: BackendConfig,
        origin_xy: np.ndarray | tuple[float, float] = (0.0, 0.0),
        causal: bool = False,
    ) -> None:
        self.cfg = cfg
        self.causal = causal
        self.origin = np.asarray(origin_xy, dtype=np.float64).reshape(2)
        self.frame_ids: list[int] = []
        self.frame_t: list[float] = []
        self.index_of: dict[int, int] = {}
        self.guess: list[gtsam.Pose2] = []
        self.interval: list[tuple[gtsam.Pose2, np.ndarray] | None] = []
        self.has_odometry: list[bool] = []
        #: frame index i -> slot of the odometry factor from frame i-1 (where there is odometry)
        self.odometry_slots: dict[int, int] = {}
        self.specs: list[Spec] = []
        self.values: dict[int, gtsam.Pose2] = {}
        self.fix_slots: list[int] = []
        self.gps_slots: list[int] = []
        self.n_gps_skipped = 0
        self._n_gps_nodes = 0
        self._blocks: dict[int, _Block] = {}
        self._last_block: _Block | None = None
        self._new_slots: list[int] = []
        self._replaced: list[int] = []
        self._new_keys: list[int] = []
        self._factor_cache: dict[int, tuple[str, Spec, gtsam.NonlinearFactor]] = {}

    # -- bookkeeping ---------------------------------------------------------------------------------

    def _add_spec(self, spec: Spec) -> int:
        self.specs.append(spec)
        self._new_slots.append(len(self.specs) - 1)
        return len(self.specs) - 1

    def _add_value(self, key: int, pose: gtsam.Pose2) -> None:
        self.values[key] = pose
        self._new_keys.append(key)

    def pop_changes(self) -> tuple[list[int], list[int], list[int]]:
        """(new slots, replaced slots, new keys) since the last call."""
        out = (self._new_slots, self._replaced, self._new_keys)
        self._new_slots, self._replaced, self._new_keys = [], [], []
        return out

    def local(self, x: float, y: float) -> np.ndarray:
        return np.array([x - self.origin[0], y - self.origin[1]])

    @property
    def n_frames(self) -> int:
        return len(self.frame_ids)

    # -- frames --------------------------------------------------------------------------------------

    def add_frame(
        self, frame_id: int, t: float, odometry: OdometryDelta | None, guess: gtsam.Pose2 | None = None,
        motion_prior: tuple[gtsam.Pose2, np.ndarray] | None = None,
    ) -> int:
        """Append a frame (time ``t`` s) with the odometry from the previous frame. Without odometry, the
        pair is tied by ``motion_prior`` (a step and its 3x3 covariance: the GPS's velocity,
        backend.motion_prior) or else the weak zero-motion prior. ``guess``: initial pose in the local
        frame; None predicts it from the previous frame. Returns its index."""
        frame_id = int(frame_id)
        if frame_id in self.index_of:
            raise InputError(None, f"frame {frame_id} appears twice", field="frame")
        if not math.isfinite(t):
            raise InputError(None, f"frame {frame_id}: time is not finite ({t})", field="t")
        if self.frame_t and t <= self.frame_t[-1]:
            raise InputError(
                None,
                f"frame {frame_id}: time {t!r} s does not increase (previous frame "
                f"{self.frame_ids[-1]} at {self.frame_t[-1]!r} s)",
                field="t",
            )
        i = len(self.frame_ids)
        rel_cov: tuple[gtsam.Pose2, np.ndarray] | None = None
        if i > 0:
            if odometry is not None:
                if odometry.frame_i != self.frame_ids[-1] or odometry.frame_j != frame_id:
                    raise InputError(
                        None,
                        f"odometry {odometry.frame_i}->{odometry.frame_j} given for the frame "
                        f"pair {self.frame_ids[-1]}->{frame_id}",
                        field="frame_i",
                    )
                rel_cov = (fx.odometry_pose(odometry), np.asarray(odometry.cov, dtype=np.float64))
            elif motion_prior is not None:
                rel_cov = (motion_prior[0], np.asarray(motion_prior[1], dtype=np.float64))
            else:
                rel_cov = (
                    gtsam.Pose2(),
                    fx.motion_prior_cov(
                        self.cfg.no_odometry_sigma_m, math.radians(self.cfg.no_odometry_sigma_yaw_deg)
                    ),
                )
            if guess is None:
                guess = self.guess[-1].compose(rel_cov[0])
        elif guess is None:
            guess = gtsam.Pose2()
        self.frame_ids.append(frame_id)
        self.frame_t.append(float(t))
        self.index_of[frame_id] = i
        self.guess.append(guess)
        self.interval.append(rel_cov)
        self.has_odometry.append(odometry is not None)
        key = fx.frame_key(i)
        self._add_value(key, guess)
        if i == 0:
            self._add_spec(HeadingPriorSpec(key, guess, math.radians(self.cfg.heading_prior_sigma_deg)))
        else:
            assert rel_cov is not None
            slot = self._add_spec(BetweenSpec(fx.frame_key(i - 1), key, rel_cov[0], rel_cov[1]))
            if odometry is not None:
                self.odometry_slots[i] = slot
        return i

    def add_accel_priors(self, sigma_mps2: float, fix_t: np.ndarray, window_s: float) -> int:
        """An :class:`AccelSpec` on every three consecutive frames that lie between two visual fixes at
        most ``window_s`` apart (``fix_t``: the fixes' times, s). There the fixes contradict a wrong pair,
        and the prior spreads the misfit over the pairs; where only the GPS holds the track it would carry
        a wrong pair's speed on instead. Returns how many were added."""
        ft = np.sort(np.asarray(fix_t, dtype=np.float64))
        if len(ft) < 2 or self.n_frames < 3:
            return 0
        t = np.asarray(self.frame_t)
        lo = ft[np.clip(np.searchsorted(ft, t, side="right") - 1, 0, len(ft) - 1)]  # the last fix at or before
        hi = ft[np.clip(np.searchsorted(ft, t, side="left"), 0, len(ft) - 1)]  # the first at or after
        ok = (lo <= t) & (hi >= t) & (hi - lo <= window_s)
        n = 0
        for i in range(2, self.n_frames):
            if ok[i - 2] and ok[i - 1] and ok[i]:
                dt = (t[i - 1] - t[i - 2], t[i] - t[i - 1])
                self._add_spec(AccelSpec((fx.frame_key(i - 2), fx.frame_key(i - 1), fx.frame_key(i)), dt,
                                         sigma_mps2 * 0.5 * (dt[0] + dt[1])))
                n += 1
        return n

    def add_extra_odometry(self, odometry: OdometryDelta) -> int:
        """An odometry record between non-consecutive frames (both already added): an extra between factor."""
        for name, fid in (("frame_i", odometry.frame_i), ("frame_j", odometry.frame_j)):
            if fid not in self.index_of:
                raise InputError(
                    None,
                    f"odometry {odometry.frame_i}->{odometry.frame_j}: frame {fid} is not among the frames",
                    field=name,
                )
        i, j = self.index_of[odometry.frame_i], self.index_of[odometry.frame_j]
        if j <= i:
            raise InputError(
                None, f"odometry {odometry.frame_i}->{odometry.frame_j} goes back in time", field="frame_j"
            )
        return self._add_spec(
            BetweenSpec(
                fx.frame_key(i),
                fx.frame_key(j),
                fx.odometry_pose(odometry),
                np.asarray(odometry.cov, dtype=np.float64),
            )
        )

    # -- GPS -----------------------------------------------------------------------------------------

    def add_gps(self, fix: GpsFix) -> bool:
        """Add a GPS fix (working CRS). False (and not used) when it lies outside the frames' time span by more
        than one frame interval (batch) or at all (causal)."""
        if not self.frame_t:
            self.n_gps_skipped += 1
            return False
        t = fix.t
        tol = self.cfg.gps_time_tol_s
        k = bisect.bisect_left(self.frame_t, t)
        near = [i for i in (k - 1, k) if 0 <= i < len(self.frame_t) and abs(self.frame_t[i] - t) <= tol]
        z = self.local(fix.x, fix.y)
        if near:
            key = fx.frame_key(near[0])
            node_guess = self.guess[near[0]]
        elif 0 < k < len(self.frame_t):
            i_l, i_r = k - 1, k
            alpha = (t - self.frame_t[i_l]) / (self.frame_t[i_r] - self.frame_t[i_l])
            rel_cov = self.interval[i_r]
            assert rel_cov is not None
            # causal use without odometry: the later frame, whose filtered estimate it then informs directly
            # (through the earlier one it would only pass the weak zero-motion prior)
            later = self.causal and not self.has_odometry[i_r]
            if alpha <= 0.5 and not later:
                key, node_guess = self._gps_node(i_l, alpha, rel_cov)
            else:
                key, node_guess = self._gps_node(i_r, -(1.0 - alpha), rel_cov)
        elif not self.causal and len(self.frame_t) > 1 and (k == 0 or k == len(self.frame_t)):
            # just before the first frame or after the last: tied to it by its interval's motion, extrapolated
            # (at most one interval out); the first frame would otherwise wait a GPS period for a fix
            i_e, i_n = (0, 1) if k == 0 else (k - 1, k - 2)
            alpha = (t - self.frame_t[i_e]) / abs(self.frame_t[i_n] - self.frame_t[i_e])
            if abs(alpha) > 1.0:
                self.n_gps_skipped += 1
                return False
            rel_cov = self.interval[max(i_e, i_n)]
            assert rel_cov is not None
            key, node_guess = self._gps_node(i_e, alpha, rel_cov)
        else:
            self.n_gps_skipped += 1
            return False
        spec = GpsSpec(key=key, z_local=z, sigma_m=gps_white_sigma(self.cfg, fix), t=t)
        if self.cfg.gps_bias:
            block = self._block_for(t, z)
            spec.bias_key, spec.anchor, spec.yaw_hint_rad = block.key, block.anchor, node_guess.theta()
        self.gps_slots.append(self._add_spec(spec))
        return True

    def _gps_node(self, base: int, alpha: float, rel_cov: tuple[gtsam.Pose2, np.ndarray]) -> tuple[int, gtsam.Pose2]:
        """A node for a GPS fix between frames: frame ``base`` moved by the share ``alpha`` (signed) of the
        interval's motion ``rel_cov``, tied to it with that share of its covariance; (its key, its guess)."""
        sub = gtsam.Pose2.Expmap(alpha * gtsam.Pose2.Logmap(rel_cov[0]))
        key = fx.gps_key(self._n_gps_nodes)
        self._n_gps_nodes += 1
        node_guess = self.guess[base].compose(sub)
        self._add_value(key, node_guess)
        self._add_spec(BetweenSpec(fx.frame_key(base), key, sub, abs(alpha) * rel_cov[1] + fx.POSE2_COV_FLOOR))
        return key, node_guess

    def _block_for(self, t: float, z_local: np.ndarray) -> _Block:
        b = max(int(math.floor((t - self.frame_t[0]) / self.cfg.gps_bias_step_s)), 0)  # 0: just before frame 0
        if b in self._blocks:
            return self._blocks[b]
        last = self._last_block
        if last is not None and b < last.index:  # out of time order: use the nearest earlier block
            earlier = [blk for idx, blk in self._blocks.items() if idx <= b]
            return (
                max(earlier, key=lambda blk: blk.index)
                if earlier
                else min(self._blocks.values(), key=lambda blk: blk.index)
            )
        s = self.cfg.gps_bias_sigma_m
        key = fx.bias_key(b)
        anchor = np.array(z_local, dtype=np.float64)
        self._add_value(key, gtsam.Pose2(float(anchor[0]), float(anchor[1]), 0.0))
        blk = _Block(index=b, key=key, anchor=anchor, t_first=t, prior_slot=-1)
        if last is not None:
            phi = fx.gauss_markov_phi(t - last.t_first, self.cfg.gps_bias_tau_s)
            self._add_spec(
                BiasLinkSpec(last.key, key, last.anchor, anchor, fx.gauss_markov_link_sigma(s, phi))
            )
            last.phi_right = phi
            blk.phi_left = phi
            p_last = fx.gauss_markov_node_precision(s, last.phi_left, last.phi_right)
            self.specs[last.prior_slot] = BiasPriorSpec(last.key, last.anchor, 1.0 / math.sqrt(p_last))
            self._replaced.append(last.prior_slot)
        p = fx.gauss_markov_node_precision(s, blk.phi_left, None)
        blk.prior_slot = self._add_spec(BiasPriorSpec(key, anchor, 1.0 / math.sqrt(p)))
        self._blocks[b] = blk
        self._last_block = blk
        return blk

    # -- visual fixes --------------------------------------------------------------------------------

    def add_fix(self, fix: AbsoluteFix, kernel: str | None = None) -> int:
        """Add a visual fix on its frame (which must exist).
        ``kernel`` None: chosen when the graph is made."""
        i = self.index_of.get(int(fix.frame))
        if i is None:
            raise InputError(
                None, f"visual fix for frame {fix.frame}, which is not among the frames", field="frame"
            )
        slot = self._add_spec(FixSpec(fx.frame_key(i), fix, self.origin, kernel))
        self.fix_slots.append(slot)
        return slot

    # -- output --------------------------------------------------------------------------------------

    def make_factor(self, slot: int, fix_kernel: str, gps_kernel: str) -> gtsam.NonlinearFactor:
        return self.specs[slot].make(fix_kernel, gps_kernel, self.cfg.kernel_k)

    def graph(
        self, fix_kernel: str, gps_kernel: str, exclude: set[int] | None = None,
        fixes: dict[int, AbsoluteFix] | None = None,
    ) -> gtsam.NonlinearFactorGraph:
        """All factors, visual fixes with ``fix_kernel`` and GPS with ``gps_kernel``;
        slots in ``exclude`` left out; ``fixes`` (slot -> fix) replaces the fix of those slots."""
        g = gtsam.NonlinearFactorGraph()
        k = self.cfg.kernel_k
        ex = exclude or set()
        for slot, spec in enumerate(self.specs):
            if slot in ex:
                continue
            if isinstance(spec, FixSpec):
                if fixes is not None and slot in fixes:
                    spec = FixSpec(spec.key, fixes[slot], spec.origin, spec.kernel)
                g.add(spec.make(fix_kernel, gps_kernel, k))
                continue
            cached = self._factor_cache.get(slot)  # the other factors do not change between stages
            if cached is None or cached[0] != gps_kernel or cached[1] is not spec:
                cached = (gps_kernel, spec, spec.make(fix_kernel, gps_kernel, k))
                self._factor_cache[slot] = cached
            g.add(cached[2])
        return g

    def initial_values(self) -> gtsam.Values:
        v = gtsam.Values()
        for key, pose in self.values.items():
            v.insert(key, pose)
        return v
