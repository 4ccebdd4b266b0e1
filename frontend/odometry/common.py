"""What every odometry source takes and returns, and the planar-pose helpers they share.

A source is fed frames one at a time (``push(frame) -> OdometryResult | None``; None for the first
frame) and keeps only what the next pair needs. A result has ``status`` "ok" and an
:class:`~fusion.core.types.OdometryDelta`, or another status that says why the pair could not be
registered (the back end then falls back on GPS for that step) and ``delta`` None.

Frames (see fusion/core/camera.py): body x forward (level), y left, z up, origin at the camera's
optical centre; the delta is the pose of frame j in the body frame of frame i.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fusion.core.config import OdometryConfig
from fusion.core.types import OdometryDelta, wrap_angle


@dataclass(frozen=True)
class OdometryFrame:
    """One frame's input. ``index``: row in frames.csv (KITTI pose files are indexed so);
    ``image``: HxW[x3] uint8 BGR; ``scan``: (N, >=3) LiDAR points in the LiDAR frame (m);
    ``pitch_rad``/``roll_rad``: the camera's per-frame angles (None: the mount's, else 0), and
    ``attitude_sigma_rad`` their 1-sigma (pitch, roll) where the calibrator gave them;
    ``ground``: this frame's ground features (frontend.ground.GroundKeypoints) where the calibrator has
    already found them, which the ``ground`` source then does not detect again; ``ground_pair``: their
    fit with the previous frame's (frontend.ground.GroundPair), which it does not fit again."""

    frame: int
    t: float
    index: int = -1
    image: np.ndarray | None = None
    scan: np.ndarray | None = None
    pitch_rad: float | None = None
    roll_rad: float | None = None
    attitude_sigma_rad: tuple[float, float] | None = None
    ground: Any = None
    ground_pair: Any = None


@dataclass(frozen=True)
class OdometryResult:
    """One pair's outcome: ``status`` "ok" with ``delta``, or a reason (``no-image``, ``few-matches``,
    ``few-inliers``, ``scale-mismatch``, ``no-pose``, ...) with ``delta`` None. ``inliers`` and
    ``residual`` (m for bev/kiss-icp, px for vo) are the fit's evidence, 0 / NaN where none."""

    frame_i: int
    frame_j: int
    status: str
    delta: OdometryDelta | None = None
    inliers: int = 0
    residual: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.status == "ok" and self.delta is not None


class OdometrySource(Protocol):
    name: str

    def push(self, frame: OdometryFrame) -> OdometryResult | None: ...

    def reset(self) -> None: ...


class PairwiseSource:
    """The streaming half every two-frame source shares: ``push`` keeps the previous frame's features
    and registers each new frame against them; ``register_pair`` registers any two frames.
    Subclasses give ``features(frame) -> tuple | None`` (None: no usable image; element 0 is the
    frame id) and ``register(features_i, features_j) -> OdometryResult``, and set ``self._prev = None``."""

    _prev: Any

    def features(self, frame: OdometryFrame) -> Any:
        raise NotImplementedError

    def note_motion(self, delta: OdometryDelta, dt: float, t_end: float | None = None) -> None:
        """The good step of the last pair, from whichever source of a fallback chain measured it
        (:class:`~frontend.odometry.FallbackOdometry`): a source that predicts its next pair (a
        constant-velocity guess) takes it, instead of its own last step, which may be many pairs old.
        ``t_end``: the time (s) of the step's last frame. Default: nothing to predict."""

    def register(self, fi: Any, fj: Any) -> OdometryResult:
        raise NotImplementedError

    def push(self, frame: OdometryFrame) -> OdometryResult | None:
        f = self.features(frame)
        prev = self._prev
        if f is not None:
            self._prev = f
        if prev is None:
            return None
        if f is None:
            return fail(prev[0], frame.frame, "no-image")
        return self.register(prev, f)

    def register_pair(self, a: OdometryFrame, b: OdometryFrame) -> OdometryResult:
        fa, fb = self._pair_features(a), self._pair_features(b)
        if fa is None or fb is None:
            return fail(a.frame, b.frame, "no-image")
        return self.register(fa, fb)

    def _pair_features(self, frame: OdometryFrame) -> Any:
        """``features(frame)``, remembering the last frame's: a fallback source asked for pair after
        pair (k-1, k), (k, k+1) detects each frame once, not twice."""
        last = getattr(self, "_pair_last", None)
        if last is not None and last[0] is frame:
            return last[1]
        f = self.features(frame)
        self._pair_last = (frame, f)
        return f


def fail(i: int, j: int, status: str, inliers: int = 0, residual: float = float("nan")) -> OdometryResult:
    return OdometryResult(int(i), int(j), status, None, int(inliers), float(residual))


def floor_cov(cfg: OdometryConfig, step_m: float) -> np.ndarray:
    """The covariance floor (dx, dy, dyaw) for a step of ``step_m`` metres (see OdometryConfig)."""
    s_xy = max(cfg.min_sigma_m, cfg.sigma_frac * step_m)
    s_yaw = np.deg2rad(cfg.sigma_yaw_deg + cfg.sigma_yaw_deg_per_m * step_m)
    return np.diag([s_xy**2, s_xy**2, s_yaw**2])


def make_delta(cfg: OdometryConfig, i: int, j: int, dx: float, dy: float, dyaw: float,
               fit_cov: np.ndarray | None, source: str) -> OdometryDelta:
    """An OdometryDelta with covariance = fit covariance (3x3, or None) + the floor, scaled by the
    source's ``sigma_scale`` factors."""
    cov = floor_cov(cfg, float(np.hypot(dx, dy)))
    if fit_cov is not None and np.all(np.isfinite(fit_cov)):
        c = 0.5 * (np.asarray(fit_cov, dtype=np.float64) + np.asarray(fit_cov, dtype=np.float64).T)
        w, v = np.linalg.eigh(c)
        cov = cov + (v * np.clip(w, 0.0, None)) @ v.T
    f = cfg.sigma_scale.get(source)
    if f is not None:  # the source's calibration (OdometryConfig.sigma_scale)
        cov = np.diag(f) @ cov @ np.diag(f)
    return OdometryDelta(int(i), int(j), float(dx), float(dy), float(wrap_angle(float(dyaw))), cov, source)


def planar_from_T(T_i_from_j: np.ndarray) -> tuple[float, float, float]:
    """4x4 rigid transform (frame j's pose in frame i, z up) -> planar (dx, dy, dyaw).

    The heading change is the yaw of the rotated x axis projected on the i frame's xy plane, so a
    small pitch/roll between the frames does not leak into it."""
    R = T_i_from_j[:3, :3]
    return float(T_i_from_j[0, 3]), float(T_i_from_j[1, 3]), float(np.arctan2(R[1, 0], R[0, 0]))


def T_from_planar(dx: float, dy: float, dyaw: float) -> np.ndarray:
    """Planar (dx, dy, dyaw) -> 3x3 homogeneous SE(2) matrix."""
    c, s = np.cos(dyaw), np.sin(dyaw)
    return np.array([[c, -s, dx], [s, c, dy], [0.0, 0.0, 1.0]])


def integrate(deltas: list[OdometryDelta], x0: float = 0.0, y0: float = 0.0,
              yaw0: float = 0.0) -> np.ndarray:
    """Chain deltas from a start pose (world x, y m, yaw rad) -> (len+1, 3) poses x, y, yaw."""
    out = [(x0, y0, yaw0)]
    x, y, yaw = x0, y0, yaw0
    for d in deltas:
        c, s = np.cos(yaw), np.sin(yaw)
        x, y = x + c * d.dx - s * d.dy, y + s * d.dx + c * d.dy
        yaw = float(wrap_angle(yaw + d.dyaw))
        out.append((x, y, yaw))
    return np.array(out)


def rigid_fit_2d(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation R (2x2) and translation t with dst ~ R @ src + t (Kabsch, no scale).

    src, dst: (N, 2) float, same unit."""
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    H = (src - cs).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs


def rigid_fit_cov(src: np.ndarray, dst: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, float]:
    """Gauss-Newton covariance of (tx, ty, theta) for dst = R src + t, with the residual variance
    estimated from the fit (m^2, m^2, rad^2), and the RMS residual (m)."""
    r = dst - (src @ R.T + t)
    n = len(src)
    dof = max(2 * n - 3, 1)
    var = float(np.sum(r * r) / dof)
    dR = np.array([[-R[1, 0], -R[0, 0]], [R[0, 0], -R[1, 0]]])  # dR/dtheta for R = [[c, -s], [s, c]]
    J = np.zeros((2 * n, 3))
    J[0::2, 0] = 1.0
    J[1::2, 1] = 1.0
    g = src @ dR.T
    J[0::2, 2] = g[:, 0]
    J[1::2, 2] = g[:, 1]
    cov = var * np.linalg.inv(J.T @ J)
    return cov, float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
