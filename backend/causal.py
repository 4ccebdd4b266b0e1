"""What both causal estimators (backend.online's iSAM2 smoother, backend.ekf's filter) share: the input
buffers and the rule that ends the heading bootstrap."""

from __future__ import annotations

import math

import numpy as np

from backend import factors as fx
from fusion.core.config import BackendConfig
from fusion.core.types import AbsoluteFix, GpsFix

#: dead-reckoned path length (m) after which the start heading is trusted to the incremental solver
BOOTSTRAP_PATH_M = 30.0
#: ... or after this many frames (a stationary vehicle), so the bootstrap's cost stays bounded
BOOTSTRAP_MAX_FRAMES = 60
#: ... or as soon as the path passes BOOTSTRAP_MIN_PATH_M with the heading known to BOOTSTRAP_HEADING_SIGMA_DEG
BOOTSTRAP_MIN_PATH_M = 10.0
BOOTSTRAP_HEADING_SIGMA_DEG = 5.0


def bootstrap_done(path_m: float, n_frames: int, yaw_sigma_rad: float) -> bool:
    """Can the start heading be left to the incremental solver (see the module docstring)?"""
    if path_m > BOOTSTRAP_PATH_M or n_frames >= BOOTSTRAP_MAX_FRAMES:
        return True
    return path_m > BOOTSTRAP_MIN_PATH_M and yaw_sigma_rad < math.radians(BOOTSTRAP_HEADING_SIGMA_DEG)



class CausalInputs:
    """The input side both causal estimators share: ``add_gps`` / ``add_fix`` buffer measurements
    until ``add_frame`` takes those at or before the frame's time (the iSAM2 smoother also at
    ``flush_fixes``); the first measurement seen fixes the local ``origin`` (working CRS, m, rounded)
    that keeps gtsam's numbers small."""

    origin: np.ndarray | None
    cfg: BackendConfig
    _pending_gps: list[GpsFix]
    _pending_fixes: list[AbsoluteFix]
    _last_fix_t: float | None = None

    def add_gps(self, fix: GpsFix) -> None:
        """Buffer a GPS fix; it enters with the first frame at or after its time."""
        if self.origin is None:
            self.origin = np.round(fix.xy)
        self._pending_gps.append(fix)

    def add_fix(self, fix: AbsoluteFix) -> None:
        """Buffer a visual fix; it enters (gated) once its frame is in the estimator. Its covariance is
        scaled for the correlation with the previous fix's error (backend.factors.correlated_fix)."""
        if self.origin is None:
            self.origin = np.round(fix.xy)
        last, self._last_fix_t = self._last_fix_t, fix.t
        cfg = self.cfg
        self._pending_fixes.append(fx.correlated_fix(fix, None if last is None else abs(fix.t - last),
                                                     cfg.fix_error_corr, cfg.fix_error_corr_tau_s))
