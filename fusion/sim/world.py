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

import numpy as np

from fusion.sim.placement import (
    Occupancy,
    place_buildings,
    place_cars,
    place_poles,
    place_trees,
    range_pair,
    shuffle_cars,
)
from fusion.sim.shapes import (
    Box,
    Path2,
    Polygon,
    Road,
    Tree,
    arc_points,
    ribbon,
    seg_dist,
    smooth_path,
    subtract_intervals,
)

#: default origin of local (0, 0) in EPSG:32632 (Munich-Pasing, roughly); the world adds a random offset
DEFAULT_CRS = "EPSG:32632"
DEFAULT_ORIGIN_XY = (683_517.0, 5_334_187.0)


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
                arc1 = arc_points(pts[-1], heading, 120.0, ang)
                arc2 = arc_points(arc1[-1], heading + ang, 120.0, -ang)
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
                arc = arc_points(cur, h, radius, ang)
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
            d = seg_dist(samples[i], legs[j][:-1], legs[j][1:]).min()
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
    roads, widths = _route_roads(pr, legs, rng)
    drive, turn_s = _drive_path(pr, legs, widths)
    side_roads, junction_pts = _side_roads(roads, float(pr.road_width_m[0]), rng)  # type: ignore[attr-defined]
    # the turn junctions, in road coordinates
    for k in range(len(legs) - 1):
        j = legs[k][-1]
        junction_pts.append((k, float(_nearest_s(roads[k].path, j))))
        junction_pts.append((k + 1, float(_nearest_s(roads[k + 1].path, j))))
    all_roads = roads + side_roads

    _junction_gaps(all_roads)
    _featureless_stretches(roads, float(pr.featureless_prob), rng)  # type: ignore[attr-defined]
    polygons, stop_s_drive = _markings(all_roads, roads, junction_pts, drive, rng)

    # --- buildings, parked cars, trees ---
    occ = Occupancy(all_roads)
    buildings, urban = place_buildings(all_roads, drive, occ, rng, float(pr.urban_share),  # type: ignore[attr-defined]
                                        range_pair(getattr(pr, "building_setback_m", (0.5, 4.0))),
                                        bool(getattr(pr, "flush_facades", False)))
    cars, spots = place_cars(all_roads, rng)
    cars_aerial = shuffle_cars(cars, spots, rng)
    trees = place_trees(all_roads, occ, rng, float(getattr(pr, "tree_share", 0.4)))
    buildings += place_poles(all_roads, trees, rng)
    polygons.sort(key=lambda p: p.layer)
    junction_drive = sorted(set(turn_s) | {float(_nearest_s(drive, roads[k].path.at(s)[0])) for k, s in junction_pts})
    seed = int(rng.integers(0, 2**31 - 1))
    ox = DEFAULT_ORIGIN_XY[0] + float(rng.uniform(-3000, 3000))
    oy = DEFAULT_ORIGIN_XY[1] + float(rng.uniform(-3000, 3000))
    return World(str(pr.crs), (ox, oy), all_roads, polygons, buildings, cars, cars_aerial,  # type: ignore[attr-defined]
                 trees, drive, junction_drive, sorted(stop_s_drive), turn_s, urban, seed)


def _route_roads(pr: object, legs: list[np.ndarray], rng: np.random.Generator) -> tuple[list[Road], list[float]]:
    """The route's roads, one per leg, each extended past its junctions (4-way), and their widths."""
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

    return roads, widths


def _drive_path(pr: object, legs: list[np.ndarray], widths: list[float]) -> tuple[Path2, list[float]]:
    """The path the vehicle follows, and the arclengths on it of the route's turns."""
    route_xy = np.concatenate([legs[0]] + [leg[1:] for leg in legs[1:]])
    # start 25 m before the first leg, end 30 m after the last one (on the extensions)
    d0 = legs[0][1] - legs[0][0]
    d1 = legs[-1][-1] - legs[-1][-2]
    route_xy = np.concatenate([[legs[0][0] - 25.0 * d0 / np.linalg.norm(d0)], route_xy,
                               [legs[-1][-1] + 30.0 * d1 / np.linalg.norm(d1)]])
    centre = Path2(smooth_path(route_xy, 3.0))
    s_c = centre.s
    h_c = centre.heading(s_c, 1.0)
    lane_off = np.interp(s_c, *_lane_offsets(legs, widths, centre, pr))
    drive_xy = centre.xy + np.stack([-np.sin(h_c), np.cos(h_c)], axis=1) * lane_off[:, None]
    drive = Path2(smooth_path(drive_xy, 1.5))

    # junction positions along the drive path
    turn_pts = [leg[-1] for leg in legs[:-1]]
    turn_s = [float(_nearest_s(drive, q)) for q in turn_pts]

    return drive, turn_s


def _side_roads(roads: list[Road], w_lo: float, rng: np.random.Generator) -> tuple[list[Road], list[tuple[int, float]]]:
    """Through-junctions (side streets) on long straight stretches, clear of the other roads: the side
    roads and the junctions as (road index, s on that road)."""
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
                    if seg_dist(side.path.at(np.arange(0, 80.1, 2.0)), other.path.xy[:-1], other.path.xy[1:]).min() \
                            < other.width_m / 2 + other.sidewalk_m + 15:
                        ok = False
                if ok:
                    side_roads.append(side)
                    junction_pts.append((k, cand))
    return side_roads, junction_pts


def _junction_gaps(all_roads: list[Road]) -> None:
    """Gaps (junction boxes) on every road where another road crosses it, added to ``road.gaps``."""
    for road in all_roads:
        samples = np.arange(0.0, road.path.length, 1.0)
        pts = road.path.at(samples)
        for other in all_roads:
            if other is road:
                continue
            d = seg_dist(pts, other.path.xy[:-1], other.path.xy[1:]).min(axis=1)
            inside = d < other.width_m / 2 + other.sidewalk_m * 0.0 + 0.8
            if inside.any():
                idx = np.nonzero(inside)[0]
                # split into runs
                runs = np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1)
                for r in runs:
                    road.gaps.append((float(samples[r[0]] - 1.0), float(samples[r[-1]] + 1.0)))


def _featureless_stretches(roads: list[Road], prob: float, rng: np.random.Generator) -> None:
    """A share of the route's roads gets a stretch with no marking at all (``road.no_marking``), clear of
    junctions (a junction keeps its stop line and crossing markings)."""
    for road in roads:
        L = road.path.length
        if L > 80 and rng.random() < prob:
            # a stretch clear of junctions (a junction keeps its stop line and crossing markings)
            for _ in range(10):
                a = float(rng.uniform(0.1, 0.6) * L)
                b = min(L - 20, a + float(rng.uniform(25, 55)))
                if b - a > 20 and all(b < g0 - 15 or a > g1 + 15 for g0, g1 in road.gaps):
                    road.no_marking.append((a, b))
                    break


def _markings(all_roads: list[Road], roads: list[Road], junction_pts: list[tuple[int, float]], drive: Path2,
              rng: np.random.Generator) -> tuple[list[Polygon], list[float]]:
    """Every road's painted polygons, the stop lines and zebra crossings on the route's approaches to
    junctions and crossings mid-road: the polygons and the drive's stops (arclength)."""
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
    return polygons, stop_s_drive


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
    for s0, s1 in subtract_intervals(blocked, 0.0, L):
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
