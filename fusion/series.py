"""One sequence's per-frame positions from every source, as the reports and plots read them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SOURCES = ("gps", "fixes", "fused_offline", "fused_online")


@dataclass
class FrameSeries:
    """Per-frame arrays of one sequence (N frames). Positions (N, 2) metres in the working CRS, NaN
    where a source has no position; any source may be None (absent). ``fix_status`` (N,) strings,
    'ok' for a fix, else the reason there is none; sigmas (N, 2) metres (1-sigma x, y)."""

    name: str
    frame: np.ndarray
    t: np.ndarray
    truth_xy: np.ndarray | None = None
    gps_xy: np.ndarray | None = None
    fix_xy: np.ndarray | None = None
    fix_status: list[str] | None = None
    fused_offline_xy: np.ndarray | None = None
    fused_online_xy: np.ndarray | None = None
    fused_offline_sigma_xy: np.ndarray | None = None
    fused_online_sigma_xy: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.frame = np.asarray(self.frame, dtype=np.int64).reshape(-1)
        self.t = np.asarray(self.t, dtype=np.float64).reshape(-1)
        n = len(self.frame)
        if len(self.t) != n:
            raise ValueError(f"{self.name}: t has {len(self.t)} entries for {n} frames")
        for name in ("truth_xy", "gps_xy", "fix_xy", "fused_offline_xy", "fused_online_xy",
                     "fused_offline_sigma_xy", "fused_online_sigma_xy"):
            v = getattr(self, name)
            if v is not None:
                a = np.asarray(v, dtype=np.float64)
                if a.shape != (n, 2):
                    raise ValueError(f"{self.name}: {name} must be ({n}, 2), got {a.shape}")
                setattr(self, name, a)
        if self.fix_status is not None:
            if len(self.fix_status) != n:
                raise ValueError(f"{self.name}: fix_status has {len(self.fix_status)} entries for {n} frames")
            self.fix_status = [str(s) for s in self.fix_status]

    def __len__(self) -> int:
        return len(self.frame)

    def xy(self, source: str) -> np.ndarray | None:
        """Positions of ``source`` (one of :data:`SOURCES`) or None; fixes only where status is 'ok'."""
        if source == "gps":
            return self.gps_xy
        if source == "fused_offline":
            return self.fused_offline_xy
        if source == "fused_online":
            return self.fused_online_xy
        if source != "fixes":
            raise ValueError(f"unknown source {source!r}; expected one of {', '.join(SOURCES)}")
        if self.fix_xy is None:
            return None
        if self.fix_status is None:
            return self.fix_xy
        ok = np.array([s == "ok" for s in self.fix_status])
        return np.where(ok[:, None], self.fix_xy, np.nan)

    def has_fix(self) -> np.ndarray:
        """(N,) bool: a visual fix with a finite position."""
        xy = self.xy("fixes")
        return np.zeros(len(self), bool) if xy is None else np.all(np.isfinite(xy), axis=1)

    def errors(self, source: str) -> np.ndarray | None:
        """(N,) xy error of ``source`` against truth, metres; NaN where either is missing."""
        xy = self.xy(source)
        if xy is None or self.truth_xy is None:
            return None
        return np.hypot(*(xy - self.truth_xy).T)
