"""The simulated world: a procedurally generated road corridor in a real UTM zone.

Geometry is held in *local* metres relative to ``World.origin_xy`` (the map position, in the working
CRS, of local (0, 0)); the origin has realistic large eastings/northings (EPSG:32632 near Munich), so
every conversion to map coordinates is done in float64 and image-space work in float32 uses local
offsets only. Local x is east, y north, like the map.

What the world holds:

- ``roads``: straight and curved road centrelines (:class:`Road`), joined at junctions where the
  route turns (4-way: each road is extended past the junction by a stub) or crosses a side road;
- ``polygons``: everything painted on the ground, in draw order (sidewalks, curbs, asphalt, asphalt
  patches, manholes, lane markings: dashed centre lines, solid edge lines, stop lines, zebra
  crossings), in local metres; some stretches of road carry no markings at all (featureless road);
- ``buildings`` (with street lights and sign posts, ``kind`` 'pole'), ``cars`` (parked where the
  ground camera sees them) and ``cars_aerial`` (parked where the aerial photo saw them: some moved,
  some gone), all :class:`Box`; ``trees`` (trunk and crown; crowns overhang the road);
- ``drive``: the path the vehicle follows (right lane, corners rounded), with its arclength.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

#: default origin of local (0, 0) in EPSG:32632 (Munich-Pasing, roughly); the world adds a random offset
DEFAULT_CRS = "EPSG:32632"
DEFAULT_ORIGIN_XY = (683_517.0, 5_334_187.0)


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


@dataclass
class World:
    """The generated world (see the module docstring). All geometry in local metres."""

    crs: str
    origin_xy: tuple[float, float]
    roads: list[Road]
    polygons: list[Polygon]
    buildings: list[Box]
    cars: list[Box]
    cars_aerial: list[Box]
    trees: list[Tree]
    drive: Path2
    junction_s: list[float]
    stop_s: list[float]
    turn_s: list[float]
    urban: np.ndarray  # (M, 2): drive arclength s, urban-canyon factor 0..1 (building density)
    seed: int
    markers: list[tuple[float, float, float]] = field(default_factory=list)  # local x, y, radius (test targets)

    # --- map <-> local ------------------------------------------------------------------------
    def to_local(self, x_map: np.ndarray, y_map: np.ndarray) -> np.ndarray:
        """Map (working CRS) metres -> (N, 2) local metres (float64)."""
        return np.stack([np.asarray(x_map, dtype=np.float64) - self.origin_xy[0],
                         np.asarray(y_map, dtype=np.float64) - self.origin_xy[1]], axis=-1)

    def to_map(self, xy_local: np.ndarray) -> np.ndarray:
        """(N, 2) local metres -> (N, 2) map metres (float64)."""
        return np.asarray(xy_local, dtype=np.float64) + np.asarray(self.origin_xy, dtype=np.float64)

    def bounds_local(self, margin_m: float = 30.0) -> tuple[float, float, float, float]:
        pts = np.concatenate([r.path.xy for r in self.roads])
        return (float(pts[:, 0].min() - margin_m), float(pts[:, 1].min() - margin_m),
                float(pts[:, 0].max() + margin_m), float(pts[:, 1].max() + margin_m))

    def add_marker(self, x_map: float, y_map: float, radius_m: float = 0.15) -> None:
        """A test target at map (x, y): a white disc of ``radius_m`` on a black square (6x the radius
        wide), painted on top of everything in both renditions. Add markers before building a
        renderer or painter: they read the world's items once."""
        lx, ly = self.to_local(np.array([x_map]), np.array([y_map]))[0]
        self.markers.append((float(lx), float(ly), float(radius_m)))

    def urban_at(self, s: np.ndarray) -> np.ndarray:
        return np.interp(s, self.urban[:, 0], self.urban[:, 1])

    @classmethod
    def generate(cls, preset: object, rng: np.random.Generator | int) -> World:
        """A new world for ``preset`` (a name in ``fusion.sim.PRESETS`` or a
        :class:`fusion.sim.presets.SimPreset`; its route length and style, road widths, urban share,
        featureless share and ``crs`` are read), randomised by ``rng`` (a Generator or a seed)."""
        from fusion.sim.presets import SimPreset, get_preset

        pr = get_preset(preset) if isinstance(preset, str) else preset
        if not isinstance(pr, SimPreset):
            raise TypeError(f"preset must be a preset name or a SimPreset, got {type(preset).__name__}")
        return _generate(pr, rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng))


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


def _subtract(intervals: list[tuple[float, float]], s0: float, s1: float) -> list[tuple[float, float]]:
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


def _arc_points(p: np.ndarray, heading: float, radius: float, angle: float, step: float = 1.0) -> np.ndarray:
    """Points of a circular arc starting at ``p`` with ``heading``, turning ``angle`` rad (CCW
    positive) at ``radius`` m; excludes the start point."""
    n = max(2, int(np.ceil(abs(angle) * radius / step)))
    sign = np.sign(angle)
    centre = p + radius * np.array([-np.sin(heading), np.cos(heading)]) * sign
    a0 = heading - sign * np.pi / 2
    a = a0 + np.linspace(0, angle, n + 1)[1:]
    return centre + radius * np.stack([np.cos(a), np.sin(a)], axis=1)


def _smooth_path(xy: np.ndarray, sigma_m: float, step_m: float = 0.25) -> np.ndarray:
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


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances from points p (N, 2) to the segments a->b (M, 2): (N, M)."""
    ab = b - a
    L2 = np.maximum((ab ** 2).sum(1), 1e-12)
    ap = p[:, None, :] - a[None, :, :]
    t = np.clip((ap * ab[None]).sum(2) / L2[None], 0, 1)
    q = a[None] + t[..., None] * ab[None]
    return np.hypot(*(p[:, None, :] - q).transpose(2, 0, 1))


# ---------------------------------------------------------------------------------------------
# the generator
# ---------------------------------------------------------------------------------------------
def _plan_route(preset: object, rng: np.random.Generator) -> tuple[list[np.ndarray], list[str]]:
    """Legs of the route centreline (each an (N, 2) polyline in local metres) and, per junction
    between leg k and k+1, 'turn'. Through-junctions are added inside legs later."""
    L_total = float(preset.route_length_m)  # type: ignore[attr-defined]
    style = preset.route_style  # type: ignore[attr-defined]
    heading = float(rng.uniform(-np.pi, np.pi))
    p = np.zeros(2)
    legs: list[np.ndarray] = []
    done = 0.0
    k = 0
    turn_sign = float(rng.choice([-1.0, 1.0]))
    while done < L_total:
        pts = [p.copy()]
        if style == "serpentine":
            leg_len = 320.0 if k % 2 == 0 else 70.0
            if k % 2 == 0:
                # a long leg with a gentle S-curve
                a = rng.uniform(60, 100)
                pts.append(p + a * np.array([np.cos(heading), np.sin(heading)]))
                ang = np.deg2rad(rng.uniform(8, 15)) * rng.choice([-1, 1])
                arc1 = _arc_points(pts[-1], heading, 120.0, ang)
                arc2 = _arc_points(arc1[-1], heading + ang, 120.0, -ang)
                pts.extend(arc1)
                pts.extend(arc2)
                rest = leg_len - a - 2 * abs(ang) * 120.0
                q = arc2[-1] + max(rest, 20.0) * np.array([np.cos(heading), np.sin(heading)])
                pts.append(q)
            else:
                pts.append(p + leg_len * np.array([np.cos(heading), np.sin(heading)]))
            sign = turn_sign if (k // 2) % 2 == 0 else -turn_sign
        else:
            h = heading
            cur = p.copy()
            if k == 0:  # the first turn comes early enough for short sequences to contain it
                leg_len = float(np.clip(rng.uniform(0.2, 0.32) * L_total, 40.0, 140.0))
            else:
                leg_len = float(min(rng.uniform(70, 140), max(L_total - done + 10.0, 45.0)))
            a = leg_len * rng.uniform(0.25, 0.5)
            cur = cur + a * np.array([np.cos(h), np.sin(h)])
            pts.append(cur)
            if rng.random() < 0.8:
                radius = float(rng.uniform(45, 110))
                ang = min(np.deg2rad(rng.uniform(15, 35)), 0.35 * leg_len / radius) * rng.choice([-1, 1])
                arc = _arc_points(cur, h, radius, ang)
                pts.extend(arc)
                cur = arc[-1]
                h += ang
            b = max(leg_len - Path2(np.array(pts)).length, 25.0)
            cur = cur + b * np.array([np.cos(h), np.sin(h)])
            pts.append(cur)
            heading = h
            sign = float(rng.choice([-1.0, 1.0]))
        leg = np.array(pts)
        legs.append(leg)
        done += Path2(leg).length
        p = leg[-1]
        d = leg[-1] - leg[-2]
        heading = float(np.arctan2(d[1], d[0])) + sign * np.pi / 2
        k += 1
    return legs, ["turn"] * (len(legs) - 1)


def _route_ok(legs: list[np.ndarray], clearance_m: float) -> bool:
    """No two non-adjacent legs (with their 30 m stubs) come closer than ``clearance_m``."""
    paths = [Path2(leg) for leg in legs]
    samples = [p.at(np.arange(0, p.length, 2.0)) for p in paths]
    for i in range(len(legs)):
        for j in range(i + 2, len(legs)):
            d = _seg_dist(samples[i], legs[j][:-1], legs[j][1:]).min()
            if d < clearance_m:
                return False
    return True


def _generate(preset: object, rng: np.random.Generator) -> World:
    pr = preset
    for _attempt in range(50):
        legs, _ = _plan_route(pr, rng)
        if _route_ok(legs, 40.0):
            break
    else:  # pragma: no cover - the planner practically never fails 50 times
        raise RuntimeError("could not plan a non-self-intersecting route")
    w_lo, w_hi = pr.road_width_m  # type: ignore[attr-defined]
    stub_m = 35.0
    roads: list[Road] = []
    widths = [float(rng.uniform(w_lo, w_hi)) for _ in legs]
    sw_lo, sw_hi = getattr(pr, "sidewalk_m", (2.0, 3.5))
    sidewalks = [float(rng.uniform(sw_lo, sw_hi)) for _ in legs]
    for k, leg in enumerate(legs):
        xy = leg.copy()
        # extend past the junctions: a stub behind the start and one beyond the end (4-way junctions)
        if k > 0:
            d = xy[1] - xy[0]
            xy = np.concatenate([[xy[0] - stub_m * d / np.linalg.norm(d)], xy])
        if k < len(legs) - 1:
            d = xy[-1] - xy[-2]
            xy = np.concatenate([xy, [xy[-1] + stub_m * d / np.linalg.norm(d)]])
        else:
            d = xy[-1] - xy[-2]
            xy = np.concatenate([xy, [xy[-1] + 40.0 * d / np.linalg.norm(d)]])
        if k == 0:
            d = xy[1] - xy[0]
            xy = np.concatenate([[xy[0] - 40.0 * d / np.linalg.norm(d)], xy])
        roads.append(Road(Path2(xy), widths[k], sidewalks[k]))

    # --- the drive path: centreline of the route, offset into the right lane, corners rounded ---
    route_xy = np.concatenate([legs[0]] + [leg[1:] for leg in legs[1:]])
    # start 25 m before the first leg, end 30 m after the last one (on the extensions)
    d0 = legs[0][1] - legs[0][0]
    d1 = legs[-1][-1] - legs[-1][-2]
    route_xy = np.concatenate([[legs[0][0] - 25.0 * d0 / np.linalg.norm(d0)], route_xy,
                               [legs[-1][-1] + 30.0 * d1 / np.linalg.norm(d1)]])
    centre = Path2(_smooth_path(route_xy, 3.0))
    s_c = centre.s
    h_c = centre.heading(s_c, 1.0)
    lane_off = np.interp(s_c, *_lane_offsets(legs, widths, centre, pr))
    drive_xy = centre.xy + np.stack([-np.sin(h_c), np.cos(h_c)], axis=1) * lane_off[:, None]
    drive = Path2(_smooth_path(drive_xy, 1.5))

    # junction positions along the drive path
    turn_pts = [leg[-1] for leg in legs[:-1]]
    turn_s = [float(_nearest_s(drive, q)) for q in turn_pts]

    # --- through-junctions (side streets) on long straight stretches, with markings gaps ---
    side_roads: list[Road] = []
    junction_pts: list[tuple[int, float]] = []  # (road index, s on that road)
    for k, road in enumerate(roads):
        L = road.path.length
        cand = rng.uniform(0.3, 0.7) * L
        if L > 110 and rng.random() < 0.7:
            c = road.path.at(cand)[0]
            h = road.path.heading(cand)[0]
            nrm = np.array([-np.sin(h), np.cos(h)])
            # do not put a side street near this road's own ends (the turn junctions)
            if min(cand, L - cand) > 50:
                xy = np.array([c - nrm * 40.0, c + nrm * 40.0])
                side = Road(Path2(xy), float(rng.uniform(w_lo - 1, w_lo + 0.5)), float(rng.uniform(1.8, 3.0)),
                            on_route=False)
                # keep it off the other roads
                ok = True
                for j, other in enumerate(roads):
                    if j == k:
                        continue
                    if _seg_dist(side.path.at(np.arange(0, 80.1, 2.0)), other.path.xy[:-1], other.path.xy[1:]).min() \
                            < other.width_m / 2 + other.sidewalk_m + 15:
                        ok = False
                if ok:
                    side_roads.append(side)
                    junction_pts.append((k, cand))
    # the turn junctions, in road coordinates
    for k in range(len(legs) - 1):
        j = legs[k][-1]
        junction_pts.append((k, float(_nearest_s(roads[k].path, j))))
        junction_pts.append((k + 1, float(_nearest_s(roads[k + 1].path, j))))
    all_roads = roads + side_roads

    # gaps (junction boxes) on every road: where another road crosses it
    for road in all_roads:
        samples = np.arange(0.0, road.path.length, 1.0)
        pts = road.path.at(samples)
        for other in all_roads:
            if other is road:
                continue
            d = _seg_dist(pts, other.path.xy[:-1], other.path.xy[1:]).min(axis=1)
            inside = d < other.width_m / 2 + other.sidewalk_m * 0.0 + 0.8
            if inside.any():
                idx = np.nonzero(inside)[0]
                # split into runs
                runs = np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1)
                for r in runs:
                    road.gaps.append((float(samples[r[0]] - 1.0), float(samples[r[-1]] + 1.0)))

    # featureless stretches: a share of each route road carries no marking at all
    for road in roads:
        L = road.path.length
        if L > 80 and rng.random() < float(pr.featureless_prob):  # type: ignore[attr-defined]
            # a stretch clear of junctions (a junction keeps its stop line and crossing markings)
            for _ in range(10):
                a = float(rng.uniform(0.1, 0.6) * L)
                b = min(L - 20, a + float(rng.uniform(25, 55)))
                if b - a > 20 and all(b < g0 - 15 or a > g1 + 15 for g0, g1 in road.gaps):
                    road.no_marking.append((a, b))
                    break

    polygons: list[Polygon] = []
    stop_s_drive: list[float] = []
    for road in all_roads:
        polygons.extend(_road_polygons(road, rng))
    # stop lines and zebra crossings on the route's approaches to junctions
    for k, sj in junction_pts:
        road = roads[k]
        if not road.on_route:
            continue
        # approach direction: only the approach before the junction (lower s) if the drive goes that way
        for gap in road.gaps:
            if gap[0] <= sj <= gap[1]:
                s_edge = gap[0]
                break
        else:
            continue
        w = road.width_m
        if rng.random() < 0.6 and s_edge > 12:
            zs0, zs1 = s_edge - 4.0, s_edge - 1.0
            for off in np.arange(-w / 2 + 0.6, w / 2 - 0.6, 1.0):
                polygons.append(Polygon.make(ribbon(road, zs0, zs1, off, off + 0.5, 0.5), "marking", 6))
            s_stop = zs0 - 1.5
        else:
            s_stop = s_edge - 1.5
        if s_stop > 5:
            polygons.append(Polygon.make(ribbon(road, s_stop - 0.4, s_stop, -w / 2 + 0.3, 0.0, 0.5), "marking", 6))
            # a stop for the drive only where it passes this stop line in the road's direction
            p = road.path.at(s_stop)[0]
            sd = _nearest_s(drive, p)
            dist = float(np.hypot(*(drive.at(sd)[0] - p)))
            dh = float(np.angle(np.exp(1j * (drive.heading(sd)[0] - road.path.heading(s_stop)[0]))))
            if dist < w / 2 and abs(dh) < np.deg2rad(30):
                stop_s_drive.append(float(sd))
    for road in roads:
        L = road.path.length
        if L > 90 and rng.random() < 0.5:
            zs = float(rng.uniform(0.2, 0.8) * L)
            if all(not (g0 - 15 < zs < g1 + 15) for g0, g1 in road.gaps + road.no_marking):
                w = road.width_m
                for off in np.arange(-w / 2 + 0.6, w / 2 - 0.6, 1.0):
                    polygons.append(Polygon.make(ribbon(road, zs, zs + 3.0, off, off + 0.5, 0.5), "marking", 6))

    # --- buildings, parked cars, trees ---
    occ = _Occupancy(all_roads)
    buildings, urban = _place_buildings(all_roads, drive, occ, rng, float(pr.urban_share),  # type: ignore[attr-defined]
                                        _pair(getattr(pr, "building_setback_m", (0.5, 4.0))),
                                        bool(getattr(pr, "flush_facades", False)))
    cars, spots = _place_cars(all_roads, rng)
    cars_aerial = _shuffle_cars(cars, spots, rng)
    trees = _place_trees(all_roads, occ, rng, float(getattr(pr, "tree_share", 0.4)))
    buildings += _place_poles(all_roads, trees, rng)
    polygons.sort(key=lambda p: p.layer)
    junction_drive = sorted(set(turn_s) | {float(_nearest_s(drive, roads[k].path.at(s)[0])) for k, s in junction_pts})
    seed = int(rng.integers(0, 2**31 - 1))
    ox = DEFAULT_ORIGIN_XY[0] + float(rng.uniform(-3000, 3000))
    oy = DEFAULT_ORIGIN_XY[1] + float(rng.uniform(-3000, 3000))
    return World(str(pr.crs), (ox, oy), all_roads, polygons, buildings, cars, cars_aerial,  # type: ignore[attr-defined]
                 trees, drive, junction_drive, sorted(stop_s_drive), turn_s, urban, seed)


def _nearest_s(path: Path2, q: np.ndarray) -> float:
    d = np.hypot(path.xy[:, 0] - q[0], path.xy[:, 1] - q[1])
    return float(path.s[int(np.argmin(d))])


def _lane_offsets(legs: list[np.ndarray], widths: list[float], centre: Path2, pr: object) -> tuple[np.ndarray, np.ndarray]:
    """(s, lateral offset) samples of the drive path relative to the route centreline (right lane:
    negative). A bike rides nearer the edge than a car."""
    s_out = []
    o_out = []
    frac = float(pr.lane_frac)  # type: ignore[attr-defined]
    start = 0.0
    for leg, w in zip(legs, widths, strict=True):
        L = Path2(leg).length
        # keep clear of cars parked along the right edge (their inner side is w/2 - 1.95 m out)
        off = -min(frac * w / 2, w / 2 - 3.0)
        s_out += [start, start + L]
        o_out += [off, off]
        start += L
    s = np.array(s_out) + 25.0
    o = np.array(o_out)
    return np.concatenate([[0.0], s, [centre.length]]), np.concatenate([[o[0]], o, [o[-1]]])


def _road_polygons(road: Road, rng: np.random.Generator) -> list[Polygon]:
    L = road.path.length
    w = road.width_m
    sw = road.sidewalk_m
    out: list[Polygon] = []
    chunk = 20.0
    edges = np.arange(0.0, L, chunk).tolist() + [L]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        out.append(Polygon.make(ribbon(road, a, b + 0.05, -w / 2 - sw, w / 2 + sw), "sidewalk", 1))
        out.append(Polygon.make(ribbon(road, a, b + 0.05, -w / 2 - 0.18, w / 2 + 0.18), "curb", 2))
        out.append(Polygon.make(ribbon(road, a, b + 0.05, -w / 2, w / 2), "asphalt", 3))
    # asphalt patches and manholes: features that survive on unmarked stretches, too
    n_patch = rng.poisson(L / 60.0)
    for _ in range(n_patch):
        s0 = float(rng.uniform(0, max(L - 6, 1)))
        o0 = float(rng.uniform(-w / 2 + 0.5, w / 2 - 2.0))
        out.append(Polygon.make(ribbon(road, s0, s0 + float(rng.uniform(1.5, 6)), o0, o0 + float(rng.uniform(0.8, 2.5)),
                                       0.5), str(rng.choice(["patch_dark", "patch_light"])), 4))
    n_man = rng.poisson(L / 45.0)
    for _ in range(n_man):
        s0 = float(rng.uniform(0, L))
        o0 = float(rng.uniform(-w / 2 + 0.8, w / 2 - 0.8))
        c = road.path.at(s0)[0] + road.normal(np.array([s0]))[0] * o0
        a = np.linspace(0, 2 * np.pi, 20, endpoint=False)
        out.append(Polygon.make(c + 0.32 * np.stack([np.cos(a), np.sin(a)], 1), "manhole", 5))
    # markings: centre dashes, solid edge lines, not in junction boxes or featureless stretches
    blocked = road.gaps + road.no_marking
    for s0, s1 in _subtract(blocked, 0.0, L):
        # centre line: 3 m dashes, 6 m gaps, phase tied to the arclength
        dash, gap = 3.0, 6.0
        k0 = int(np.floor(s0 / (dash + gap)))
        k1 = int(np.ceil(s1 / (dash + gap)))
        for k in range(k0, k1 + 1):
            a = max(s0, k * (dash + gap))
            b = min(s1, k * (dash + gap) + dash)
            if b - a > 0.3:
                out.append(Polygon.make(ribbon(road, a, b, -0.06, 0.06, 0.5), "marking", 6))
        for side in (-1, 1):
            o = side * (w / 2 - 0.3)
            for a in np.arange(s0, s1, 10.0):
                b = min(s1, a + 10.05)
                if b - a > 0.3:
                    out.append(Polygon.make(ribbon(road, a, b, o - 0.075, o + 0.075, 0.5), "marking", 6))
    return out


class _Occupancy:
    """A 1 m occupancy grid of the corridor: roads, sidewalks and placed objects."""

    def __init__(self, roads: list[Road]) -> None:
        pts = np.concatenate([r.path.xy for r in roads])
        self.x0 = float(pts[:, 0].min() - 60)
        self.y0 = float(pts[:, 1].min() - 60)
        self.w = int(pts[:, 0].max() - self.x0 + 60)
        self.h = int(pts[:, 1].max() - self.y0 + 60)
        self.grid = np.zeros((self.h, self.w), np.uint8)
        for r in roads:
            poly = ribbon(r, 0, r.path.length, -r.width_m / 2 - r.sidewalk_m - 0.5, r.width_m / 2 + r.sidewalk_m + 0.5,
                          2.0)
            self.fill(poly)

    def _window(self, xy: np.ndarray) -> tuple[np.ndarray, slice, slice]:
        px = (xy - [self.x0, self.y0])
        c0 = max(int(np.floor(px[:, 0].min())) - 1, 0)
        r0 = max(int(np.floor(px[:, 1].min())) - 1, 0)
        c1 = min(int(np.ceil(px[:, 0].max())) + 2, self.w)
        r1 = min(int(np.ceil(px[:, 1].max())) + 2, self.h)
        pts = np.round((px - [c0, r0]) * 4).astype(np.int32)  # 2 fractional bits
        return pts, slice(r0, max(r1, r0)), slice(c0, max(c1, c0))

    def fill(self, xy: np.ndarray) -> None:
        pts, rs, cs = self._window(xy)
        sub = self.grid[rs, cs]
        if sub.size:
            cv2.fillPoly(sub, [pts], 1, lineType=cv2.LINE_8, shift=2)

    def free(self, xy: np.ndarray) -> bool:
        pts, rs, cs = self._window(xy)
        sub = self.grid[rs, cs]
        if not sub.size:
            return False
        m = np.zeros_like(sub)
        cv2.fillPoly(m, [pts], 1, lineType=cv2.LINE_8, shift=2)
        return bool(m.any()) and not bool((m & sub).any())


def _pair(v: object) -> tuple[float, float]:
    """A preset's (low, high) range as two floats."""
    a = np.asarray(v, dtype=np.float64).ravel()
    return float(a[0]), float(a[1])


def _place_buildings(roads: list[Road], drive: Path2, occ: _Occupancy, rng: np.random.Generator,
                     urban_share: float, setback_m: tuple[float, float] = (0.5, 4.0),
                     flush: bool = False) -> tuple[list[Box], np.ndarray]:
    """Buildings along both sides of every road, in 'urban' stretches; returns them and the urban
    factor along the drive (share of the nearby street front that is built up)."""
    out: list[Box] = []
    for road in roads:
        L = road.path.length
        s = 0.0
        # alternate urban and open stretches
        while s < L:
            stretch = float(rng.uniform(40, 120))
            urban = rng.random() < urban_share
            if urban:
                for side in (-1, 1):
                    a = s
                    while a < min(L, s + stretch):
                        length = float(rng.uniform(10, 26))
                        depth = float(rng.uniform(9, 16))
                        height = float(rng.uniform(8, 22))
                        setback = float(rng.uniform(*setback_m))
                        mid = a + length / 2
                        c = road.path.at(mid)[0]
                        h = float(road.path.heading(mid)[0])
                        nrm = np.array([-np.sin(h), np.cos(h)])
                        off = side * (road.width_m / 2 + road.sidewalk_m + 0.6 + setback + depth / 2)
                        box = Box(float(c[0] + nrm[0] * off), float(c[1] + nrm[1] * off), h, length, depth, 0.0, height,
                                  "building", _building_color(rng))
                        # the 1 m occupancy grid cannot tell a facade 0.6 m behind the sidewalk from one on it: with
                        # ``flush``, the test leaves out the footprint's first metre on the road side
                        inset = max(0.0, 1.0 - setback) if flush else 0.0
                        test = box if inset == 0.0 else Box(box.cx + nrm[0] * side * inset / 2,
                                                            box.cy + nrm[1] * side * inset / 2, h, length,
                                                            depth - inset, 0.0, height, "building", box.color)
                        if occ.free(test.corners()):
                            occ.fill(box.corners())
                            out.append(box)
                        a += length + float(rng.uniform(0.0, 6.0))
            s += stretch
    # urban factor along the drive: fraction of 10 m bins within 30 m that have a building nearby
    s_samp = np.arange(0.0, drive.length + 5.0, 5.0)
    pts = drive.at(s_samp)
    if out:
        cen = np.array([[b.cx, b.cy] for b in out])
        d = np.hypot(pts[:, None, 0] - cen[None, :, 0], pts[:, None, 1] - cen[None, :, 1])
        dens = (d < 30.0).sum(1).astype(np.float64)
        urban_f = np.clip(dens / 4.0, 0, 1)
        k = np.ones(7) / 7
        urban_f = np.convolve(np.pad(urban_f, 3, mode="edge"), k, mode="valid")
    else:
        urban_f = np.zeros(len(s_samp))
    return out, np.stack([s_samp, urban_f], axis=1)


def _building_color(rng: np.random.Generator) -> tuple[float, float, float]:
    base = [(200, 205, 210), (170, 185, 205), (140, 160, 190), (185, 190, 180), (120, 130, 150), (215, 215, 225)]
    c = np.array(base[int(rng.integers(len(base)))], dtype=np.float64) * rng.uniform(0.8, 1.1)
    return tuple(float(v) for v in np.clip(c, 0, 255))  # type: ignore[return-value]


def _car_color(rng: np.random.Generator) -> tuple[float, float, float]:
    base = [(30, 30, 30), (200, 200, 200), (235, 235, 235), (40, 40, 160), (140, 60, 20), (90, 90, 90), (30, 100, 40),
            (20, 150, 210)]
    c = np.array(base[int(rng.integers(len(base)))], dtype=np.float64) * rng.uniform(0.85, 1.1)
    return tuple(float(v) for v in np.clip(c, 0, 255))  # type: ignore[return-value]


def _place_cars(roads: list[Road], rng: np.random.Generator) -> tuple[list[Box], list[tuple[float, float, float]]]:
    """Cars parked along the right and left road edges on some stretches; returns the cars and
    every parking spot (x, y, yaw) on those stretches (for the aerial's reshuffle)."""
    cars: list[Box] = []
    spots: list[tuple[float, float, float]] = []
    for road in roads:
        L = road.path.length
        for side in (-1, 1):
            s = float(rng.uniform(5, 30))
            while s < L - 5:
                stretch = float(rng.uniform(20, 60))
                if rng.random() < 0.45:
                    a = s
                    while a < min(L - 5, s + stretch):
                        if any(g0 - 10 < a < g1 + 10 for g0, g1 in road.gaps):
                            a += 6.0
                            continue
                        c = road.path.at(a)[0]
                        h = float(road.path.heading(a)[0])
                        nrm = np.array([-np.sin(h), np.cos(h)])
                        off = side * (road.width_m / 2 - 1.05)
                        spot = (float(c[0] + nrm[0] * off), float(c[1] + nrm[1] * off), h)
                        spots.append(spot)
                        if rng.random() < 0.75:
                            length = float(rng.uniform(3.9, 4.9))
                            cars.append(Box(spot[0], spot[1], h + float(rng.normal(0, 0.02)), length,
                                            float(rng.uniform(1.7, 1.9)), 0.18, float(rng.uniform(1.4, 1.6)), "car",
                                            _car_color(rng)))
                        a += 6.0
                s += stretch + float(rng.uniform(10, 40))
    return cars, spots


def _shuffle_cars(cars: list[Box], spots: list[tuple[float, float, float]], rng: np.random.Generator) -> list[Box]:
    """The aerial's parked cars: about half of the ground's cars stayed, the others left, and new
    cars stand in other spots."""
    kept = [c for c in cars if rng.random() < 0.5]
    taken = {(round(c.cx, 1), round(c.cy, 1)) for c in cars}
    free = [sp for sp in spots if (round(sp[0], 1), round(sp[1], 1)) not in taken]
    n_new = min(len(free), len(cars) - len(kept))
    out = list(kept)
    if n_new > 0:
        for i in rng.choice(len(free), size=n_new, replace=False):
            x, y, h = free[int(i)]
            out.append(Box(x, y, h, float(rng.uniform(3.9, 4.9)), float(rng.uniform(1.7, 1.9)), 0.18, 1.5, "car",
                           _car_color(rng)))
    return out


def _place_poles(roads: list[Road], trees: list[Tree], rng: np.random.Generator) -> list[Box]:
    """Street lights and sign posts: thin boxes at the outer sidewalk edge, every 18-35 m, both sides."""
    out: list[Box] = []
    tc = np.array([[t.cx, t.cy] for t in trees]) if trees else np.zeros((0, 2))
    for road in roads:
        L = road.path.length
        for side in (-1.0, 1.0):
            a = float(rng.uniform(3, 20))
            while a < L - 3:
                if not any(g0 - 3 < a < g1 + 3 for g0, g1 in road.gaps):
                    c = road.path.at(a)[0]
                    h = float(road.path.heading(a)[0])
                    nrm = np.array([-np.sin(h), np.cos(h)])
                    p = c + nrm * side * (road.width_m / 2 + road.sidewalk_m - 0.35)
                    if not len(tc) or np.hypot(*(tc - p).T).min() > 1.5:
                        lamp = rng.random() < 0.6
                        size = 0.16 if lamp else 0.08
                        out.append(Box(float(p[0]), float(p[1]), h, size, size, 0.0,
                                       float(rng.uniform(5.0, 7.0) if lamp else rng.uniform(2.4, 3.0)), "pole",
                                       (110.0, 115.0, 120.0) if lamp else (160.0, 160.0, 160.0)))
                a += float(rng.uniform(18, 35))
    return out


def _place_trees(roads: list[Road], occ: _Occupancy, rng: np.random.Generator, share: float = 0.4) -> list[Tree]:
    """Tree-lined stretches (a ``share`` of the stretches): trunks on the sidewalk, crowns overhanging the road."""
    out: list[Tree] = []
    for road in roads:
        L = road.path.length
        s = float(rng.uniform(0, 30))
        while s < L:
            stretch = float(rng.uniform(30, 80))
            if rng.random() < share:
                side = float(rng.choice([-1, 1]))
                for a in np.arange(s, min(L, s + stretch), float(rng.uniform(9, 14))):
                    if any(g0 - 6 < a < g1 + 6 for g0, g1 in road.gaps):
                        continue
                    c = road.path.at(a)[0]
                    h = float(road.path.heading(a)[0])
                    nrm = np.array([-np.sin(h), np.cos(h)])
                    off = side * (road.width_m / 2 + road.sidewalk_m * 0.5)
                    out.append(Tree(float(c[0] + nrm[0] * off), float(c[1] + nrm[1] * off), float(rng.uniform(0.15, 0.25)),
                                    float(rng.uniform(2.5, 4.2)), float(rng.uniform(5.5, 7.5))))
            s += stretch + float(rng.uniform(10, 40))
    return out
