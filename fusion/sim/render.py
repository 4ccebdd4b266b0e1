"""Rendering: the ground camera's frames and the aerial orthophoto, from one :class:`World`.

Ground frames are ray-cast through the pinhole model of :mod:`fusion.core.camera` (distortion
included): for a pose (camera ground point (x, y) in the working CRS, heading ``yaw``, ``pitch``,
``roll``, ``height_m``), pixel (u, v) looks along ``R_world_from_cam @ rays(u, v)`` with
``R_world_from_cam = Rz(yaw) @ R_body_from_cam(pitch, roll)``. A ray that meets the ground before any
raised object samples the ground rendition at the hit point (the same point ``ground_from_pixel``
gives), through three texture levels (1x, 4x, 16x the finest GSD) blended by the pixel's ground
footprint so far ground does not alias; beyond 8 m, where a pixel's footprint is much longer than
wide, each pixel averages two samples a quarter pixel above and below its centre. Buildings (facades with windows), parked cars, poles and tree trunks are boxes, rasterised
into a face-id view and intersected exactly per pixel; tree crowns are ray-cast spheres. They
occlude the ground as real ones do, violating the flat-ground assumption. Sky and haze above and beyond. :class:`Effects` adds exposure, vignetting, lens blur
that grows with the depth seen (a real camera's loss of resolution in the far field), motion blur and sensor noise.

The aerial (:func:`render_aerial`) paints the aerial rendition (other noise seed, palette, sun,
parked cars; canopies and roofs over the ground) north-up at its GSD, then blurs it and passes it
through JPEG compression.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fusion.core.camera import Intrinsics, R_body_from_cam, rot_z
from fusion.core.raster import Orthophoto, RasterGeoref
from fusion.sim.paint import GroundPainter, Style, aerial_style, ground_style
from fusion.sim.world import Box, World

#: the same for a cube whose corners are enumerated by (sx, sy, sz) in {-1, 1}^3
_CUBE_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
def _box_faces(c: float, s: float) -> list[tuple[tuple[int, int, int, int], np.ndarray]]:
    """The 4 side faces and the top of a box (corners: 4 bottom CCW from +x+y, then 4 top), each as
    corner indices (a convex quad) and the outward world normal."""
    ex = np.array([c, s, 0.0])
    ey = np.array([-s, c, 0.0])
    return [((0, 3, 7, 4), ex), ((1, 0, 4, 5), ey), ((2, 1, 5, 6), -ex), ((3, 2, 6, 7), -ey),
            ((4, 7, 6, 5), np.array([0.0, 0.0, 1.0]))]


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray | None:
    """Sutherland-Hodgman clip of a convex camera-frame polygon (N, 3) to z >= near."""
    out = []
    n = len(poly)
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if len(out) >= 3 else None


HAZE_BGR = np.array([222.0, 212.0, 200.0], np.float32)
MAX_GROUND_RANGE_M = 260.0
SUPERSAMPLE_BEYOND_M = 8.0


@dataclass(frozen=True)
class Effects:
    """Per-frame camera effects: ``gain`` (exposure multiplier), ``vignette`` (relative fall-off at
    the corners), ``blur_px`` / ``blur_angle_rad`` (linear motion blur), ``noise_sigma`` (DN, plus
    shot noise of the same order at full scale). Optical blur, a Gaussian of sigma (px)
    ``lens_blur_px + min(far_blur_max_px, far_blur_px_per_m * max(0, depth - far_blur_from_m))``, with
    ``depth`` the distance to what the pixel sees (the sky counts as far): the lens, focus and
    compression losses that leave a real frame's far field softer than its near field."""

    gain: float = 1.0
    vignette: float = 0.25
    blur_px: float = 0.0
    blur_angle_rad: float = 0.0
    noise_sigma: float = 2.5
    lens_blur_px: float = 0.0
    far_blur_px_per_m: float = 0.0
    far_blur_from_m: float = 8.0
    far_blur_max_px: float = 3.0

    @classmethod
    def none(cls) -> Effects:
        return cls(1.0, 0.0, 0.0, 0.0, 0.0)

    def blur_sigma_px(self, depth_m: np.ndarray) -> np.ndarray:
        """The optical blur's sigma (px) at each depth (m; inf for the sky)."""
        d = np.where(np.isfinite(depth_m), depth_m, 1e4)
        far = np.minimum(self.far_blur_max_px, self.far_blur_px_per_m * np.maximum(d - self.far_blur_from_m, 0.0))
        return (self.lens_blur_px + far).astype(np.float32)


class FrameRenderer:
    """Renders ground-camera frames of one world for one camera; reuses its texture tiles and rays.

    ``render(x, y, yaw, pitch_rad, roll_rad, height_m, effects, rng) -> HxWx3 uint8 BGR`` with (x, y)
    the camera's ground point in the working CRS (metres), angles in radians.
    """

    def __init__(self, world: World, intrinsics: Intrinsics, *, gsd_m: float = 0.025, style: Style | None = None,
                 cars: list[Box] | None = None) -> None:
        self.world = world
        self.intr = intrinsics
        self.style = style or ground_style(world)
        self.painters = [GroundPainter(world, self.style, gsd_m * 4 ** k, 512, cache_tiles=24) for k in range(3)]
        self.gsd0 = float(gsd_m)
        uu, vv = np.meshgrid(np.arange(intrinsics.width, dtype=np.float64),
                             np.arange(intrinsics.height, dtype=np.float64))
        self.rays_cam = intrinsics.rays(np.stack([uu.ravel(), vv.ravel()], 1))
        self.rays_cam /= np.linalg.norm(self.rays_cam, axis=1, keepdims=True)
        self.rays_cam = self.rays_cam.astype(np.float32)
        # rays a quarter pixel above and below each pixel centre: far ground, where a pixel's ground
        # footprint is much longer than it is wide, is sampled twice along v (anti-aliasing)
        self._rays_pm = []
        for dv in (-0.25, 0.25):
            r = intrinsics.rays(np.stack([uu.ravel(), vv.ravel() + dv], 1))
            self._rays_pm.append((r / np.linalg.norm(r, axis=1, keepdims=True)).astype(np.float32))
        self.f_px = float(0.5 * (intrinsics.fx + intrinsics.fy))
        self._mask = np.zeros((intrinsics.height, intrinsics.width), np.uint8)
        # each pixel's position in the undistorted pinhole view (the face-id canvas, with a margin)
        u_und = intrinsics.fx * self.rays_cam[:, 0] / self.rays_cam[:, 2] + intrinsics.cx
        v_und = intrinsics.fy * self.rays_cam[:, 1] / self.rays_cam[:, 2] + intrinsics.cy
        m_u = int(np.ceil(max(-u_und.min(), u_und.max() - (intrinsics.width - 1), 0))) + 2
        m_v = int(np.ceil(max(-v_und.min(), v_und.max() - (intrinsics.height - 1), 0))) + 2
        self._canvas_off = np.array([m_u, m_v], np.float64)
        self._face_canvas = np.full((intrinsics.height + 2 * m_v, intrinsics.width + 2 * m_u), -1, np.int32)
        iu = np.clip(np.round(u_und + m_u).astype(np.int64), 0, self._face_canvas.shape[1] - 1)
        iv = np.clip(np.round(v_und + m_v).astype(np.int64), 0, self._face_canvas.shape[0] - 1)
        self._und_idx = iv * self._face_canvas.shape[1] + iu
        yy, xx = np.mgrid[0:intrinsics.height, 0:intrinsics.width].astype(np.float32)
        r2 = ((xx - intrinsics.width / 2) / (intrinsics.width / 2)) ** 2 + \
            ((yy - intrinsics.height / 2) / (intrinsics.height / 2)) ** 2
        self._r2 = (r2 / 2.0)[:, :, None]
        boxes = list(world.buildings) + list(world.cars if cars is None else cars)
        boxes += [Box(t.cx, t.cy, 0.0, 2 * t.trunk_r, 2 * t.trunk_r, 0.0, t.crown_z - t.crown_r * 0.5, "trunk",
                      (40.0, 60.0, 80.0)) for t in world.trees]
        self.boxes = boxes
        kinds = {"building": 0, "car": 1, "trunk": 2}
        self._box_params = np.array([[b.cx, b.cy, np.cos(b.yaw), np.sin(b.yaw), b.length, b.z0, b.z1,
                                      kinds.get(b.kind, 2)] for b in boxes], np.float32).reshape(-1, 8)
        self._box_col = np.array([b.color for b in boxes], np.float32).reshape(-1, 3)
        self._box_c = np.array([[b.cx, b.cy] for b in boxes]) if boxes else np.zeros((0, 2))
        self._box_r = np.array([np.hypot(b.length, b.width) / 2 for b in boxes]) if boxes else np.zeros(0)
        rng = np.random.default_rng([world.seed, 3])
        cl: np.ndarray = rng.standard_normal((256, 256)).astype(np.float32)
        cl = cv2.GaussianBlur(np.pad(cl, 24, mode="wrap"), (0, 0), 6.0)[24:-24, 24:-24]
        self._clouds = (cl - cl.min()) / max(float(np.ptp(cl)), 1e-6)
        self.sun = np.array([np.cos(self.style.sun_az_rad) * np.cos(self.style.sun_elev_rad),
                             np.sin(self.style.sun_az_rad) * np.cos(self.style.sun_elev_rad),
                             np.sin(self.style.sun_elev_rad)])

    # ------------------------------------------------------------------------------------------
    def R_world_from_cam(self, yaw_rad: float, pitch_rad: float, roll_rad: float) -> np.ndarray:
        return rot_z(yaw_rad) @ R_body_from_cam(pitch_rad, roll_rad)

    def render(self, x: float, y: float, yaw_rad: float, pitch_rad: float, roll_rad: float, height_m: float,
               effects: Effects | None = None, rng: np.random.Generator | None = None) -> np.ndarray:
        W, H = self.intr.width, self.intr.height
        o_loc = self.world.to_local(np.array([x]), np.array([y]))[0]
        R = self.R_world_from_cam(yaw_rad, pitch_rad, roll_rad).astype(np.float32)
        # (N, 3) unit rays in world-local axes (cv2.transform: numpy's (N,3)@(3,3) is ~50x slower here)
        d = cv2.transform(self.rays_cam.reshape(-1, 1, 3), R).reshape(-1, 3)
        N = d.shape[0]
        dz = d[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t_ground = np.where(dz < -1e-6, height_m / -dz, np.inf).astype(np.float32)
        t_ground[t_ground > MAX_GROUND_RANGE_M * 1.5] = np.inf
        depth = t_ground.copy()
        color = np.zeros((N, 3), np.float32)
        obj = np.full(N, -1, np.int32)
        o3 = np.array([o_loc[0], o_loc[1], height_m])
        self._cast_boxes(o3, d, R, depth, color, obj)
        self._cast_crowns(o3, d, R, depth, color, obj)
        # the ground where it is the nearest hit
        g = (obj < 0) & np.isfinite(t_ground)
        if g.any():
            gc = self._ground_colour(o3, d, t_ground, g, height_m)
            # far band: average two samples a quarter pixel above and below the centre
            far_rows = np.flatnonzero((g & (t_ground > SUPERSAMPLE_BEYOND_M)).reshape(H, W).any(1))
            if len(far_rows):
                r0, r1 = int(far_rows[0]), int(far_rows[-1]) + 1
                sl = slice(r0 * W, r1 * W)
                acc = np.zeros(((r1 - r0) * W, 3), np.float32)
                cnt = np.zeros((r1 - r0) * W, np.float32)
                for rays in self._rays_pm:
                    dd = cv2.transform(rays[sl].reshape(-1, 1, 3), R).reshape(-1, 3)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        tt = np.where(dd[:, 2] < -1e-6, height_m / -dd[:, 2], np.inf).astype(np.float32)
                    gg = g[sl] & np.isfinite(tt) & (tt < MAX_GROUND_RANGE_M * 1.5)
                    acc += self._ground_colour(o3, dd, tt, gg, height_m, r1 - r0) * gg[:, None]
                    cnt += gg
                both = cnt > 1.5
                band = gc[sl]
                band[both] = acc[both] * 0.5
            np.copyto(color, gc, where=g[:, None])
        # sky
        sky = (obj < 0) & ~np.isfinite(t_ground)
        if sky.any():
            color[sky] = self._sky(o3, d[sky])
        # haze with distance
        fog = np.where(np.isfinite(depth), np.exp(-np.minimum(depth, 1e4) / 900.0), 1.0).astype(np.float32)[:, None]
        color *= fog
        color += HAZE_BGR[None] * (1 - fog)
        img = color.reshape(H, W, 3)
        return _apply_effects(img, effects if effects is not None else Effects.none(), rng, self._r2,
                              depth.reshape(H, W))

    # --- ground -----------------------------------------------------------------------------
    def _ground_colour(self, o3: np.ndarray, d: np.ndarray, t: np.ndarray, g: np.ndarray, h: float,
                       n_rows: int | None = None) -> np.ndarray:
        """(N, 3) ground colours where ``g`` (elsewhere undefined), from the three texture levels
        blended by each pixel's ground footprint, sampled with whole-image remaps; the arrays hold
        ``n_rows`` full image rows (default: the whole image)."""
        W = self.intr.width
        H = self.intr.height if n_rows is None else int(n_rows)
        tt = np.where(g, t, 0.0).astype(np.float32)
        px = np.float32(o3[0]) + d[:, 0] * tt
        py = np.float32(o3[1]) + d[:, 1] * tt
        # footprint between the across (r/f) and along (r^2/(f h)) extents of a pixel on the ground
        fp = tt / np.float32(self.f_px) * np.maximum(tt / np.float32(h), 1.0) ** 0.75
        lev = np.clip(np.log(np.maximum(fp, 1e-6) / np.float32(self.gsd0)) * np.float32(1 / np.log(4.0)), 0.0, 2.0)
        out = np.zeros((H, W, 3), np.float32)
        for k, painter in enumerate(self.painters):
            w_all = np.clip(1.0 - np.abs(lev - np.float32(k)), 0.0, 1.0) * g
            rows = np.flatnonzero((w_all > 1e-3).reshape(H, W).any(1))
            if not len(rows):
                continue
            r0, r1 = int(rows[0]), int(rows[-1]) + 1  # a level covers a band of rows: work on it only
            sl = slice(r0 * W, r1 * W)
            w = w_all[sl]
            m = w > 1e-3
            qx, qy = px[sl], py[sl]
            xmin = float(np.where(m, qx, np.inf).min())
            xmax = float(np.where(m, qx, -np.inf).max())
            ymin = float(np.where(m, qy, np.inf).min())
            ymax = float(np.where(m, qy, -np.inf).max())
            img, x_left, y_top = painter.mosaic(xmin, ymin, xmax, ymax)
            inv = np.float32(1.0 / painter.gsd)
            mu = np.where(m, (qx - np.float32(x_left)) * inv - 0.5, -10.0).reshape(r1 - r0, W)
            mv = np.where(m, (np.float32(y_top) - qy) * inv - 0.5, -10.0).reshape(r1 - r0, W)
            got = cv2.remap(img, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
            out[r0:r1] += got.astype(np.float32) * w.reshape(r1 - r0, W, 1)
        return out.reshape(-1, 3)

    # --- raised objects -----------------------------------------------------------------------
    def _pixel_window(self, pc: np.ndarray, edges: list[tuple[int, int]] | None, margin: int = 3) -> np.ndarray | None:
        """Flat pixel indices that can see the convex object whose points (camera frame) are ``pc``:
        the convex hull of their projections (edges straddling the near plane clipped to it), grown
        by ``margin`` px (more under lens distortion, which bends the hull's edges). None: nothing
        visible."""
        W, H = self.intr.width, self.intr.height
        near = 0.05
        front = pc[:, 2] > near
        if not front.any():
            return None
        pts = [pc[front]]
        if edges is not None and not front.all():
            for a, b in edges:
                if front[a] != front[b]:
                    t = (near - pc[a, 2]) / (pc[b, 2] - pc[a, 2])
                    pts.append((pc[a] + t * (pc[b] - pc[a]))[None])
        q = np.concatenate(pts)
        xy = q[:, :2] / q[:, 2:3]
        uv = np.stack([self.intr.fx * xy[:, 0] + self.intr.cx, self.intr.fy * xy[:, 1] + self.intr.cy], 1)
        if self.intr.has_distortion:
            margin += int(0.05 * max(W, H))
        lim = 8.0 * max(W, H)
        uv = np.clip(uv, -lim, lim)
        if uv[:, 0].max() < -margin or uv[:, 0].min() > W + margin or uv[:, 1].max() < -margin \
                or uv[:, 1].min() > H + margin:
            return None
        hull = cv2.convexHull(np.round(uv * 4).astype(np.int32))
        mask = self._mask
        mask[:] = 0
        cv2.fillConvexPoly(mask, hull, 1, cv2.LINE_8, 2)
        if margin > 0:
            cv2.polylines(mask, [hull], True, 1, 2 * margin + 1, cv2.LINE_8, 2)
        idx = np.flatnonzero(mask)
        return idx if len(idx) else None

    def _cast_boxes(self, o3: np.ndarray, d: np.ndarray, R: np.ndarray, depth: np.ndarray, color: np.ndarray,
                    obj: np.ndarray) -> None:
        """Boxes by rasterisation: their visible faces (near-plane clipped) are filled far to near
        into a face-id image of the undistorted pinhole view; each pixel looks its face up at its
        own undistorted position, and the exact hit is the intersection of its ray with that face's
        plane."""
        if not len(self.boxes):
            return
        dist = np.hypot(self._box_c[:, 0] - o3[0], self._box_c[:, 1] - o3[1]) - self._box_r
        near = np.nonzero(dist < 220.0)[0]
        if not len(near):
            return
        R64 = R.astype(np.float64)
        K = self.intr
        faces: list[tuple[int, int, np.ndarray, np.ndarray, np.ndarray]] = []  # face k, box, uv, n_w, p0_w
        for bi in near[np.argsort(-dist[near])]:  # far to near: nearer boxes paint over farther ones
            b = self.boxes[bi]
            cor = b.corners()
            c3 = np.concatenate([np.c_[cor, np.full(4, b.z0)], np.c_[cor, np.full(4, b.z1)]])
            pc = (c3 - o3) @ R64  # camera frame
            if (pc[:, 2] <= 0.05).all():
                continue
            cy, sy = np.cos(b.yaw), np.sin(b.yaw)
            for fk, (idx, n_w) in enumerate(_box_faces(cy, sy)):
                p0 = c3[idx[0]]
                if n_w @ (o3 - p0) <= 1e-9:
                    continue  # back face
                poly = _clip_near(pc[list(idx)], 0.05)
                if poly is None:
                    continue
                uv = np.stack([K.fx * poly[:, 0] / poly[:, 2] + K.cx, K.fy * poly[:, 1] / poly[:, 2] + K.cy], 1)
                faces.append((fk, int(bi), uv, n_w, p0))
        if not faces:
            return
        canvas = self._face_canvas
        canvas[:] = -1
        off = self._canvas_off
        lim = 16.0 * max(canvas.shape)
        for fi, (_, _, uv, _, _) in enumerate(faces):
            q = np.round((np.clip(uv + off, -lim, lim)) * 16).astype(np.int32)
            cv2.fillConvexPoly(canvas, q, fi, cv2.LINE_8, 4)
        fid = canvas.ravel()[self._und_idx]
        hit = np.flatnonzero(fid >= 0)
        if not len(hit):
            return
        fh = fid[hit]
        n_all = np.array([f[3] for f in faces], np.float32)
        # per face: its plane's offset along the normal, relative to the camera (float64 once per face)
        k_all = np.array([f[3] @ (f[4] - o3) for f in faces], np.float32)
        n = n_all[fh]
        dd = d[hit]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = k_all[fh] / (dd[:, 0] * n[:, 0] + dd[:, 1] * n[:, 1] + dd[:, 2] * n[:, 2])
        ok = np.isfinite(t) & (t > 0.05) & (t < depth[hit])
        hit, fh, t, dd, n = hit[ok], fh[ok], t[ok], dd[ok], n[ok]
        depth[hit] = t.astype(np.float32)
        face_k = np.array([f[0] for f in faces])[fh]
        bidx = np.array([f[1] for f in faces])[fh]
        obj[hit] = bidx
        color[hit] = self._box_shade(bidx, face_k, o3.astype(np.float32) + dd * t[:, None], n)

    def _box_shade(self, bidx: np.ndarray, face_k: np.ndarray, pw: np.ndarray, n_w: np.ndarray) -> np.ndarray:
        """Colours of box hits: ``bidx`` box per hit, ``face_k`` (0 +x, 1 +y, 2 -x, 3 -y, 4 top), hit
        points ``pw`` (world-local m) and face normals ``n_w``; facades get floors of windows and shop
        fronts, cars glass and a dark underbody, lit by the rendition's sun."""
        P = self._box_params
        cx, cy, cs, sn, length, z0, z1, kind = (P[bidx, i] for i in range(8))
        x, y = pw[:, 0] - cx, pw[:, 1] - cy
        lx = cs * x + sn * y
        ly = -sn * x + cs * y
        z = pw[:, 2]
        lam = 0.55 + 0.45 * np.clip(n_w @ self.sun.astype(np.float32), 0, 1)
        base = self._box_col[bidx]
        side = face_k < 4
        bld = kind == 0
        along = np.where((face_k == 0) | (face_k == 2), ly, lx)
        floor_z = np.mod(z, 3.1)
        col_p = np.mod(along + 0.3 * length, 2.6)
        win = bld & side & (z > 1.0) & (floor_z > 0.9) & (floor_z < 2.3) & (col_p > 0.6) & (col_p < 1.9)
        shop = bld & side & (z < 2.6) & (z > 0.3) & (np.mod(along, 7.0) > 1.0) & (length > 14) & ~win
        base[win] = (75.0, 65.0, 60.0)
        base[shop] = (95.0, 85.0, 70.0)
        base[bld & ~side] *= 0.7
        car = kind == 1
        span = (z - z0) / np.maximum(z1 - z0, 1e-6)
        base[car & (span > 0.58) & (span < 0.93)] = (55.0, 45.0, 40.0)
        base[car & (span < 0.22)] *= 0.35  # wheels and the dark underbody
        return base * lam[:, None]

    def _cast_crowns(self, o3: np.ndarray, d: np.ndarray, R: np.ndarray, depth: np.ndarray, color: np.ndarray,
                     obj: np.ndarray) -> None:
        R64 = R.astype(np.float64)
        for ti, t in enumerate(self.world.trees):
            c = np.array([t.cx, t.cy, t.crown_z])
            oc = o3 - c
            if np.hypot(oc[0], oc[1]) > 150:
                continue
            r = t.crown_r
            # the crown's bounding cube as the object to window
            cube = c + r * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
            cand = self._pixel_window((cube - o3) @ R64, _CUBE_EDGES)
            if cand is None:
                continue
            dd = d[cand].astype(np.float64)
            bq = dd @ oc
            cq = oc @ oc - r ** 2
            disc = bq * bq - cq
            ok = disc > 0
            tt = -bq - np.sqrt(np.where(ok, disc, 0))
            hit = ok & (tt > 0.05) & (tt < depth[cand])
            if not hit.any():
                continue
            ii = cand[hit]
            p = o3 + dd[hit] * tt[hit, None]
            n = (p - c) / r
            lam = 0.5 + 0.5 * np.clip(n @ self.sun, 0, 1)
            leaf = 0.75 + 0.5 * np.abs(np.sin(p[:, 0] * 7.1 + p[:, 2] * 5.3) * np.cos(p[:, 1] * 6.7 - p[:, 2] * 3.1))
            depth[ii] = tt[hit]
            obj[ii] = len(self.boxes) + ti
            color[ii] = (np.array([45, 100, 60])[None] * (lam * leaf)[:, None]).astype(np.float32)

    # --- sky -----------------------------------------------------------------------------------
    def _sky(self, o3: np.ndarray, d: np.ndarray) -> np.ndarray:
        el = np.clip(d[:, 2], -1, 1)
        zen = np.array([205.0, 150.0, 95.0], np.float32)
        a = np.clip(el / 0.6, 0, 1)[:, None] ** 0.7
        col = HAZE_BGR[None] * (1 - a) + zen[None] * a
        up = el > 0.02
        if up.any():
            s = 1200.0 / np.maximum(d[up, 2], 0.02)
            cx = ((o3[0] + d[up, 0] * s) / 60.0).astype(np.float32)
            cy = ((o3[1] + d[up, 1] * s) / 60.0).astype(np.float32)
            cl = self._clouds[np.floor(cy).astype(np.int64) % 256, np.floor(cx).astype(np.int64) % 256]
            cov = np.clip((cl - 0.45) * 2.5, 0, 1)[:, None]
            col[up] = col[up] * (1 - cov) + np.array([245.0, 245.0, 245.0], np.float32)[None] * cov
        return col


#: the optical blur's sigmas (px) that are rendered; a pixel's own sigma is interpolated between two of them
_BLUR_LEVELS_PX = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)


def _optical_blur(img: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """``img`` (HxWx3 float32) blurred per pixel by a Gaussian of ``sigma`` (HxW px): a blend of the
    two nearest rendered levels of ``_BLUR_LEVELS_PX``."""
    top = float(sigma.max())
    if top < 0.25:
        return img
    levels = [s for s in _BLUR_LEVELS_PX if s < top] + [top] if top < _BLUR_LEVELS_PX[-1] else list(_BLUR_LEVELS_PX)
    out = np.zeros_like(img)
    for i, lv in enumerate(levels):
        w = np.interp(sigma, levels, np.eye(len(levels))[i]).astype(np.float32)  # level i's hat over sigma
        if w.any():
            b = img if lv == 0 else cv2.GaussianBlur(img, (0, 0), lv, borderType=cv2.BORDER_REFLECT)
            out += b * w[:, :, None]
    return out


def _apply_effects(img: np.ndarray, fx: Effects, rng: np.random.Generator | None,
                   r2: np.ndarray | None = None, depth: np.ndarray | None = None) -> np.ndarray:
    H, W = img.shape[:2]
    if fx.lens_blur_px > 0 or fx.far_blur_px_per_m > 0:
        img = _optical_blur(img, fx.blur_sigma_px(depth if depth is not None else np.full((H, W), np.inf)))
    out = img * np.float32(fx.gain)
    if fx.vignette > 0:
        if r2 is None:
            yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
            r2 = ((((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2) / 2.0)[:, :, None]
        out *= 1.0 - np.float32(fx.vignette) * r2
    if fx.blur_px >= 1.0:
        n = int(np.ceil(fx.blur_px)) | 1
        k = np.zeros((n, n), np.float32)
        c = n // 2
        dx, dy = np.cos(fx.blur_angle_rad), np.sin(fx.blur_angle_rad)
        for s in np.linspace(-fx.blur_px / 2, fx.blur_px / 2, 4 * n):
            k[int(round(c + s * dy)), int(round(c + s * dx))] += 1
        out = cv2.filter2D(out, -1, k / k.sum(), borderType=cv2.BORDER_REFLECT)
    if fx.noise_sigma > 0:
        rng = rng or np.random.default_rng()
        s2 = np.float32(fx.noise_sigma ** 2)
        sig = np.sqrt(s2 + np.clip(out, 0, 255) * (s2 / 255.0))
        out += rng.standard_normal(out.shape, dtype=np.float32) * sig
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def render_ground_frame(world: World, intrinsics: Intrinsics, x: float, y: float, yaw_rad: float, pitch_rad: float,
                        roll_rad: float, height_m: float, *, effects: Effects | None = None,
                        rng: np.random.Generator | None = None, gsd_m: float = 0.025) -> np.ndarray:
    """One ground-camera frame (HxWx3 uint8 BGR) at the camera ground point (x, y) (working CRS, m),
    heading ``yaw_rad`` (CCW from east), pitch (positive down), roll, height (m). No effects unless
    given. For many frames build one :class:`FrameRenderer` and call its ``render``."""
    return FrameRenderer(world, intrinsics, gsd_m=gsd_m).render(x, y, yaw_rad, pitch_rad, roll_rad, height_m,
                                                               effects, rng)


def aerial_georef(world: World, gsd_m: float, margin_m: float = 45.0,
                  bounds_map: tuple[float, float, float, float] | None = None) -> RasterGeoref:
    """The aerial's north-up grid: the drive's bounds plus ``margin_m`` (or ``bounds_map`` = (xmin,
    ymin, xmax, ymax) in the working CRS), snapped outwards to the painter's 512-pixel tiles."""
    if bounds_map is None:
        # the drive's corridor (side streets and stubs are within ~40 m of it)
        x0, y0 = world.drive.xy.min(0) - margin_m
        x1, y1 = world.drive.xy.max(0) + margin_m
    else:
        x0, y0 = bounds_map[0] - world.origin_xy[0], bounds_map[1] - world.origin_xy[1]
        x1, y1 = bounds_map[2] - world.origin_xy[0], bounds_map[3] - world.origin_xy[1]
    T = 512 * gsd_m
    i0, j0 = int(np.floor(x0 / T)), int(np.floor(y0 / T))
    i1, j1 = int(np.floor(x1 / T)), int(np.floor(y1 / T))
    w = (i1 - i0 + 1) * 512
    h = (j1 - j0 + 1) * 512
    return RasterGeoref.north_up(world.origin_xy[0] + i0 * T, world.origin_xy[1] + (j1 + 1) * T, gsd_m, w, h, world.crs)


def render_aerial(world: World, gsd_m: float = 0.05, *, blur_px: float = 0.8, jpeg_quality: int = 70,
                  style: Style | None = None, margin_m: float = 45.0,
                  bounds_map: tuple[float, float, float, float] | None = None) -> Orthophoto:
    """The orthophoto of ``world``: the aerial rendition at ``gsd_m`` m/px, north-up, in ``world.crs``,
    blurred (Gaussian sigma ``blur_px``) and JPEG-compressed at ``jpeg_quality`` (0: no compression).
    It covers the drive plus ``margin_m``, or just ``bounds_map`` (xmin, ymin, xmax, ymax; working CRS,
    snapped outwards to 512-pixel tiles) for a quick window."""
    st = style or aerial_style(world)
    geo = aerial_georef(world, gsd_m, margin_m, bounds_map)
    painter = GroundPainter(world, st, gsd_m, 512, cache_tiles=4)
    T = painter.tile_m
    xl = geo.transform[0] - world.origin_xy[0]
    yt = geo.transform[3] - world.origin_xy[1]
    i0 = int(round(xl / T))
    j1 = int(round(yt / T)) - 1
    nx, ny = geo.width // 512, geo.height // 512
    img: np.ndarray = np.empty((geo.height, geo.width, 3), np.uint8)
    for jj in range(ny):
        for ii in range(nx):
            img[jj * 512:(jj + 1) * 512, ii * 512:(ii + 1) * 512] = painter.tile(i0 + ii, j1 - jj)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        dec = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else None
        if dec is None:
            raise RuntimeError("render_aerial: the JPEG round trip of the aerial image failed")
        img = dec
    return Orthophoto(img, geo, np.ones(img.shape[:2], bool), "sim")
