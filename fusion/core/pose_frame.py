"""Which axis convention a pose trajectory uses, told from its motion.

Two conventions (see docs/sequence-format.md):

- ``body``: x forward, y left, z up, in an ENU / map world whose ground is the x-y plane (skyfix's
  own files, GNSS tracks, most TUM / EuRoC ground truth);
- ``camera``: OpenCV x right, y down, z forward, in a world that is a camera frame (usually the
  first pose's), whose ground is the x-z plane (KITTI odometry poses, ORB-SLAM output).

Evidence, each a vote for one convention or none:

- forward: the per-step displacement expressed in the previous pose's own frame, ``R_k^T (p_k+1 -
  p_k)``; a vehicle moves mostly along +x (body) or +z (camera);
- turn: the axis of the per-step relative rotations ``R_k^T R_k+1``; mostly z (body) or y (camera);
- normal: the world axis along which the positions spread least (the ground's normal), z or y;
  only where the track is clearly two-dimensional.

KITTI files are camera-frame unless the motion confidently says body; other formats get what the
motion shows, with ``confident`` False where it shows nothing clear (a random walk) or the votes
disagree. ENU formats (skyfix CSV, reference.csv, GeoJSON, GPX, NMEA) are body by definition.

Converting camera-frame motion to body-frame motion is done where it is used: the external
odometry (``frontend.odometry.external``) applies ``R_body_from_cam(pitch, roll)`` to each relative pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from fusion.core.errors import InputError

Frame = Literal["body", "camera"]
FRAMES = ("body", "camera")
#: formats whose positions are east/north/up by definition
ENU_FORMATS = ("skyfix", "reference", "geojson", "gpx", "nmea")
#: the ground plane of each convention's world
GROUND_PLANE = {"body": "xy", "camera": "xz"}

_AXES = "xyz"
FORWARD_MIN_SHARE = 0.8  # of the squared step length on one axis of the pose's own frame
FORWARD_MIN_SIGN = 0.8  # of the moving steps going the same way along it
TURN_MIN_SHARE = 0.6  # of the squared per-step rotation about one axis
TURN_MIN_TOTAL_DEG = 20.0  # less turning than this says nothing about the turn axis
NORMAL_MAX_RATIO = 0.25  # least spread / next least, for the normal to count at all
NORMAL_ALONE_RATIO = 0.1  # ... and to decide on its own
PLANAR_MIN_RATIO = 0.05  # next least spread / largest: below it the track is a line, no plane


@dataclass(frozen=True)
class FrameDecision:
    """The convention of one trajectory and the evidence for it.

    ``forward_share``: share of the squared step length along the pose's own x, y, z (None without
    orientation or motion); ``forward_axis`` the dominant one with its sign ('+z'); ``turn_share`` the
    same for the per-step rotation, ``turn_axis`` its dominant axis where it turned at least
    TURN_MIN_TOTAL_DEG (``turn_total_deg``), else None; ``spread_m`` the std of the world positions
    per axis, ``normal_axis`` the least-spread axis where the track is clearly planar. ``votes`` maps
    each piece of evidence to the convention it points to (or None); ``by`` is 'motion', 'format'
    or 'default' (a KITTI file the motion did not decide)."""

    frame: Frame
    confident: bool
    reason: str
    source: str = ""
    by: str = "motion"
    forward_share: tuple[float, float, float] | None = None
    forward_axis: str | None = None
    turn_share: tuple[float, float, float] | None = None
    turn_axis: str | None = None
    turn_total_deg: float = 0.0
    spread_m: tuple[float, float, float] | None = None
    normal_axis: str | None = None
    votes: dict[str, str | None] = field(default_factory=dict)

    @property
    def ground_plane(self) -> str:
        """'xy' (body) or 'xz' (camera): the world plane the vehicle drives on."""
        return GROUND_PLANE[self.frame]

    def note(self) -> str:
        """One line for a run's notes: the decision, its ground plane and why."""
        sure = "" if self.confident else " (not certain)"
        return f"{self.source or 'trajectory'}: {self.frame}-frame poses{sure}, ground plane " \
               f"{self.ground_plane}; {self.reason}"

    def require_confident(self, hint: str = "") -> FrameDecision:
        """This decision, or an InputError naming the file when the motion did not decide it."""
        if self.confident:
            return self
        raise InputError(self.source or None, "cannot tell body-frame poses (x forward, z up; ground x-y) from "
                         f"camera-frame poses (x right, y down, z forward; ground x-z): {self.reason}"
                         + (f"; {hint}" if hint else ""))

    def to_json(self) -> dict[str, object]:
        def r(v: tuple[float, ...] | None) -> list[float] | None:
            return None if v is None else [round(float(x), 6) for x in v]

        return {"frame": self.frame, "confident": self.confident, "by": self.by, "reason": self.reason,
                "ground_plane": self.ground_plane, "source": self.source,
                "forward_share": r(self.forward_share), "forward_axis": self.forward_axis,
                "turn_share": r(self.turn_share), "turn_axis": self.turn_axis,
                "turn_total": {"value": round(self.turn_total_deg, 3), "unit": "deg"},
                "spread": None if self.spread_m is None else {"value": r(self.spread_m), "unit": "m"},
                "normal_axis": self.normal_axis, "votes": dict(self.votes)}


def _shares(v: np.ndarray) -> np.ndarray:
    """(K, 3) vectors -> the share of their summed squares on each axis (sums to 1)."""
    sq = np.sum(v * v, axis=0)
    return sq / max(float(sq.sum()), 1e-300)


def _forward(T: np.ndarray) -> tuple[tuple[float, float, float] | None, str | None, str | None]:
    """Forward-motion evidence: (shares on the pose's x, y, z; dominant signed axis; vote)."""
    dp = np.diff(T[:, :3, 3], axis=0)
    step = np.linalg.norm(dp, axis=1)
    # steps shorter than a tenth of the typical travel (standstill jitter) say nothing about the direction
    moving = step > max(1e-9, 0.1 * float(np.percentile(step, 90))) if len(step) else step > 0
    if np.count_nonzero(moving) < 3:
        return None, None, None
    d = np.einsum("nji,nj->ni", T[:-1, :3, :3][moving], dp[moving])  # R_k^T dp_k
    share = _shares(d)
    a = int(np.argmax(share))
    pos = float(np.mean(d[:, a] > 0))
    axis = ("+" if pos >= 0.5 else "-") + _AXES[a]
    ok = share[a] >= FORWARD_MIN_SHARE and max(pos, 1 - pos) >= FORWARD_MIN_SIGN
    vote = {"+x": "body", "+z": "camera"}.get(axis) if ok else None
    return (float(share[0]), float(share[1]), float(share[2])), axis, vote


def _turn(T: np.ndarray) -> tuple[tuple[float, float, float] | None, str | None, float, str | None]:
    """Turn evidence: (shares of the per-step rotation on the pose's axes; dominant axis; total deg; vote)."""
    if len(T) < 3:
        return None, None, 0.0, None
    rel = np.einsum("nji,njk->nik", T[:-1, :3, :3], T[1:, :3, :3])  # R_k^T R_k+1
    w = 0.5 * np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], axis=1)
    angle = np.arctan2(np.linalg.norm(w, axis=1), 0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0))
    total = math.degrees(float(angle.sum()))
    if total < 1e-9:
        return None, None, total, None
    share = _shares(w)
    a = int(np.argmax(share))
    if total < TURN_MIN_TOTAL_DEG or share[a] < TURN_MIN_SHARE:
        return (float(share[0]), float(share[1]), float(share[2])), None, total, None
    return (float(share[0]), float(share[1]), float(share[2])), _AXES[a], total, {"z": "body", "y": "camera"}.get(
        _AXES[a])


def _normal(xyz: np.ndarray) -> tuple[tuple[float, float, float], str | None, float, str | None]:
    """Ground-normal evidence: (spread per world axis, m; least-spread axis or None; its ratio to the next; vote)."""
    s = np.std(xyz, axis=0) if len(xyz) else np.zeros(3)
    order = np.argsort(s)
    lo, mid, hi = (float(s[i]) for i in order)
    spread = (float(s[0]), float(s[1]), float(s[2]))
    if hi <= 0 or mid < PLANAR_MIN_RATIO * hi:
        return spread, None, math.nan, None  # a point or a line: no plane to speak of
    ratio = lo / mid
    if ratio > NORMAL_MAX_RATIO:
        return spread, None, ratio, None
    axis = _AXES[int(order[0])]
    return spread, axis, ratio, {"z": "body", "y": "camera"}.get(axis)


def _evidence_text(fwd_share: tuple[float, ...] | None, fwd_axis: str | None, turn_axis: str | None,
                   turn_deg: float, normal_axis: str | None, ratio: float) -> str:
    parts = []
    if fwd_share is not None:
        parts.append(f"moves along {fwd_axis} of its own frame ({max(fwd_share):.0%} of the motion)")
    else:
        parts.append("no forward axis (no orientation or no motion)")
    parts.append(f"turns about {turn_axis} ({turn_deg:.0f} deg in all)" if turn_axis
                 else f"no clear turn axis ({turn_deg:.0f} deg of rotation in all)")
    parts.append(f"spreads least along {normal_axis} ({ratio:.2f} of the next axis)" if normal_axis
                 else "no clear ground plane in its positions")
    return ", ".join(parts)


def detect_frame_poses(T: np.ndarray, *, fmt: str | None = None, path: str | Path | None = None,
                       has_orientation: bool = True) -> FrameDecision:
    """The convention of (N, 4, 4) world-from-pose transforms (see the module docstring). ``fmt`` the
    file's format ('kitti' defaults to camera; ENU formats are body), ``path`` names it in the reason.
    Without orientation only the positions' spread counts."""
    src = "" if path is None else str(path)
    if fmt in ENU_FORMATS:
        return FrameDecision("body", True, f"{fmt} positions are east/north/up", src, "format")
    T = np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)
    fwd_share, fwd_axis, fwd_vote = _forward(T) if has_orientation else (None, None, None)
    turn_share, turn_axis, turn_deg, turn_vote = _turn(T) if has_orientation else (None, None, 0.0, None)
    spread, normal_axis, ratio, normal_vote = _normal(T[:, :3, 3])
    votes = {"forward": fwd_vote, "turn": turn_vote, "normal": normal_vote}
    evidence = _evidence_text(fwd_share, fwd_axis, turn_axis, turn_deg, normal_axis, ratio)
    kinds = {v for v in votes.values() if v}
    n_votes = sum(v is not None for v in votes.values())
    if len(kinds) == 1:
        frame = kinds.pop()
        confident = fwd_vote is not None or n_votes >= 2 or ratio <= NORMAL_ALONE_RATIO
    else:
        frame = fwd_vote or "body"
        confident = False
        evidence += "; the evidence disagrees" if kinds else "; nothing points either way"
    by = "motion"
    if fmt == "kitti" and not (confident and frame == "body"):
        by = "motion" if confident else "default"
        if not confident:
            evidence += "; KITTI poses are camera-frame by convention"
        frame, confident = "camera", True
    info = dict(source=src, forward_share=fwd_share, forward_axis=fwd_axis, turn_share=turn_share,
                turn_axis=turn_axis, turn_total_deg=turn_deg, spread_m=spread, normal_axis=normal_axis, votes=votes)
    return FrameDecision(frame, confident, evidence, by=by, **info)  # type: ignore[arg-type]


class PoseTrajectory(Protocol):
    """What :func:`detect_frame` reads of a :class:`fusion.io.trajectory.Trajectory` (typed structurally
    so that this module imports nothing outside fusion.core and could live there)."""

    source: str

    @property
    def has_orientation(self) -> bool: ...

    def poses_se3(self) -> np.ndarray: ...


def detect_frame(traj: PoseTrajectory, *, fmt: str | None = None,
                 path: str | Path | None = None) -> FrameDecision:
    """The convention of a :class:`~fusion.io.trajectory.Trajectory` (see :func:`detect_frame_poses`);
    ``path`` defaults to the trajectory's source."""
    return detect_frame_poses(traj.poses_se3(), fmt=fmt, path=path if path is not None else (traj.source or None),
                              has_orientation=traj.has_orientation)
