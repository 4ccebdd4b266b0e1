"""Pose geometry for :mod:`fusion.evaluate`: ground planes for 2-D errors, where skyfix's conventions
differ from evo's (with the notes that say so), and the SE(3) / quaternion helpers.

A 2-D error is measured on the ground plane of the trajectory's convention
(:mod:`fusion.io.pose_frame`): x-y for ENU / map / body-frame poses, x-z for camera-frame poses
(KITTI, ORB-SLAM). ``PLANE_AXES[plane] = (u, v, n)``: the two in-plane world axes and the normal,
right-handed (u x v = n), so a rotation by ``a`` in (u, v) is a rotation by ``a`` about n.

Projecting a pose (for 2-D RPE) zeroes its position along n and replaces its rotation by the rotation
about n through the *heading* of its forward axis u (x for body poses, z for camera poses), the
angle ``atan2(R[v, u], R[u, u])``. On x-y this is evo's ``--project_to_plane xy`` exactly. On x-z evo
uses the y angle of an xyz Euler decomposition, ``atan2(-R[2, 0], hypot(R[0, 0], R[1, 0]))``, which lies
in [-90, 90] deg: once the heading passes 90 deg from the world's forward, the projected rotation
folds back, and the estimate's absolute heading error leaks into its relative errors. skyfix keeps
its own figure and reports evo's beside it (:func:`evo_heading`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from fusion.core.errors import SkyfixError
from fusion.core.pose_frame import FRAMES, FrameDecision, detect_frame
from fusion.io.trajectory import Trajectory, detect_format


class _Paired(Protocol):
    """What :func:`evo_association_note` reads of a :class:`fusion.evaluate.Association` (typed by shape,
    so that this module does not import fusion.evaluate, which imports it)."""

    @property
    def by_index(self) -> bool: ...

    def __len__(self) -> int: ...

PLANES = ("xy", "xz")
PLANE_AXES = {"xy": (0, 1, 2), "xz": (2, 0, 1)}
#: evo's default maximum time difference for associating poses (evo_ape / evo_rpe --t_max_diff), s
EVO_T_MAX_DIFF_S = 0.01


def check_plane(plane: str) -> tuple[int, int, int]:
    """The (u, v, n) axes of ``plane``; SkyfixError for anything but 'xy' or 'xz'."""
    if plane not in PLANE_AXES:
        raise SkyfixError(f"unknown ground plane {plane!r}; expected one of {', '.join(PLANES)}")
    return PLANE_AXES[plane]


def plane_label(dims: int, plane: str) -> str:
    """How a result names where its errors were measured: 'ground plane xz' or 'xyz'."""
    return f"ground plane {plane}" if dims == 2 else "xyz"


def in_plane(d: np.ndarray, plane: str) -> np.ndarray:
    """(N, 3) vectors -> (N, 2) their (u, v) components on ``plane``."""
    u, v, _ = check_plane(plane)
    return np.asarray(d)[:, [u, v]]


def heading(R: np.ndarray, plane: str) -> np.ndarray:
    """(N, 3, 3) rotations -> (N,) the heading (rad) of their u axis about the plane's normal."""
    u, v, _ = check_plane(plane)
    return np.arctan2(R[:, v, u], R[:, u, u])


def evo_heading(R: np.ndarray, plane: str) -> np.ndarray:
    """(N, 3, 3) rotations -> (N,) the angle about the normal that evo 1.38's ``project_to_plane`` keeps:
    the Euler angle of that axis in the static xyz sequence (z yaw on x-y; on x-z the y angle,
    folded into [-pi/2, pi/2])."""
    check_plane(plane)
    if plane == "xy":
        return np.arctan2(R[:, 1, 0], R[:, 0, 0])
    return np.arctan2(-R[:, 2, 0], np.hypot(R[:, 0, 0], R[:, 1, 0]))


def project_poses(T: np.ndarray, plane: str, evo: bool = False) -> np.ndarray:
    """(N, 4, 4) poses -> poses on ``plane``: no offset along its normal, rotated only about it, by
    :func:`heading` (or, with ``evo``, by :func:`evo_heading`)."""
    u, v, n = check_plane(plane)
    out = np.array(T, dtype=np.float64)
    a = (evo_heading if evo else heading)(out[:, :3, :3], plane)
    c, s = np.cos(a), np.sin(a)
    r = np.zeros((len(out), 3, 3))
    r[:, u, u], r[:, u, v], r[:, v, u], r[:, v, v], r[:, n, n] = c, -s, s, c, 1.0
    out[:, :3, :3] = r
    out[:, n, 3] = 0.0
    return out


def frame_for_evaluation(ref: Trajectory, ref_path: str | Path, ref_format: str, frame: str,
                         dims: int) -> FrameDecision:
    """The reference's convention for ``skyfix evaluate --frame``: as given ('body' / 'camera') or told
    from its motion ('auto', :func:`fusion.io.pose_frame.detect_frame`); an undecided one is refused
    (InputError naming the file) where 2-D errors need a ground plane."""
    if frame in FRAMES:
        return FrameDecision(frame, True, "given (--frame)", str(ref_path), "given")  # type: ignore[arg-type]
    if frame != "auto":
        raise SkyfixError(f"unknown frame {frame!r}; expected body, camera or auto")
    fmt = detect_format(ref_path) if ref_format == "auto" else ref_format
    decision = detect_frame(ref, fmt=fmt, path=ref_path)
    return decision.require_confident("pass --frame body or --frame camera, or --dims 3") if dims == 2 else decision


def frame_mismatch_note(est: Trajectory, est_path: str | Path, est_format: str,
                        ref_frame: FrameDecision) -> str | None:
    """A note where the estimate's own poses confidently use the other convention than the reference's:
    the ATE needs an alignment then, and the RPE (relative motion in each pose's own axes) means little."""
    fmt = detect_format(est_path) if est_format == "auto" else est_format
    d = detect_frame(est, fmt=fmt, path=est_path)
    if not d.confident or d.by != "motion" or d.frame == ref_frame.frame:
        return None
    return (f"{est_path}: the estimate's poses look {d.frame}-frame ({d.reason}) and the reference's "
            f"{ref_frame.frame}-frame: only an aligned ATE compares them; the RPE compares motion in each "
            "pose's own axes")


def evo_association_note(assoc: _Paired, n_est: int, n_ref: int, max_dt_s: float,
                         n_evo: int | None) -> str | None:
    """A note where evo's default association would pair other poses: files without timestamps of
    different lengths (evo refuses them), or ``n_evo`` (pairs within 0.01 s) != the pairs found."""
    if assoc.by_index:
        if n_est == n_ref:
            return None
        return (f"paired by index (a file without timestamps): the first {len(assoc)} poses of {n_est} "
                f"(estimate) and {n_ref} (reference); evo_ape kitti refuses files of different lengths")
    if n_evo is None or n_evo == len(assoc):
        return None
    return (f"{len(assoc)} poses associated within {max_dt_s:g} s, where evo's default (--t_max_diff "
            f"{EVO_T_MAX_DIFF_S:g}) pairs {n_evo}: evo_ape / evo_rpe differ unless given --t_max_diff "
            f"{max_dt_s:g} (or skyfix --max-dt {EVO_T_MAX_DIFF_S:g})")


def slerp_wxyz(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of (N, 4) unit quaternions (w, x, y, z) at fractions w (N,) in [0, 1]."""
    d = np.sum(q0 * q1, axis=1)
    q1 = np.where(d[:, None] < 0, -q1, q1)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    small = theta < 1e-6
    st = np.where(small, 1.0, np.sin(theta))
    a = np.where(small, 1.0 - w, np.sin((1.0 - w) * theta) / st)
    b = np.where(small, w, np.sin(w * theta) / st)
    q = a[:, None] * q0 + b[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def inv_se3(T: np.ndarray) -> np.ndarray:
    """(N, 4, 4) rigid transforms -> their inverses, [R^T | -R^T t] (exact, no general matrix inverse)."""
    out = np.zeros_like(T)
    rt = np.transpose(T[:, :3, :3], (0, 2, 1))
    out[:, :3, :3] = rt
    out[:, :3, 3] = -np.einsum("nij,nj->ni", rt, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def rot_angle(r: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N,) rotation angles (rad) from the axis-angle form (stable near 0 and pi)."""
    # angle = atan2(|axis * sin|, cos): |vee(R - R^T)| / 2 = sin, (trace - 1) / 2 = cos
    s = 0.5 * np.linalg.norm(np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0],
                                       r[:, 1, 0] - r[:, 0, 1]], axis=1), axis=1)
    c = 0.5 * (np.trace(r, axis1=1, axis2=2) - 1.0)
    return np.arctan2(s, c)


def relative_errors(P: np.ndarray, Q: np.ndarray, pairs: np.ndarray,
                    mode: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Per pair (i, j): the translation error (m) and rotation angle (rad) of ``(Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``;
    in displacement mode the norm of the difference of the world displacements, and no rotation."""
    i, j = pairs[:, 0], pairs[:, 1]
    if mode != "pose":
        return np.linalg.norm((P[j, :3, 3] - P[i, :3, 3]) - (Q[j, :3, 3] - Q[i, :3, 3]), axis=1), None
    rel_p = inv_se3(P[i]) @ P[j]
    rel_q = inv_se3(Q[i]) @ Q[j]
    E = inv_se3(rel_q) @ rel_p
    te = np.linalg.norm(E[:, :3, 3], axis=1)
    re = rot_angle(E[:, :3, :3])
    same = np.all(rel_p == rel_q, axis=(1, 2))  # identical relative motion: exactly zero, not rounding
    te[same] = 0.0
    re[same] = 0.0
    return te, re
