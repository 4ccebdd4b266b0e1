"""A spinning multi-beam LiDAR ray-cast against the world: ground plane, buildings, parked cars,
tree trunks and crowns.

The sensor sits at the body origin (the camera's optical centre, ``height_m`` above the ground),
level, turned by the body's yaw; the scan is instantaneous (no motion skew). Beams: ``beams``
elevations evenly from -25 to +15 degrees, ``azimuth_steps`` azimuths per turn; ranges from 1 m to
``max_range_m`` with Gaussian range noise. Output: (N, 4) float32 x, y, z, intensity in the sensor
frame (x forward, y left, z up), KITTI ``.bin`` layout; a ground point has z = -height_m up to noise.
"""

from __future__ import annotations

import numpy as np

from fusion.sim.paint import GroundPainter, ground_style
from fusion.sim.world import Box, World


class LidarCaster:
    """``scan(xy_local, yaw_rad, height_m, rng) -> (N, 4) float32`` (see the module docstring)."""

    def __init__(self, world: World, beams: int = 32, azimuth_steps: int = 1800, *, max_range_m: float = 100.0,
                 min_range_m: float = 1.0, range_sigma_m: float = 0.02, elev_deg: tuple[float, float] = (-25.0, 15.0)):
        self.world = world
        self.max_range = float(max_range_m)
        self.min_range = float(min_range_m)
        self.sigma = float(range_sigma_m)
        el = np.deg2rad(np.linspace(elev_deg[0], elev_deg[1], beams))
        az = np.arange(azimuth_steps) * (2 * np.pi / azimuth_steps) - np.pi
        self.n_az = azimuth_steps
        self.n_el = beams
        A, E = np.meshgrid(az, el, indexing="ij")  # azimuth-major: ray k = i_az * beams + i_el
        self.az = A.ravel()
        self.dirs = np.stack([np.cos(E) * np.cos(A), np.cos(E) * np.sin(A), np.sin(E)], -1).reshape(-1, 3)
        boxes = list(world.buildings) + list(world.cars)
        boxes += [Box(t.cx, t.cy, 0.0, 2 * t.trunk_r, 2 * t.trunk_r, 0.0, t.crown_z - t.crown_r * 0.5, "trunk",
                      (0, 0, 0)) for t in world.trees]
        self.boxes = boxes
        self._intensity = {"building": 0.25, "car": 0.55, "trunk": 0.15, "pole": 0.6}
        self.painter = GroundPainter(world, ground_style(world), 0.1, 512, cache_tiles=16)

    def _rays_for_azimuths(self, a0: float, a1: float) -> np.ndarray:
        """Ray indices whose sensor-frame azimuth lies in [a0, a1] (radians, a1 - a0 < 2 pi, any wrap)."""
        step = 2 * np.pi / self.n_az
        i0 = int(np.floor((a0 + np.pi) / step)) - 1
        i1 = int(np.ceil((a1 + np.pi) / step)) + 1
        ia = np.arange(i0, i1 + 1) % self.n_az
        return (ia[:, None] * self.n_el + np.arange(self.n_el)[None, :]).ravel()

    def scan(self, xy_local: np.ndarray, yaw_rad: float, height_m: float, rng: np.random.Generator) -> np.ndarray:
        o = np.array([float(xy_local[0]), float(xy_local[1]), float(height_m)])
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        d = self.dirs
        dw = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)  # world-local axes
        n = len(d)
        depth = np.full(n, np.inf)
        inten = np.zeros(n)
        with np.errstate(divide="ignore"):
            tg = np.where(dw[:, 2] < -1e-6, height_m / -dw[:, 2], np.inf)
        depth[:] = tg
        ground = np.isfinite(tg)
        # boxes, each against the rays of its azimuth sector only
        for b in self.boxes:
            cor = b.corners()
            rel = cor - o[:2]
            dist = np.hypot(rel[:, 0], rel[:, 1]).min()
            if dist > self.max_range:
                continue
            # the corners' azimuth span around the direction of the box centre (the sensor is outside)
            az = np.arctan2(rel[:, 1], rel[:, 0]) - yaw_rad
            ac = float(np.arctan2(b.cy - o[1], b.cx - o[0]) - yaw_rad)
            dev = (az - ac + np.pi) % (2 * np.pi) - np.pi
            a0, a1 = ac + float(dev.min()), ac + float(dev.max())
            idx = self._rays_for_azimuths(a0, a1)
            self._hit_box(b, o, dw, idx, depth, inten, ground)
        for t in self.world.trees:
            self._hit_sphere(np.array([t.cx, t.cy, t.crown_z]), t.crown_r, o, dw, depth, inten, ground)
        # intensity of the ground: brightness of its paint (markings are bright)
        g = ground & np.isfinite(depth) & (depth <= self.max_range)
        if g.any():
            p = o[None, :2] + dw[g, :2] * depth[g, None]
            col = self.painter.sample(p, (int(g.sum()), 1)).reshape(-1, 3).astype(np.float64)
            inten[g] = np.clip(col.mean(1) / 255.0, 0, 1) ** 1.5
        ok = np.isfinite(depth) & (depth <= self.max_range) & (depth >= self.min_range)
        r = depth[ok] + rng.normal(0, self.sigma, int(ok.sum()))
        pts = d[ok] * r[:, None]
        out = np.empty((len(pts), 4), np.float32)
        out[:, :3] = pts
        out[:, 3] = np.clip(inten[ok] + rng.normal(0, 0.02, len(pts)), 0, 1)
        return out

    def _hit_box(self, b: Box, o: np.ndarray, dw: np.ndarray, idx: np.ndarray, depth: np.ndarray, inten: np.ndarray,
                 ground: np.ndarray) -> None:
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        ox, oy = o[0] - b.cx, o[1] - b.cy
        ol = np.array([c * ox + s * oy, -s * ox + c * oy, o[2]])
        dd = dw[idx]
        dl = np.stack([c * dd[:, 0] + s * dd[:, 1], -s * dd[:, 0] + c * dd[:, 1], dd[:, 2]], 1)
        lo = np.array([-b.length / 2, -b.width / 2, b.z0])
        hi = np.array([b.length / 2, b.width / 2, b.z1])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - ol) / dl
            t2 = (hi - ol) / dl
        tn = np.fmin(t1, t2).max(1)
        tf = np.fmax(t1, t2).min(1)
        hit = (tn <= tf) & (tn > 0.05) & (tn < depth[idx])
        if hit.any():
            ii = idx[hit]
            depth[ii] = tn[hit]
            inten[ii] = self._intensity.get(b.kind, 0.3)
            ground[ii] = False

    def _hit_sphere(self, c: np.ndarray, r: float, o: np.ndarray, dw: np.ndarray, depth: np.ndarray, inten: np.ndarray,
                    ground: np.ndarray) -> None:
        oc = o - c
        L = np.linalg.norm(oc)
        if L - r > self.max_range or L <= r:
            return
        cosr = np.cos(np.arcsin(r / L))
        cand = np.nonzero(dw @ (-oc / L) > cosr - 1e-6)[0]
        if not len(cand):
            return
        dd = dw[cand]
        bq = dd @ oc
        disc = bq * bq - (oc @ oc - r * r)
        ok = disc > 0
        tt = -bq - np.sqrt(np.where(ok, disc, 0))
        hit = ok & (tt > 0.05) & (tt < depth[cand])
        if hit.any():
            ii = cand[hit]
            depth[ii] = tt[hit]
            inten[ii] = 0.1
            ground[ii] = False
