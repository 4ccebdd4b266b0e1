"""Frames that repeat their predecessor (frontend.repeat): a standstill or a frozen camera, told apart by
the GPS.

Across repeated frames the vehicle either stood still (the GPS moved less than ``STANDSTILL_MAX_M``: the
pairs get zero-motion odometry) or the feed froze while it moved (no odometry and no visual fix from those
frames, and an integrity finding that names them). The run's other sources carry the frames either way.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fusion.core.types import GpsFix, OdometryDelta, gps_at
from fusion.io.sequence import Sequence

#: the status of a frame that repeats the previous one (frontend.repeat)
REPEATED = "repeated"
#: across repeated frames, a GPS displacement under this (m) is a standstill, beyond it a frozen camera
STANDSTILL_MAX_M = 4.0
#: the zero motion of a standstill: sigma (m, deg) of the pair
STANDSTILL_SIGMA_M = 0.02
STANDSTILL_SIGMA_DEG = 0.2


def _gps_moved(gps: list[GpsFix], t0: float, t1: float) -> float | None:
    """GPS displacement (m) between times t0 and t1 (interpolated; None without GPS around both)."""
    a, b = gps_at(gps, t0), gps_at(gps, t1)
    return None if a is None or b is None else float(np.hypot(*(b[0] - a[0])))


def _zero_motion(frame_i: int, frame_j: int) -> OdometryDelta:
    s, y = STANDSTILL_SIGMA_M, math.radians(STANDSTILL_SIGMA_DEG)
    return OdometryDelta(int(frame_i), int(frame_j), 0.0, 0.0, 0.0, np.diag([s * s, s * s, y * y]), "standstill")


def standstill_delta(seq: Sequence, gps: list[GpsFix], ref_row: int, row: int, prev_frame: int) -> OdometryDelta | None:
    """For a repeated frame (row ``row``, whose images have not changed since row ``ref_row``): zero
    motion from ``prev_frame`` when the GPS says the vehicle stood still since, else None (a frozen
    camera: no odometry from these frames). ``gps``: the fixes available so far (causal)."""
    t0, t1 = float(seq.frames.t[ref_row]), float(seq.frames.t[row])
    if not gps or gps[-1].t < t0 + min(t1 - t0, 1.0):
        return None  # no GPS since the images stopped changing yet: no evidence either way
    moved = _gps_moved(gps, t0, min(t1, gps[-1].t))
    if moved is None or moved > STANDSTILL_MAX_M:
        return None
    return _zero_motion(prev_frame, int(seq.frames.frame[row]))


def _repeated_stretches(attitudes: list[Any]) -> list[tuple[int, int]]:
    """(first, last) rows of each run of repeated frames."""
    out: list[tuple[int, int]] = []
    for k, a in enumerate(attitudes):
        if a.status == REPEATED:
            if out and out[-1][1] == k - 1:
                out[-1] = (out[-1][0], k)
            else:
                out.append((k, k))
    return out


def frozen_camera_findings(seq: Sequence, attitudes: list[Any], gps: list[GpsFix], deltas: list[OdometryDelta]
                           ) -> tuple[list[OdometryDelta], list[Any]]:
    """Zero motion across the repeated frames of a standstill (the GPS moved less than ``STANDSTILL_MAX_M``
    over the run of repeated frames); for a frozen camera (it moved more) an integrity finding instead.
    Returns (the standstill deltas not already in ``deltas``, the findings)."""
    from backend.screen import Finding

    fids = seq.frames.frame
    have = {(d.frame_i, d.frame_j) for d in deltas}
    zero: list[OdometryDelta] = []
    found = []
    for a, b in _repeated_stretches(attitudes):
        ref = max(a - 1, 0)
        moved = _gps_moved(gps, float(seq.frames.t[ref]), float(seq.frames.t[b]))
        if moved is not None and moved <= STANDSTILL_MAX_M:
            zero += [_zero_motion(int(fids[k - 1]), int(fids[k])) for k in range(max(a, 1), b + 1)
                     if (int(fids[k - 1]), int(fids[k])) not in have]
            continue
        found.append(Finding("camera", int(fids[a]), int(fids[b]), "no odometry or visual fixes",
                             f"{b - a + 1} frames repeat frame {int(fids[ref])}'s image while the GPS moved "
                             + ("an unknown distance" if moved is None else f"{moved:.0f} m"), b - a + 1,
                             against="GPS"))
    return zero, found
