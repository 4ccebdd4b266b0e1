"""The simulated world's pieces: painted polygons, boxes (buildings, cars, poles), trees, paths and
roads, in local metres, and the geometry helpers that build them."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


# ---------------------------------------------------------------------------------------------
# records
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Polygon:
    """A painted ground polygon: ``xy`` (N, 2) local metres, ``material`` a palette key, ``layer``
    the draw order (higher on top)."""

    xy: np.ndarray
    material: str
    layer: int
    bbox: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @staticmethod
    def make(xy: np.ndarray, material: str, layer: int) -> Polygon:
        xy = np.asarray(xy, dtype=np.float64)
        return Polygon(xy, material, layer, (float(xy[:, 0].min()), float(xy[:, 1].min()),
                                             float(xy[:, 0].max()), float(xy[:, 1].max())))


@dataclass(frozen=True)
class Box:
    """An upright box: centre (cx, cy) local metres, heading ``yaw`` (rad, CCW from east, along
    ``length``), extents in metres, from ``z0`` to ``z1`` above the ground. ``kind``: building, car, pole,
    trunk. ``color``: BGR 0-255."""

    cx: float
    cy: float
    yaw: float
    length: float
    width: float
    z0: float
    z1: float
    kind: str
    color: tuple[float, float, float]

    def corners(self) -> np.ndarray:
        """(4, 2) footprint corners, local metres, counter-clockwise."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        hl, hw = self.length / 2, self.width / 2
        loc = np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]])
        return loc @ np.array([[c, s], [-s, c]]) + [self.cx, self.cy]


@dataclass(frozen=True)
class Tree:
    """A street tree: trunk at (cx, cy) local metres, crown a sphere of ``crown_r`` at ``crown_z``."""

    cx: float
    cy: float
    trunk_r: float
    crown_r: float
    crown_z: float


@dataclass
class Path2:
    """A polyline with arclength: ``xy`` (N, 2) local metres, ``s`` (N,) metres."""

    xy: np.ndarray
    s: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        self.xy = np.asarray(self.xy, dtype=np.float64)
        d = np.hypot(*np.diff(self.xy, axis=0).T)
        keep = np.concatenate([[True], d > 1e-9])
        self.xy = self.xy[keep]
        self.s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(self.xy, axis=0).T))])

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def at(self, s: np.ndarray | float) -> np.ndarray:
        """Points at arclength ``s`` (clipped to the path), (N, 2)."""
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=np.float64)), 0, self.length)
        return np.stack([np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1])], axis=1)

    def heading(self, s: np.ndarray | float, ds: float = 0.5) -> np.ndarray:
        """Tangent heading (rad, CCW from east) at ``s`` by a central difference over +-ds."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        a = self.at(s - ds)
        b = self.at(s + ds)
        return np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])


@dataclass
class Road:
    """A road: centreline ``path``, asphalt ``width_m``, sidewalk width; ``no_marking`` arclength
    intervals (featureless stretches) and ``gaps`` intervals (junction boxes) where no marking or
    curb line is painted."""

    path: Path2
    width_m: float
    sidewalk_m: float
    no_marking: list[tuple[float, float]] = field(default_factory=list)
    gaps: list[tuple[float, float]] = field(default_factory=list)
    on_route: bool = True

    def normal(self, s: np.ndarray) -> np.ndarray:
        h = self.path.heading(s)
        return np.stack([-np.sin(h), np.cos(h)], axis=1)  # left of the direction of travel


# ---------------------------------------------------------------------------------------------
# geometry helpers
# ---------------------------------------------------------------------------------------------
def ribbon(road: Road, s0: float, s1: float, off_a: float, off_b: float, step_m: float = 1.0) -> np.ndarray:
    """The polygon between lateral offsets ``off_a`` and ``off_b`` (m, left positive) of the road's
    centreline from arclength s0 to s1: (N, 2) local metres."""
    n = max(2, int(np.ceil((s1 - s0) / step_m)) + 1)
    s = np.linspace(s0, s1, n)
    c = road.path.at(s)
    nrm = road.normal(s)
    a = c + nrm * off_a
    b = c + nrm * off_b
    return np.concatenate([a, b[::-1]])


def subtract_intervals(intervals: list[tuple[float, float]], s0: float, s1: float) -> list[tuple[float, float]]:
    """[s0, s1] minus the union of ``intervals``."""
    out = [(s0, s1)]
    for a, b in intervals:
        nxt = []
        for lo, hi in out:
            if b <= lo or a >= hi:
                nxt.append((lo, hi))
                continue
            if a > lo:
                nxt.append((lo, a))
            if b < hi:
                nxt.append((b, hi))
        out = nxt
    return [(a, b) for a, b in out if b - a > 0.05]


def arc_points(p: np.ndarray, heading: float, radius: float, angle: float, step: float = 1.0) -> np.ndarray:
    """Points of a circular arc starting at ``p`` with ``heading``, turning ``angle`` rad (CCW
    positive) at ``radius`` m; excludes the start point."""
    n = max(2, int(np.ceil(abs(angle) * radius / step)))
    sign = np.sign(angle)
    centre = p + radius * np.array([-np.sin(heading), np.cos(heading)]) * sign
    a0 = heading - sign * np.pi / 2
    a = a0 + np.linspace(0, angle, n + 1)[1:]
    return centre + radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def smooth_path(xy: np.ndarray, sigma_m: float, step_m: float = 0.25) -> np.ndarray:
    """Resample a polyline at ``step_m`` and smooth it with a Gaussian of ``sigma_m`` along the
    arclength (ends held)."""
    p = Path2(xy)
    s = np.arange(0.0, p.length, step_m)
    pts = p.at(s)
    k = int(np.ceil(3 * sigma_m / step_m))
    if k < 1 or len(pts) < 2 * k + 2:
        return pts
    w = np.exp(-0.5 * (np.arange(-k, k + 1) * step_m / sigma_m) ** 2)
    w /= w.sum()
    pad = np.concatenate([np.repeat(pts[:1], k, 0), pts, np.repeat(pts[-1:], k, 0)])
    # extrapolate the ends linearly so that they are not pulled inwards
    d0 = pts[1] - pts[0]
    d1 = pts[-1] - pts[-2]
    pad[:k] = pts[0] - d0 * np.arange(k, 0, -1)[:, None]
    pad[-k:] = pts[-1] + d1 * np.arange(1, k + 1)[:, None]
    out = np.stack([np.convolve(pad[:, 0], w, mode="valid"), np.convolve(pad[:, 1], w, mode="valid")], axis=1)
    return out


def seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from points p (N, 2) to the segments a->b (M, 2): (N, M)."""
    ab = b - a
    L2 = np.maximum((ab ** 2).sum(1), 1e-12)
    ap = p[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab[None]).sum(2) / L2[None], 0, 1)
    q = a[None] + t[..., None] * ab[None]
    return np.hypot(*(p[:, None, :] - q).transpose(2, 0, 1))
