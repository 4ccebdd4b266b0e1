"""The camera height the fixes measure, and what a run does when it differs from sequence.yaml's.

Pass 3 measures each dense fix's BEV scale against the orthophoto (``calibration.estimate_height``,
frontend/height.py). A pooled height off the given one by more than ``calibration.height_min_change`` and 3 of
its sigmas means every fix sat ahead of or behind the camera (a 10 % error put set-like's fixes 1.3 m off).
Offline, the front end then runs again at the measured height (its calibration, odometry and fixes: the
odometry's gates are in metres too). Online (:class:`OnlineHeight`), the localizer switches to the measured
height and the camera odometry's translations are scaled with it from then on. The finding goes to
``metrics.json`` (``camera_height``) and the run's notes.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from fusion.core.types import OdometryDelta
from fusion.io.run import FrameStatus

#: odometry sources whose translation is metric through the camera height (not poses from a file or a
#: LiDAR, whose scale is their own)
CAMERA_SOURCES = ("ground", "bev", "vo")


def _scales(statuses: list[FrameStatus]) -> list[float]:
    return [float(s.fix.quality.scale) for s in statuses if s.fix is not None]


def scale_delta(d: OdometryDelta, s: float) -> OdometryDelta:
    """``d`` with its translation scaled by ``s`` (and the translation's covariance by s^2) where its source is
    a camera's; others unchanged."""
    if not str(d.source).startswith(CAMERA_SOURCES):
        return d
    J = np.diag([s, s, 1.0])
    return replace(d, dx=d.dx * s, dy=d.dy * s, cov=J @ np.asarray(d.cov) @ J)


def measured_height(cfg: Any, seq: Any, statuses: list[FrameStatus]) -> Any:
    """The pooled height (frontend.height.HeightEstimate) of pass 3's fixes, or None when
    ``calibration.estimate_height`` is off or too few fixes measured a scale."""
    from frontend.height import HeightEstimate

    if not cfg.calibration.estimate_height:
        return None
    return HeightEstimate.pool(float(seq.camera.height_m), _scales(statuses))


def with_camera_height(seq: Any, height_m: float) -> Any:
    """The sequence (a shallow copy) with its camera ``height_m`` up."""
    return replace(seq, meta=replace(seq.meta, camera=replace(seq.camera, height_m=float(height_m))))


def height_report(given_m: float, used: list[float], est: Any) -> tuple[dict[str, Any], str]:
    """(``camera_height`` for metrics.json, the run's note) after the front end ran again at the heights
    ``used``; ``est``: the last pass's measurement (or None: too few fixes), relative to ``used[-1]``."""
    from frontend.height import HeightEstimate

    final = (est if est is not None else HeightEstimate(given_m, used[-1], float("nan"), 0, 1.0)).rebased(given_m)
    d: dict[str, Any] = dict(final.as_dict(applied=True))
    d["passes_at_m"] = [round(h, 4) for h in used]
    sig = f" (+-{final.sigma_m:.2f} m)" if np.isfinite(final.sigma_m) else ""
    note = (f"camera height: the fixes measure {final.estimated_m:.2f} m{sig} where sequence.yaml says "
            f"{given_m:.2f} m; the front end ran again at {', '.join(f'{h:.2f}' for h in used)} m (put the "
            "measured height in sequence.yaml to save that)")
    return d, note


class OnlineHeight:
    """The causal height estimate of ``skyfix filter``: the fixes' scales pooled as they arrive; once the pool
    of at least ``min_frames`` has differed significantly from the height in use on ``confirm`` fixes in a
    row, the localizer switches to the estimate (at most ``max_switches`` times; later fixes are measured
    against the new height) and the camera odometry from then on is scaled with it. Frames before the switch
    keep what they had. (With 12 fixes, no confirmation and a floor of 0.7 % on the sigma, sim set-like seed
    13 switched to 2.04 m at its true 2.015 m.)"""

    def __init__(self, cfg: Any, given_m: float, *, min_frames: int = 20, confirm: int = 5,
                 max_switches: int = 2) -> None:
        self.enabled = bool(cfg.calibration.estimate_height)
        self.min_change = float(cfg.calibration.height_min_change)
        self.given_m = self.height_m = float(given_m)
        self.min_frames, self.confirm, self.max_switches = int(min_frames), int(confirm), int(max_switches)
        self.scales: list[float] = []  # measured against height_m, since the last switch
        self.streak = 0  # fixes in a row on which the pool differed significantly
        self.switches: list[int] = []  # the frames at which the height changed
        self.last: Any = None  # the pooled estimate that made the last switch

    def delta(self, d: OdometryDelta | None) -> OdometryDelta | None:
        return d if d is None or self.height_m == self.given_m else scale_delta(d, self.height_m / self.given_m)

    def observe(self, frame: int, fix: Any, fe: Any) -> None:
        """Take one fix's scale; switch ``fe.localizer`` to a significantly different pooled height."""
        from frontend.height import HeightEstimate

        if not self.enabled or fix is None or not math.isfinite(fix.quality.scale):
            return
        self.scales.append(float(fix.quality.scale))
        if len(self.scales) < self.min_frames or len(self.switches) >= self.max_switches:
            return
        est = HeightEstimate.pool(self.height_m, self.scales)
        self.streak = self.streak + 1 if est is not None and est.significant(self.min_change) else 0
        if est is not None and self.streak >= self.confirm:
            self.height_m, self.last, self.scales, self.streak = est.estimated_m, est, [], 0
            self.switches.append(int(frame))
            fe.localizer = fe.localizer.with_height(self.height_m)

    def result(self) -> tuple[dict[str, Any] | None, str | None]:
        """(``camera_height`` for metrics.json or None, a note or None)."""
        from frontend.height import HeightEstimate

        if not self.enabled:
            return None, None
        est = HeightEstimate.pool(self.height_m, self.scales)
        if est is None and self.last is None:
            return None, None
        if est is None:
            est = self.last
        d: dict[str, Any] = dict(est.rebased(self.given_m).as_dict(applied=bool(self.switches)))
        if not self.switches:
            return d, None
        d["switched_at_frames"] = self.switches
        return d, (f"camera height: the fixes measure {est.estimated_m:.2f} m (+-{est.sigma_m:.2f} m) where "
                   f"sequence.yaml says {self.given_m:.2f} m; from frame {self.switches[0]} on, fixes and camera "
                   f"odometry use {self.height_m:.2f} m (calibration.estimate_height)")
