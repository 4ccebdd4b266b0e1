"""Where the simulated world's objects stand: buildings along the roads (with their facades' set-back),
parked cars (and where the aerial photo saw them), street poles and trees, on a 1 m occupancy grid
of the corridor."""

from __future__ import annotations

import cv2
import numpy as np

from fusion.sim.shapes import Box, Path2, Road, Tree, ribbon


class Occupancy:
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


def range_pair(v: object) -> tuple[float, float]:
    """A preset's (low, high) range as two floats."""
    a = np.asarray(v, dtype=np.float64).ravel()
    return float(a[0]), float(a[1])


def place_buildings(roads: list[Road], drive: Path2, occ: Occupancy, rng: np.random.Generator,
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


def place_cars(roads: list[Road], rng: np.random.Generator) -> tuple[list[Box], list[tuple[float, float, float]]]:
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


def shuffle_cars(cars: list[Box], spots: list[tuple[float, float, float]], rng: np.random.Generator) -> list[Box]:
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


def place_poles(roads: list[Road], trees: list[Tree], rng: np.random.Generator) -> list[Box]:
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


def place_trees(roads: list[Road], occ: Occupancy, rng: np.random.Generator, share: float = 0.4) -> list[Tree]:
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
