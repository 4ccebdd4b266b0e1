"""The generated world holds what the issue asks for, and the two renditions differ where they should."""

from __future__ import annotations

import numpy as np

from fusion.core.geodesy import WorkingFrame
from fusion.sim import PRESETS, World
from fusion.sim.paint import GroundPainter, aerial_style, ground_style
from fusion.sim.shapes import seg_dist


def _world(seed: int = 0, preset: str = "set-like") -> World:
    return World.generate(PRESETS[preset], np.random.default_rng(seed))


def test_world_sits_in_utm_32n_near_munich() -> None:
    w = _world()
    lon, lat = WorkingFrame(w.crs).to_lonlat(*w.origin_xy)
    assert w.crs == "EPSG:32632"
    assert 47.9 < float(lat) < 48.4 and 11.2 < float(lon) < 11.9
    # eastings/northings large enough that float32 would lose centimetres
    assert np.spacing(np.float32(w.origin_xy[1])) > 0.1


def test_markings_of_every_kind_and_featureless_road() -> None:
    found = {"zebra": 0, "stop": 0, "featureless": 0, "dash": 0}
    for seed in range(3):
        w = _world(seed)
        marks = [p for p in w.polygons if p.material == "marking"]
        for p in marks:
            ext = np.ptp(p.xy, axis=0)
            found["dash"] += int(2.5 < np.hypot(*ext) < 3.6)
        route = [r for r in w.roads if r.on_route]
        for r in route:
            for a, b in r.no_marking:
                mid = r.path.at(np.linspace(a + 6, b - 6, 20))  # dashes may start right at the ends
                centres = np.array([p.xy.mean(0) for p in marks])
                d = seg_dist(centres, mid[:-1], mid[1:]).min(1)
                # no marking polygon lies on the featureless stretch
                assert (d > r.width_m / 2).all()
                found["featureless"] += 1
        found["stop"] += len(w.stop_s)
        found["zebra"] += sum(1 for p in marks if abs(np.hypot(*np.ptp(p.xy, axis=0)) - np.hypot(3.0, 0.5)) < 0.3)
    assert all(v > 0 for v in found.values()), found


def test_aerial_sees_other_parked_cars() -> None:
    for seed in range(3):
        w = _world(seed)
        g = {(round(c.cx, 1), round(c.cy, 1)) for c in w.cars}
        a = {(round(c.cx, 1), round(c.cy, 1)) for c in w.cars_aerial}
        assert len(g) > 5
        assert 0.2 < len(g & a) / len(g) < 0.8  # some stayed, some left
        assert len(a - g) > 0  # others parked where the ground camera saw none


def test_canopies_cover_the_road_only_in_the_aerial() -> None:
    w = _world(1)
    road_trees = []
    for t in w.trees:
        for r in w.roads:
            # crown reaches over the asphalt
            if seg_dist(np.array([[t.cx, t.cy]]), r.path.xy[:-1], r.path.xy[1:]).min() < r.width_m / 2 + t.crown_r - 1.0:
                road_trees.append(t)
                break
    assert road_trees
    gp = GroundPainter(w, ground_style(w), 0.1, 256)
    ap = GroundPainter(w, aerial_style(w), 0.1, 256)
    greener = 0
    for t in road_trees[:10]:
        c = np.array([[t.cx, t.cy]])
        g = gp.sample_points(c)[0]
        a = ap.sample_points(c)[0]
        # BGR: foliage is green-dominant in the aerial; the ground rendition shows the pavement below
        greener += int(a[1] - 0.5 * (a[0] + a[2]) > g[1] - 0.5 * (g[0] + g[2]) + 15)
    assert greener >= 0.8 * min(len(road_trees), 10)


def test_renditions_share_geometry_not_texture() -> None:
    w = _world(2)
    gp = GroundPainter(w, ground_style(w), 0.05, 256)
    ap = GroundPainter(w, aerial_style(w), 0.05, 256)
    road = w.roads[0]
    s = np.arange(5.0, road.path.length - 5.0, 0.37)
    pts = road.path.at(s) + road.normal(s) * (0.25 * road.width_m)
    g = gp.sample_points(pts).mean(1)
    a = ap.sample_points(pts).mean(1)
    # other noise seed: the fine asphalt texture is uncorrelated between the renditions ...
    assert abs(np.corrcoef(g, a)[0, 1]) < 0.5
    # ... while a marking edge line is bright in both at the same place
    off = road.width_m / 2 - 0.3
    clear = [(a0, b0) for a0, b0 in [(10.0, road.path.length - 10.0)]]
    s2 = np.linspace(*clear[0], 200)
    on_line = road.path.at(s2) + road.normal(s2) * off
    gl = gp.sample_points(on_line).mean(1)
    al = ap.sample_points(on_line).mean(1)
    asphalt_g = np.median(g)
    asphalt_a = np.median(a)
    bright = (gl > asphalt_g + 60) & (al > asphalt_a + 60)
    assert bright.mean() > 0.3
