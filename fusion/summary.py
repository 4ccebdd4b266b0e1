"""What a run did (:class:`RunSummary`): its frames' statuses, odometry, estimates, notes and timings."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fusion.core.types import Estimate, OdometryDelta
from fusion.io.run import FrameStatus


@dataclass
class RunSummary:
    """What a run did, in figures (printed by the CLI as a few lines)."""

    out: Path
    mode: str
    n_frames: int
    statuses: list[FrameStatus] = field(default_factory=list)
    odometry: list[OdometryDelta] = field(default_factory=list)
    estimates: list[Estimate] = field(default_factory=list)
    latency_s: np.ndarray | None = None
    metrics: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    resumed_steps: int = 0
    #: the back end's integrity report (backend.integrity.IntegrityReport), where the run fused anything
    integrity: Any = None
    #: the camera height the fixes measured (fusion.camera_height), where it was estimated
    camera_height: dict[str, Any] | None = None

    @property
    def n_fixes(self) -> int:
        return sum(1 for s in self.statuses if s.status == "ok")

    def diagnostics(self) -> list[str]:
        """Plain-language notes where a reason dominates (a user's data problem, not the method's)."""
        c = Counter(s.status for s in self.statuses)
        n = max(self.n_frames, 1)
        out = []
        if c.get("no-aerial", 0) > 0.5 * n:
            out.append(f"{c['no-aerial']} of {self.n_frames} frames have their GPS prior outside the orthophoto "
                       "(or over its nodata): check that aerial.tif covers the track and that its CRS is right")
        if c.get("bad-image", 0):
            out.append(f"{c['bad-image']} frame(s) had an unreadable image; they were localised by GPS and "
                       "odometry only")
        if c.get("no-prior", 0) > 0.5 * n:
            out.append(f"{c['no-prior']} of {self.n_frames} frames had no GPS prior near their time")
        return out

    def summary(self) -> str:
        lines = [f"{self.mode}: {self.n_frames} frames -> {self.out}"]
        if self.statuses:
            c = Counter(s.status for s in self.statuses)
            reasons = ", ".join(f"{k} {v}" for k, v in sorted(c.items(), key=lambda kv: -kv[1]) if k != "ok")
            lines.append(f"  visual fixes: {self.n_fixes}/{self.n_frames} frames "
                         f"({100.0 * self.n_fixes / max(self.n_frames, 1):.1f} %)" + (f"; no fix: {reasons}"
                                                                                       if reasons else ""))
        if self.odometry or self.statuses:
            lines.append(f"  odometry: {len(self.odometry)}/{max(self.n_frames - 1, 0)} frame pairs")
        if self.estimates:
            lines.append(f"  localised: {len(self.estimates)}/{self.n_frames} frames")
        if self.latency_s is not None and len(self.latency_s):
            lat = 1e3 * np.asarray(self.latency_s)
            lines.append(f"  latency per frame: mean {lat.mean():.2f} ms, p99 {np.percentile(lat, 99):.2f} ms")
        if self.metrics:
            for k, v in self.metrics.items():
                if isinstance(v, dict) and "value" in v:
                    lines.append(f"  {k}: {v['value']:.3f} {v.get('unit', '')}")
        if self.integrity is not None:
            for v in self.integrity.verdict:
                lines.append(f"  integrity: {v}")
        for n in self.notes + self.diagnostics():
            lines.append(f"  note: {n}")
        return "\n".join(lines)
