"""Trajectory evaluation: association, Umeyama alignment, ATE, RPE and recall (a pure library).

Positions are metres in the working CRS (x east, y north, z up); rotations radians. Every figure
carries its unit in ``to_json()`` and every trajectory error names the alignment used and the
number of associated poses (as evo's metric titles do). The definitions follow evo 1.38 so that
its figures can serve as a test oracle:

- association: for each pose of the trajectory with fewer poses, the nearest timestamp of the
  other within ``max_dt_s`` (ties go to the earlier); KITTI files (``t_is_index``) pair by index;
- alignment (Umeyama 1991) maps the estimate onto the reference, ``p' = s R p + t``; ``se2`` is a
  rotation about the ground plane's normal and a translation in it, fitted on that plane only;
- ground plane (``dims=2``): x-y for ENU / map / body-frame poses, x-z for camera-frame poses such as
  KITTI's (:mod:`fusion.evaluate_plane`; ``skyfix evaluate`` tells them apart with
  :mod:`fusion.io.pose_frame`); the library's default stays x-y;
- ATE: ``|p_ref - p'_est|`` per pose, on the ground plane (``dims=2``, after a 3-D alignment, like
  evo's ``project_to_plane`` which it applies after aligning) or over xyz;
- RPE: for pose pairs (i, j) chosen on the estimate (evo's default; or on the reference) every
  ``delta`` frames, or every ``delta`` metres of its path, consecutive non-overlapping pairs, ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``;
  its translation norm (m) and rotation angle (rad); with ``dims=2`` on poses projected onto the
  ground plane after the alignment (evo's order). Where either trajectory has no orientation
  the translation part is the difference of the world-frame displacements (``mode='displacement'``).

Where a figure would differ from evo's defaults (``skyfix evaluate``'s 0.05 s association against
evo's 0.01 s; evo's x-z projection of headings in the RPE) the result says so beside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from fusion import evaluate_plane as ep
from fusion.core.errors import InputError, SkyfixError
from fusion.core.pose_frame import GROUND_PLANE, FrameDecision
from fusion.io.trajectory import Trajectory, read_trajectory

AlignKind = Literal["none", "se2", "se3", "sim3"]
ALIGN_KINDS = ("none", "se2", "se3", "sim3")
_MIN_POSES = {"none": 1, "se2": 2, "se3": 3, "sim3": 3}


def _q(value: float, unit: str) -> dict[str, object]:
    """A figure with its unit; NaN (undefined, e.g. no poses) becomes null so the JSON stays valid."""
    v = float(value)
    return {"value": None if math.isnan(v) else v, "unit": unit}


# ---------------------------------------------------------------------------------------------
# association
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Association:
    """Index pairs: ``est_idx[k]`` of the estimate goes with ``ref_idx[k]`` of the reference; ``dt_s``
    = t_est - t_ref (zeros when by index). ``by_index`` when paired by position in the file;
    ``interpolated`` when the reference was interpolated at the estimate's times (then ``ref_idx``
    is the reference sample just before, and ``dt_s`` the time since it)."""

    est_idx: np.ndarray
    ref_idx: np.ndarray
    dt_s: np.ndarray
    by_index: bool = False
    interpolated: bool = False

    @property
    def method(self) -> str:
        return "index" if self.by_index else ("interpolated" if self.interpolated else "time")

    def __len__(self) -> int:
        return len(self.est_idx)


def _nearest(short_t: np.ndarray, long_t: np.ndarray, max_dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``short_t``, the index of the nearest ``long_t`` (sorted) within max_dt; ties -> earlier."""
    j = np.searchsorted(long_t, short_t, side="right")
    j_hi = np.clip(j, 0, len(long_t) - 1)
    j_lo = np.clip(j - 1, 0, len(long_t) - 1)
    d_hi = np.where(j < len(long_t), long_t[j_hi] - short_t, np.inf)
    d_lo = np.where(j > 0, short_t - long_t[j_lo], np.inf)
    best = np.where(d_hi < d_lo, j_hi, j_lo)
    dmin = np.minimum(d_hi, d_lo)
    keep = dmin <= max_dt_s
    return np.nonzero(keep)[0], best[keep]


def associate(est: Trajectory, ref: Trajectory, max_dt_s: float = 0.01) -> Association:
    """Pair poses of ``est`` and ``ref`` by nearest timestamp within ``max_dt_s`` seconds, iterating the
    trajectory with fewer poses (evo's rule), or by index when either comes from a KITTI file
    (``t_is_index``: the first min(N, M) poses). Raises SkyfixError when nothing associates."""
    if len(est) == 0 or len(ref) == 0:
        raise SkyfixError(f"cannot associate: {'the estimate' if len(est) == 0 else 'the reference'} is empty")
    if est.t_is_index or ref.t_is_index:
        n = min(len(est), len(ref))
        idx = np.arange(n)
        return Association(idx, idx.copy(), np.zeros(n), True)
    if not max_dt_s >= 0:
        raise SkyfixError(f"max_dt_s must be >= 0 seconds, got {max_dt_s}")
    for name, tr in (("estimate", est), ("reference", ref)):
        if np.any(np.diff(tr.t) < 0):
            raise SkyfixError(f"the {name}'s timestamps are not sorted ({tr.source})")
    if len(ref) >= len(est):
        ei, ri = _nearest(est.t, ref.t, max_dt_s)
    else:
        ri, ei = _nearest(ref.t, est.t, max_dt_s)
        order = np.argsort(ei, kind="stable")
        ei, ri = ei[order], ri[order]
    if len(ei) == 0:
        raise SkyfixError(
            f"no poses associate within {max_dt_s} s: the estimate spans [{est.t[0]:.3f}, {est.t[-1]:.3f}] s and "
            f"the reference [{ref.t[0]:.3f}, {ref.t[-1]:.3f}] s; same clock? (raise --max-dt if the rates differ)")
    return Association(ei, ri, est.t[ei] - ref.t[ri], False)


def associate_interpolated(est: Trajectory, ref: Trajectory,
                           max_gap_s: float = 1.0) -> tuple[Association, Trajectory]:
    """Pair every estimate pose inside the reference's time span with the reference interpolated at its
    time: positions linearly, orientations by slerp, where the two reference samples around it are at
    most ``max_gap_s`` apart (a reference at exactly that time is used as is). Returns the association
    and the interpolated reference (one pose per associated estimate pose)."""
    if len(est) == 0 or len(ref) < 2:
        raise SkyfixError("interpolating the reference needs an estimate and at least 2 reference poses")
    if est.t_is_index or ref.t_is_index:
        raise SkyfixError("a trajectory without timestamps (KITTI) cannot be interpolated; pair by index instead")
    tr = ref.t
    j = np.searchsorted(tr, est.t, side="right")  # tr[j-1] <= t < tr[j]
    inside = (est.t >= tr[0]) & (est.t <= tr[-1])
    lo = np.clip(j - 1, 0, len(tr) - 2)
    hi = lo + 1
    exact_hi = est.t == tr[-1]
    gap = tr[hi] - tr[lo]
    ok = inside & ((gap <= max_gap_s) | (est.t == tr[lo]) | exact_hi)
    ei = np.nonzero(ok)[0]
    if len(ei) == 0:
        raise SkyfixError(
            f"no estimate pose lies inside the reference's span [{tr[0]:.3f}, {tr[-1]:.3f}] s with reference "
            f"samples at most {max_gap_s} s apart; the estimate spans [{est.t[0]:.3f}, {est.t[-1]:.3f}] s")
    lo, hi = lo[ei], hi[ei]
    w = (est.t[ei] - tr[lo]) / (tr[hi] - tr[lo])
    xyz = ref.xyz[lo] + w[:, None] * (ref.xyz[hi] - ref.xyz[lo])
    q = None if ref.quat_wxyz is None else ep.slerp_wxyz(ref.quat_wxyz[lo], ref.quat_wxyz[hi], w)
    at = Trajectory(est.t[ei].copy(), xyz, q, None, None, None, ref.crs, False, ref.source + " (interpolated)")
    return Association(ei, lo, est.t[ei] - tr[lo], False, True), at


def _paired(est: Trajectory, ref: Trajectory, max_dt_s: float, interpolate: bool,
            max_gap_s: float) -> tuple[Association, Trajectory, Trajectory]:
    """(association, estimate poses, reference poses), one pair per row."""
    if interpolate:
        assoc, ref_at = associate_interpolated(est, ref, max_gap_s)
        return assoc, est.subset(assoc.est_idx), ref_at
    assoc = associate(est, ref, max_dt_s)
    return assoc, est.subset(assoc.est_idx), ref.subset(assoc.ref_idx)


# ---------------------------------------------------------------------------------------------
# alignment
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Alignment:
    """``p_ref ~ scale * R @ p_est + t``: R (3, 3), t (3,) metres, scale (unitless); ``plane`` the
    ground plane its yaw is measured in."""

    kind: str
    R: np.ndarray
    t: np.ndarray
    scale: float = 1.0
    plane: str = "xy"

    def apply(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) positions -> (N, 3) aligned positions (metres)."""
        return self.scale * np.asarray(xyz, dtype=np.float64) @ self.R.T + self.t

    def apply_poses(self, T: np.ndarray) -> np.ndarray:
        """(N, 4, 4) world-from-body poses -> aligned poses (rotation R @ R_i; position apply())."""
        out = np.array(T, dtype=np.float64)
        out[:, :3, :3] = self.R @ out[:, :3, :3]
        out[:, :3, 3] = self.apply(out[:, :3, 3])
        return out

    @property
    def yaw_rad(self) -> float:
        """The rotation's angle (rad, CCW) about the ground plane's normal (z for xy, y for xz)."""
        u, v, _ = ep.check_plane(self.plane)
        return float(math.atan2(self.R[v, u], self.R[u, u]))

    def to_json(self) -> dict[str, object]:
        return {"kind": self.kind, "rotation": [[float(v) for v in row] for row in self.R],
                "yaw": _q(math.degrees(self.yaw_rad), "deg"), "yaw_about": {"xy": "z", "xz": "y"}[self.plane],
                "translation": {"value": [float(v) for v in self.t], "unit": "m"},
                "scale": _q(self.scale, "1")}


def _umeyama(x: np.ndarray, y: np.ndarray, with_scale: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity y ~ c R x + t for (n, m) point sets (Umeyama 1991)."""
    n, m = x.shape
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    sigma_x = float((xc ** 2).sum() / n)
    cov = yc.T @ xc / n
    u, d, vt = np.linalg.svd(cov)
    tol = max(d[0], 1e-300) * 1e-12
    if np.count_nonzero(d > tol) < m - 1:
        raise SkyfixError(f"degenerate alignment: the associated positions are {'coincident' if d[0] <= tol else 'collinear'}"
                          f"; a {'se2' if m == 2 else 'se3/sim3'} rotation is not determined")
    s = np.eye(m)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[m - 1, m - 1] = -1.0
    r = u @ s @ vt
    c = float(np.trace(np.diag(d) @ s) / sigma_x) if with_scale else 1.0
    if with_scale and not (c > 0 and math.isfinite(c)):
        raise SkyfixError("degenerate sim3 alignment: the estimate has no spread to scale")
    t = my - c * r @ mx
    return r, t, c


def align(est_xyz: np.ndarray, ref_xyz: np.ndarray, kind: str = "se3", plane: str = "xy") -> Alignment:
    """The transform that best maps ``est_xyz`` (N, 3) onto ``ref_xyz`` (N, 3), metres, in least squares.

    ``kind``: 'none' (identity), 'se2' (rotation about the normal of the ground ``plane`` and a
    translation in it, fitted on that plane; the normal coordinate is left alone), 'se3' (rigid),
    'sim3' (rigid and scale). Needs >= 2 poses for se2 and >= 3 for se3/sim3, and non-degenerate
    geometry; raises SkyfixError otherwise."""
    if kind not in ALIGN_KINDS:
        raise SkyfixError(f"unknown alignment {kind!r}; expected one of {', '.join(ALIGN_KINDS)}")
    a = np.asarray(est_xyz, dtype=np.float64)
    b = np.asarray(ref_xyz, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"align: expected two (N, 3) arrays, got {a.shape} and {b.shape}")
    n = len(a)
    if n < _MIN_POSES[kind]:
        raise SkyfixError(f"{kind} alignment needs at least {_MIN_POSES[kind]} associated poses, got {n}")
    uv = list(ep.check_plane(plane)[:2])
    if kind == "none":
        return Alignment(kind, np.eye(3), np.zeros(3), 1.0, plane)
    if kind == "se2":
        r2, t2, _ = _umeyama(a[:, uv], b[:, uv], False)
        R = np.eye(3)
        R[np.ix_(uv, uv)] = r2
        t = np.zeros(3)
        t[uv] = t2
        out = Alignment("se2", R, t, 1.0, plane)
    else:
        R, t, c = _umeyama(a, b, kind == "sim3")
        out = Alignment(kind, R, t, c, plane)
    if np.array_equal(a, b):
        # identical inputs: the identity is the exact optimum (Umeyama gives it only to rounding)
        return Alignment(kind, np.eye(3), np.zeros(3), 1.0, plane)
    return out


# ---------------------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ErrorStats:
    """Statistics of a set of errors in ``unit``; p95 is the linear-interpolated 95th percentile."""

    rmse: float
    mean: float
    median: float
    std: float
    p95: float
    min: float
    max: float
    n: int
    unit: str = "m"

    @classmethod
    def of(cls, e: np.ndarray, unit: str = "m") -> ErrorStats:
        e = np.asarray(e, dtype=np.float64)
        if e.size == 0:
            nan = math.nan
            return cls(nan, nan, nan, nan, nan, nan, nan, 0, unit)
        return cls(float(np.sqrt(np.mean(e ** 2))), float(np.mean(e)), float(np.median(e)), float(np.std(e)),
                   float(np.percentile(e, 95)), float(np.min(e)), float(np.max(e)), int(e.size), unit)

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {k: _q(getattr(self, k), self.unit)
                                  for k in ("rmse", "mean", "median", "std", "p95", "min", "max")}
        out["n"] = self.n
        return out


def recall(errors_m: np.ndarray, thresholds: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0)) -> dict[float, float]:
    """Fraction (0..1) of ``errors_m`` at or below each threshold (m). NaN errors (no estimate for
    that frame) count as not recalled; the denominator is every entry."""
    e = np.asarray(errors_m, dtype=np.float64).reshape(-1)
    if e.size == 0:
        return {float(th): math.nan for th in thresholds}
    ok = np.isfinite(e)
    return {float(th): float(np.count_nonzero(ok & (np.where(ok, e, np.inf) <= th)) / e.size) for th in thresholds}


def sigma_errors(err_xy: np.ndarray, cov_xy: np.ndarray) -> np.ndarray:
    """Per pose, the 2-D error in sigmas of its own covariance, sqrt(e^T C^-1 e): ``err_xy`` (N, 2) m,
    ``cov_xy`` (N, 2, 2) m^2. For honest Gaussian sigmas 67.5 % of the poses fall within 1.5."""
    e = np.asarray(err_xy, dtype=np.float64).reshape(-1, 2)
    c = np.asarray(cov_xy, dtype=np.float64).reshape(-1, 2, 2)
    return np.sqrt(np.einsum("ni,ni->n", e, np.linalg.solve(c, e[..., None])[..., 0]))


def recall_json(r: dict[float, float]) -> dict[str, object]:
    return {f"{th:g}m": _q(100.0 * v, "%") for th, v in r.items()}


# ---------------------------------------------------------------------------------------------
# ATE
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AteResult:
    """Absolute trajectory error (position), metres, after ``alignment``; with ``dims=2`` on the
    ground ``plane``."""

    stats: ErrorStats
    errors_m: np.ndarray
    alignment: Alignment
    association: Association
    dims: int
    t_s: np.ndarray
    plane: str = "xy"

    @property
    def rmse(self) -> float:
        return self.stats.rmse

    @property
    def n_poses(self) -> int:
        return len(self.association)

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {k: _q(getattr(self.stats, k), "m")
                                  for k in ("rmse", "mean", "median", "std", "p95", "min", "max")}
        out.update({"alignment": self.alignment.kind, "alignment_parameters": self.alignment.to_json(),
                    "n_poses": self.n_poses, "dims": self.dims, "plane": self.plane if self.dims == 2 else None,
                    "measured_on": ep.plane_label(self.dims, self.plane), "associated_by": self.association.method,
                    "max_abs_dt": _q(float(np.max(np.abs(self.association.dt_s))) if self.n_poses else math.nan,
                                     "s")})
        return out


def _check_dims(dims: int, plane: str) -> None:
    if dims not in (2, 3):
        raise SkyfixError(f"dims must be 2 (the ground plane) or 3 (xyz), got {dims}")
    ep.check_plane(plane)


def ate(est: Trajectory, ref: Trajectory, align: str = "none", max_dt_s: float = 0.01, dims: int = 2, *,
        interpolate: bool = False, max_gap_s: float = 1.0, plane: str = "xy") -> AteResult:
    """Absolute trajectory error of ``est`` against ``ref`` (positions, metres).

    Associate (:func:`associate`, nearest time within ``max_dt_s``; or, with ``interpolate``,
    :func:`associate_interpolated`), align on all associated poses (:func:`align`), then the per-pose
    distance on the ground ``plane`` ('xy', or 'xz' for camera-frame poses; ``dims=2``) or over xyz."""
    _check_dims(dims, plane)
    assoc, e_sub, r_sub = _paired(est, ref, max_dt_s, interpolate, max_gap_s)
    p_est = e_sub.xyz
    p_ref = r_sub.xyz
    al = _align(p_est, p_ref, align, plane)
    d = p_ref - al.apply(p_est)
    e = np.linalg.norm(ep.in_plane(d, plane) if dims == 2 else d, axis=1)
    return AteResult(ErrorStats.of(e), e, al, assoc, dims, est.t[assoc.est_idx], plane)


def _align(p_est: np.ndarray, p_ref: np.ndarray, kind: str, plane: str = "xy") -> Alignment:
    return align(p_est, p_ref, kind, plane)


# ---------------------------------------------------------------------------------------------
# RPE
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RpeResult:
    """Relative pose error over pairs ``pairs`` (indices into the associated poses): translation in m,
    rotation in rad (None in displacement mode, where orientations are missing); with ``dims=2`` on
    the ground ``plane``. ``evo_projected``: on x-z, the (translation, rotation) statistics under
    evo's ``--project_to_plane`` convention, which differs there (:mod:`fusion.evaluate_plane`)."""

    translation: ErrorStats
    rotation: ErrorStats | None
    translation_errors_m: np.ndarray
    rotation_errors_rad: np.ndarray | None
    pairs: np.ndarray
    delta: float
    unit: str
    alignment: Alignment
    n_poses: int
    mode: str
    dims: int
    pairs_from: str = "estimate"
    plane: str = "xy"
    evo_projected: tuple[ErrorStats, ErrorStats | None] | None = None

    def to_json(self) -> dict[str, object]:
        out: dict[str, object] = {
            "translation": self.translation.to_json(),
            "rotation": None if self.rotation is None else {
                **{k: _q(math.degrees(getattr(self.rotation, k)), "deg")
                   for k in ("rmse", "mean", "median", "std", "p95", "min", "max")}, "n": self.rotation.n},
            "delta": _q(self.delta, "frames" if self.unit == "frames" else "m"),
            "n_pairs": len(self.pairs), "n_poses": self.n_poses, "alignment": self.alignment.kind,
            "mode": self.mode, "dims": self.dims, "plane": self.plane if self.dims == 2 else None,
            "measured_on": ep.plane_label(self.dims, self.plane), "pairs_from": self.pairs_from}
        if self.evo_projected is not None:
            tr, rot = self.evo_projected
            out["evo_project_to_plane"] = {
                "translation_rmse": _q(tr.rmse, "m"),
                "rotation_rmse": None if rot is None else _q(math.degrees(rot.rmse), "deg"),
                "why": "evo keeps the Euler y angle, folded into +-90 deg, as the heading on x-z"}
        return out


def _pairs(xyz: np.ndarray, delta: float, unit: str) -> np.ndarray:
    """Consecutive index pairs (K, 2) every ``delta`` frames, or every ``delta`` metres of the path ``xyz`` (N, 3)."""
    n = len(xyz)
    if unit == "frames":
        d = int(delta)
        if d < 1 or d != delta:
            raise SkyfixError(f"RPE delta in frames must be a positive integer, got {delta}")
        ids = np.arange(0, n, d)
        return np.column_stack([ids[:-1], ids[1:]]).astype(np.int64) if len(ids) > 1 else np.zeros((0, 2), np.int64)
    if unit == "m":
        if not delta > 0:
            raise SkyfixError(f"RPE delta in metres must be positive, got {delta}")
        keep = [0]
        path = 0.0
        step = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
        for i in range(1, n):
            path += float(step[i - 1])
            if path >= delta:
                keep.append(i)
                path = 0.0
        return np.array([(i, j) for i, j in zip(keep, keep[1:], strict=False)], dtype=np.int64).reshape(-1, 2)
    raise SkyfixError(f"RPE unit must be 'frames' or 'm', got {unit!r}")


def rpe(est: Trajectory, ref: Trajectory, delta: float = 1, unit: str = "frames", align: str = "none",
        max_dt_s: float = 0.01, dims: int = 3, pairs_from: str = "estimate", *, interpolate: bool = False,
        max_gap_s: float = 1.0, plane: str = "xy") -> RpeResult:
    """Relative pose error of ``est`` against ``ref``: pairs every ``delta`` frames or metres along the
    path of ``pairs_from`` ('estimate', evo's default, or 'reference'; consecutive, non-overlapping);
    translation part (m), rotation part (rad). ``align`` matters only through scale (sim3), for
    displacement mode and before a projection. ``dims=2`` projects both onto the ground ``plane``
    after aligning (:func:`fusion.evaluate_plane.project_poses`)."""
    _check_dims(dims, plane)
    if pairs_from not in ("estimate", "reference"):
        raise SkyfixError(f"pairs_from must be 'estimate' or 'reference', got {pairs_from!r}")
    assoc, e_sub, r_sub = _paired(est, ref, max_dt_s, interpolate, max_gap_s)
    if len(assoc) < 2:
        raise SkyfixError(f"RPE needs at least 2 associated poses, got {len(assoc)}")
    al = _align(e_sub.xyz, r_sub.xyz, align, plane)
    P3 = al.apply_poses(e_sub.poses_se3())
    Q3 = r_sub.poses_se3()
    P, Q = (ep.project_poses(P3, plane), ep.project_poses(Q3, plane)) if dims == 2 else (P3, Q3)
    pairs = _pairs((P if pairs_from == "estimate" else Q)[:, :3, 3], delta, unit)
    if len(pairs) == 0:
        raise SkyfixError(f"RPE: no pose pairs {delta} {unit} apart among {len(assoc)} associated poses")
    mode = "pose" if (est.has_orientation and ref.has_orientation) else "displacement"
    te, re = ep.relative_errors(P, Q, pairs, mode)
    evo_proj = None
    if dims == 2 and plane != "xy" and mode == "pose":
        # evo projects rotations onto x-z otherwise (same positions, so the same pairs): its figures too
        et, er = ep.relative_errors(ep.project_poses(P3, plane, evo=True), ep.project_poses(Q3, plane, evo=True), pairs, mode)
        evo_proj = (ErrorStats.of(et), None if er is None else ErrorStats.of(er, "rad"))
    return RpeResult(ErrorStats.of(te), None if re is None else ErrorStats.of(re, "rad"), te, re, pairs,
                     float(delta), unit, al, len(assoc), mode, dims, pairs_from, plane, evo_proj)


# ---------------------------------------------------------------------------------------------
# files -> result (the `skyfix evaluate` command)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class EvaluationResult:
    """ATE, RPE (None where it could not be computed, with the reason) and recall of one estimate;
    ``frame`` the reference's convention where it was decided (``skyfix evaluate``)."""

    est_path: str
    ref_path: str
    ate: AteResult
    rpe: RpeResult | None
    recall: dict[float, float]
    rpe_skipped: str = ""
    notes: list[str] = field(default_factory=list)
    frame: FrameDecision | None = None

    def to_json(self) -> dict[str, object]:
        return {"estimate": self.est_path, "reference": self.ref_path, "alignment": self.ate.alignment.kind,
                "n_poses": self.ate.n_poses, "measured_on": ep.plane_label(self.ate.dims, self.ate.plane),
                "frame": None if self.frame is None else self.frame.to_json(), "ate": self.ate.to_json(),
                "rpe": None if self.rpe is None else self.rpe.to_json(),
                "rpe_skipped": self.rpe_skipped or None, "recall": recall_json(self.recall), "notes": self.notes}

    def to_text(self) -> str:
        a = self.ate
        s = a.stats
        how = {"index": "by index", "time": "by time", "interpolated": "reference interpolated"}[
            a.association.method]
        lines = [f"ATE ({ep.plane_label(a.dims, a.plane)}), alignment {a.alignment.kind}, "
                 f"{a.n_poses} associated poses ({how})",
                 f"  rmse {s.rmse:.3f} m  mean {s.mean:.3f} m  median {s.median:.3f} m  p95 {s.p95:.3f} m  "
                 f"max {s.max:.3f} m"]
        if a.alignment.kind != "none":
            al = a.alignment
            lines.append(f"  alignment: yaw {math.degrees(al.yaw_rad):.3f} deg (about {'z' if al.plane == 'xy' else 'y'}), translation "
                         f"({al.t[0]:.3f}, {al.t[1]:.3f}, {al.t[2]:.3f}) m, scale {al.scale:.6f}")
        lines.append("  recall: " + "  ".join(f"<= {th:g} m: {100 * v:.1f} %" for th, v in self.recall.items()))
        if self.rpe is not None:
            lines.extend(_rpe_text(self.rpe))
        elif self.rpe_skipped:
            lines.append(f"RPE: not computed ({self.rpe_skipped})")
        lines.extend(f"note: {n}" for n in self.notes)
        return "\n".join(lines)


def _rpe_text(r: RpeResult) -> list[str]:
    d = f"{r.delta:g} {'frames' if r.unit == 'frames' else 'm'}"
    lines = [f"RPE ({ep.plane_label(r.dims, r.plane)}, delta {d}, {len(r.pairs)} pairs, {r.mode}), alignment "
             f"{r.alignment.kind}, {r.n_poses} associated poses",
             f"  translation rmse {r.translation.rmse:.3f} m  mean {r.translation.mean:.3f} m  "
             f"max {r.translation.max:.3f} m"]
    if r.rotation is not None:
        lines.append(f"  rotation rmse {math.degrees(r.rotation.rmse):.3f} deg  "
                     f"mean {math.degrees(r.rotation.mean):.3f} deg  max {math.degrees(r.rotation.max):.3f} deg")
    if r.evo_projected is not None and abs(r.evo_projected[0].rmse - r.translation.rmse) > 1e-3 * r.translation.rmse:
        tr, rot = r.evo_projected
        lines.append(f"  evo_rpe --project_to_plane {r.plane} gives translation rmse {tr.rmse:.3f} m"
                     + ("" if rot is None else f", rotation rmse {math.degrees(rot.rmse):.3f} deg")
                     + f" here: it takes the Euler y angle, folded into +-90 deg, as the heading on {r.plane}")
    return lines


def _evo_pairs(est: Trajectory, ref: Trajectory) -> int:
    """How many pose pairs evo's default association (nearest time within 0.01 s) finds."""
    try:
        return len(associate(est, ref, ep.EVO_T_MAX_DIFF_S))
    except SkyfixError:
        return 0


def evaluate(est: Trajectory, ref: Trajectory, *, align: str = "none", max_dt_s: float = 0.05, dims: int = 2,
             rpe_delta: float = 1, rpe_unit: str = "frames",
             thresholds: tuple[float, ...] = (0.5, 1.0, 2.0, 5.0), est_path: str = "",
             ref_path: str = "", interpolate: bool = False, max_gap_s: float = 1.0, plane: str = "xy",
             frame: FrameDecision | None = None) -> EvaluationResult:
    """ATE, RPE and recall of an estimate against a reference (both in the same working CRS), 2-D
    errors on the ground ``plane`` ('xy'; 'xz' for camera-frame poses; ``frame`` is recorded).
    ``interpolate``: the reference is interpolated at the estimate's times (for a reference on
    another clock rate) instead of nearest-time association within ``max_dt_s``."""
    notes = [] if frame is None else [frame.note()]
    if est.crs and ref.crs and est.crs != ref.crs:
        notes.append(f"the estimate is in {est.crs} and the reference in {ref.crs}; compared as given")
    a = ate(est, ref, align=align, max_dt_s=max_dt_s, dims=dims, interpolate=interpolate, max_gap_s=max_gap_s,
            plane=plane)
    by_time = a.association.method == "time"
    note = ep.evo_association_note(a.association, len(est), len(ref), max_dt_s, _evo_pairs(est, ref) if by_time else None)
    notes.extend([note] if note else [])
    r: RpeResult | None = None
    skipped = ""
    try:
        r = rpe(est, ref, delta=rpe_delta, unit=rpe_unit, align=align, max_dt_s=max_dt_s, dims=dims,
                interpolate=interpolate, max_gap_s=max_gap_s, plane=plane)
    except SkyfixError as e:
        skipped = str(e)
    return EvaluationResult(est_path or est.source, ref_path or ref.source, a, r, recall(a.errors_m, thresholds),
                            skipped, notes, frame)


def evaluate_files(est_path: str | Path, ref_path: str | Path, *, align: str = "none", max_dt_s: float = 0.05,
                   est_format: str = "auto", ref_format: str = "auto", crs: str | None = None, dims: int = 2,
                   rpe_delta: float = 1, rpe_unit: str = "frames", interpolate: bool = False,
                   max_gap_s: float = 1.0, frame: str = "auto") -> EvaluationResult:
    """Read two trajectory files (any format of :mod:`fusion.io.trajectory`) and evaluate the first
    against the second. The reference is read first; its CRS (given, or its sequence's, or the
    UTM zone of its first point) becomes the estimate's where the estimate is in WGS84. ``frame``
    ('body', 'camera' or 'auto': told from the reference's motion, KITTI files camera unless it says
    otherwise) picks the ground plane of the 2-D errors; an undecided 'auto' with ``dims=2`` is refused."""
    if align not in ALIGN_KINDS:
        raise SkyfixError(f"unknown alignment {align!r}; expected one of {', '.join(ALIGN_KINDS)}")
    ref = read_trajectory(ref_path, ref_format, crs)
    est = read_trajectory(est_path, est_format, crs or ref.crs)
    decision = ep.frame_for_evaluation(ref, ref_path, ref_format, frame, dims)
    try:
        res = evaluate(est, ref, align=align, max_dt_s=max_dt_s, dims=dims, rpe_delta=rpe_delta, rpe_unit=rpe_unit,
                       est_path=str(est_path), ref_path=str(ref_path), interpolate=interpolate, max_gap_s=max_gap_s,
                       plane=GROUND_PLANE[decision.frame], frame=decision)
    except InputError:
        raise
    except SkyfixError as e:  # about the pair (too few associated poses): name both files
        raise SkyfixError(f"{est_path} against {ref_path}: {e}") from None
    mismatch = ep.frame_mismatch_note(est, est_path, est_format, decision)
    res.notes.extend([mismatch] if mismatch else [])
    return res
