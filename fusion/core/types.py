"""The measurement records between the front end and the back end.

All positions are metres in the working CRS (a projected CRS, UTM by default): ``x`` easting,
``y`` northing. Headings (``yaw``) are radians, counter-clockwise from east (ENU). Covariances are
in the world (map) frame unless a docstring says otherwise. Times are seconds on the sequence
clock (64-bit floats: epochs may be Unix time).

The back end accepts only these types: a latitude/longitude never reaches it unconverted
(:class:`GeoPosition` is what loaders hold before conversion, and nothing downstream takes it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _as_cov(cov: object, n: int, name: str) -> np.ndarray:
    """A read-only symmetric positive-definite n x n covariance (n = 2 or 3), or ValueError.

    Positive definiteness by Sylvester's criterion (leading minors > 0), in plain floats: this runs
    once per record, and the back end makes one record per frame (50k frames in a long run)."""
    c = np.array(cov, dtype=np.float64)
    if c.shape != (n, n):
        raise ValueError(f"{name}: covariance must be {n}x{n}, got shape {c.shape}")
    v = c.tolist()
    flat = [x for row in v for x in row]
    if not all(math.isfinite(x) for x in flat):
        raise ValueError(f"{name}: covariance has non-finite entries")
    scale = max(1.0, max(abs(x) for x in flat))
    for i in range(n):
        for j in range(i + 1, n):
            if abs(v[i][j] - v[j][i]) > 1e-12 * scale:
                raise ValueError(f"{name}: covariance is not symmetric")
    c = 0.5 * (c + c.T)
    v = c.tolist()
    m1 = v[0][0]
    m2 = v[0][0] * v[1][1] - v[0][1] * v[1][0]
    ok = m1 > 0 and m2 > 0
    if ok and n == 3:
        ok = (
            v[0][0] * (v[1][1] * v[2][2] - v[1][2] * v[2][1])
            - v[0][1] * (v[1][0] * v[2][2] - v[1][2] * v[2][0])
            + v[0][2] * (v[1][0] * v[2][1] - v[1][1] * v[2][0])) > 0
    if not ok:
        raise ValueError(f"{name}: covariance is not positive definite")
    c.setflags(write=False)
    return c


@dataclass(frozen=True)
class GeoPosition:
    """A WGS84 position as read from a file. Convert with ``fusion.core.geodesy.WorkingFrame``."""

    t: float
    lat_deg: float
    lon_deg: float
    alt_m: float | None = None


@dataclass(frozen=True)
class GpsFix:
    """A GNSS position in the working CRS.

    ``sigma_m`` is the 1-sigma horizontal error per axis that the back end should assume (from the
    receiver's ``sigma_h`` where given, else the configured default); ``sigma_h_reported`` keeps the
    receiver's own figure (68 % radius), or NaN.
    """

    t: float
    x: float
    y: float
    sigma_m: float
    sigma_h_reported: float = float("nan")

    def __post_init__(self) -> None:
        if not (np.isfinite(self.t) and np.isfinite(self.x) and np.isfinite(self.y)):
            raise ValueError(f"GpsFix at t={self.t}: non-finite time or position")
        if not (self.sigma_m > 0 and np.isfinite(self.sigma_m)):
            raise ValueError(f"GpsFix at t={self.t}: sigma_m must be positive, got {self.sigma_m}")

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


@dataclass(frozen=True)
class FixQuality:
    """The evidence behind a visual fix (all optional, NaN/0 where a matcher has none)."""

    matches: int = 0
    inliers: int = 0
    residual_px: float = float("nan")
    score: float = float("nan")  # a matcher's own peak/confidence measure
    scale: float = float("nan")  # fitted BEV -> aerial scale (1 = metric agreement)
    yaw_rad: float = float("nan")  # heading implied by the fit


@dataclass(frozen=True)
class AbsoluteFix:
    """Where the front end says the camera's ground point stood, in the working CRS.

    ``cov`` is the 2x2 position covariance in m^2 (world frame, x east, y north).
    """

    frame: int
    t: float
    x: float
    y: float
    cov: np.ndarray
    quality: FixQuality = field(default_factory=FixQuality)

    def __post_init__(self) -> None:
        object.__setattr__(self, "cov", _as_cov(self.cov, 2, f"AbsoluteFix frame {self.frame}"))
        if not (np.isfinite(self.x) and np.isfinite(self.y)):
            raise ValueError(f"AbsoluteFix frame {self.frame}: non-finite position")

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


@dataclass(frozen=True)
class OdometryDelta:
    """Planar motion from frame ``frame_i`` to frame ``frame_j``, in the body frame of ``frame_i``.

    ``dx`` forward, ``dy`` left (m), ``dyaw`` counter-clockwise (rad). ``cov`` is 3x3 in the order
    (dx, dy, dyaw), the same order as gtsam's Pose2 tangent. ``source`` names the producer
    (``bev``, ``vo``, ``kiss-icp``, ``external``, ``sim``).
    """

    frame_i: int
    frame_j: int
    dx: float
    dy: float
    dyaw: float
    cov: np.ndarray
    source: str = "unknown"

    def __post_init__(self) -> None:
        object.__setattr__(self, "cov", _as_cov(self.cov, 3, f"OdometryDelta {self.frame_i}->{self.frame_j}"))
        if not all(np.isfinite(v) for v in (self.dx, self.dy, self.dyaw)):
            raise ValueError(f"OdometryDelta {self.frame_i}->{self.frame_j}: non-finite motion")


@dataclass(frozen=True)
class Estimate:
    """The back end's answer for one frame: position (working CRS, m), yaw (rad, CCW from east).

    ``cov`` is 3x3 over (x, y, yaw) in the world frame (x east, y north), m^2 and rad^2.
    """

    frame: int
    t: float
    x: float
    y: float
    yaw: float
    cov: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "cov", _as_cov(self.cov, 3, f"Estimate frame {self.frame}"))

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])

    @property
    def sigma_xy(self) -> tuple[float, float]:
        return float(np.sqrt(self.cov[0, 0])), float(np.sqrt(self.cov[1, 1]))


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi if isinstance(a, np.ndarray) else (a + np.pi) % (2 * np.pi) - np.pi


def gps_at(gps: list[GpsFix], t: float) -> tuple[np.ndarray, np.ndarray] | None:
    """GPS position interpolated at time ``t`` and its covariance (m^2), or None without GPS nearby.

    A GPS-only prior (fusion.pipeline cuts its windows around smoothed or predicted estimates instead;
    this and its ``heading_from_track`` are the baseline prior of benchmarks/bench_frontend.py), and
    the GPS displacement across repeated frames (fusion.repeats)."""
    if not gps:
        return None
    ts = np.array([g.t for g in gps])
    k = int(np.searchsorted(ts, t))
    if k == 0 or k == len(gps):
        g = gps[0] if k == 0 else gps[-1]
        dt = abs(g.t - t)
        if dt > 5.0:
            return None
        s = g.sigma_m + 1.5 * dt  # unknown motion beyond the track's ends
        return g.xy, np.eye(2) * s * s
    a, b = gps[k - 1], gps[k]
    w = (t - a.t) / (b.t - a.t)
    if b.t - a.t > 10.0:
        return None
    xy = (1 - w) * a.xy + w * b.xy
    s = (1 - w) * a.sigma_m + w * b.sigma_m
    return xy, np.eye(2) * s * s
