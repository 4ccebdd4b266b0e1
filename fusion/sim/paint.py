"""Renditions of the ground plane: the world painted into north-up raster tiles.

A :class:`Style` is one rendition (the ground camera's or the aerial photo's): its own texture
noise seed, palette, lighting (sun direction, shadow strength) and which parked cars it sees.
:class:`GroundPainter` paints tiles of ``tile_px`` pixels at a chosen ground sample distance,
aligned to a global grid in local metres (tile (i, j) covers x in [i T, (i+1) T), y in
[j T, (j+1) T), T = tile_px * gsd), cached, and assembles mosaics of any window. Pixel-centre
convention as :class:`fusion.core.raster.RasterGeoref`: pixel (u, v) of a mosaic whose top-left
corner is (x_left, y_top) has its centre at x = x_left + (u + 0.5) gsd, y = y_top - (v + 0.5) gsd.
Nothing allocates a whole-world raster at the fine GSD; only tiles that are asked for exist.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import cast

import cv2
import numpy as np

from fusion.sim.world import World

# material -> (BGR base colour, fine, mid, low noise amplitude as a fraction of the colour)
_GROUND_PALETTE: dict[str, tuple[tuple[float, float, float], float, float, float]] = {
    "grass": ((60, 120, 95), 0.20, 0.14, 0.12),
    "sidewalk": ((150, 158, 162), 0.07, 0.05, 0.06),
    "curb": ((185, 188, 190), 0.05, 0.03, 0.04),
    "asphalt": ((88, 90, 92), 0.10, 0.04, 0.05),
    "patch_dark": ((62, 63, 65), 0.09, 0.05, 0.04),
    "patch_light": ((112, 114, 116), 0.09, 0.05, 0.04),
    "manhole": ((52, 54, 56), 0.15, 0.02, 0.0),
    "marking": ((228, 232, 232), 0.04, 0.05, 0.10),
}


@dataclass(frozen=True)
class Style:
    """One rendition of the world. ``tint`` multiplies BGR; ``sun_az_rad`` (CCW from east) and
    ``sun_elev_rad`` place the shadows; ``cars`` is 'ground' or 'aerial' (which parked-car set);
    ``canopies``: paint tree crowns over the ground (the aerial sees them, the ground camera does
    not: it sees under them)."""

    name: str
    noise_seed: int
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    gain: float = 1.0
    contrast: float = 1.0
    sun_az_rad: float = 0.8
    sun_elev_rad: float = 0.9
    shadow: float = 0.55
    cars: str = "ground"
    canopies: bool = False
    roofs: bool = False
    palette: dict[str, tuple[tuple[float, float, float], float, float, float]] = field(
        default_factory=lambda: dict(_GROUND_PALETTE))


def ground_style(world: World) -> Style:
    rng = np.random.default_rng([world.seed, 1])
    return Style("ground", int(rng.integers(2**31)), tint=(1.0, 1.0, 1.0), gain=1.0,
                 sun_az_rad=float(rng.uniform(-np.pi, np.pi)), sun_elev_rad=float(rng.uniform(0.6, 1.1)),
                 shadow=0.6, cars="ground", canopies=False, roofs=False)


def aerial_style(world: World) -> Style:
    """Another day: other noise, warmer colours, more contrast, other sun, other parked cars, and
    canopies over the road."""
    rng = np.random.default_rng([world.seed, 2])
    pal = dict(_GROUND_PALETTE)
    pal["grass"] = ((50, 105, 90), 0.25, 0.2, 0.2)
    pal["asphalt"] = ((95, 100, 104), 0.08, 0.05, 0.06)
    pal["marking"] = ((215, 225, 230), 0.05, 0.06, 0.15)
    return Style("aerial", int(rng.integers(2**31)), tint=(0.92, 1.0, 1.08), gain=float(rng.uniform(0.95, 1.1)),
                 contrast=1.15, sun_az_rad=float(rng.uniform(-np.pi, np.pi)), sun_elev_rad=float(rng.uniform(0.7, 1.2)),
                 shadow=0.5, cars="aerial", canopies=True, roofs=True, palette=pal)


# ---------------------------------------------------------------------------------------------
# periodic noise layers
# ---------------------------------------------------------------------------------------------
#: (period m, native gsd m, blur sigma px)
_NOISE_LAYERS = ((25.6, 0.025, 0.7), (51.2, 0.2, 1.5), (409.6, 1.6, 2.0))


class _Noise:
    """Three periodic noise layers (std 1) of one style, sampled on any GSD-aligned grid.

    A layer's value at local (x, y) lives at layer pixel (col, row) = (x / g_n - 0.5, -y / g_n - 0.5)
    (g_n its native GSD, wrapped by its period), so every GSD and every tile sees the same field."""

    def __init__(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.base: list[np.ndarray] = []
        for period, g, sig in _NOISE_LAYERS:
            n = int(round(period / g))
            a: np.ndarray = rng.standard_normal((n, n)).astype(np.float32)
            if sig > 0:  # periodic blur: pad by wrapping, blur, crop
                k = int(np.ceil(4 * sig))
                a = cv2.GaussianBlur(np.pad(a, k, mode="wrap"), (0, 0), sig)[k:-k, k:-k]
            a /= max(float(a.std()), 1e-6)
            self.base.append(np.ascontiguousarray(a))
        self._cache: dict[tuple[int, float], np.ndarray] = {}

    def _coarse(self, k: int, gsd: float) -> np.ndarray:
        key = (k, round(gsd, 6))
        hit = self._cache.get(key)
        if hit is None:
            b = self.base[k]
            n = max(1, int(round(_NOISE_LAYERS[k][0] / gsd)))
            hit = b if n == b.shape[0] else cv2.resize(b, (n, n), interpolation=cv2.INTER_AREA)
            self._cache[key] = hit
        return hit

    def grid(self, k: int, gsd: float, col0: int, row0: int, n_cols: int, n_rows: int) -> np.ndarray:
        """Layer ``k`` on the grid of pixel centres x = (col0 + c + 0.5) gsd, y = -(row0 + r + 0.5) gsd
        (c < n_cols, r < n_rows): (n_rows, n_cols) float32."""
        g_n = _NOISE_LAYERS[k][1]
        if gsd >= g_n * 0.999:
            lay = self._coarse(k, gsd)
            P = lay.shape[0]
            return lay[np.ix_((row0 + np.arange(n_rows)) % P, (col0 + np.arange(n_cols)) % P)]
        b = self.base[k]
        P = b.shape[0]
        r = gsd / g_n
        uc = (col0 + np.arange(n_cols) + 0.5) * r - 0.5
        vr = (row0 + np.arange(n_rows) + 0.5) * r - 0.5
        c_lo, r_lo = int(np.floor(uc[0])) - 1, int(np.floor(vr[0])) - 1
        c_hi, r_hi = int(np.ceil(uc[-1])) + 2, int(np.ceil(vr[-1])) + 2
        win = b[np.ix_(np.arange(r_lo, r_hi) % P, np.arange(c_lo, c_hi) % P)]
        mu = np.broadcast_to((uc - c_lo).astype(np.float32)[None, :], (n_rows, n_cols))
        mv = np.broadcast_to((vr - r_lo).astype(np.float32)[:, None], (n_rows, n_cols))
        return cv2.remap(win, np.ascontiguousarray(mu), np.ascontiguousarray(mv), cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)


# ---------------------------------------------------------------------------------------------
# the painter
# ---------------------------------------------------------------------------------------------
_SHIFT = 4  # fractional bits for cv2 drawing


class GroundPainter:
    """Paints one :class:`Style` of a :class:`World` at ``gsd_m`` into cached ``tile_px`` tiles."""

    def __init__(self, world: World, style: Style, gsd_m: float, tile_px: int = 512, cache_tiles: int = 48) -> None:
        self.world = world
        self.style = style
        self.gsd = float(gsd_m)
        self.tile_px = int(tile_px)
        self.tile_m = self.tile_px * self.gsd
        self.noise = _Noise(style.noise_seed)
        self._cache: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self.cache_tiles = cache_tiles
        self._items = self._build_items()
        self._last_mosaic: tuple[tuple[int, int, int, int], tuple[np.ndarray, float, float]] | None = None

    # --- what gets painted, in order, as (bbox, kind, payload) -------------------------------
    def _build_items(self) -> list[tuple[tuple[float, float, float, float], str, object]]:
        w = self.world
        st = self.style
        items: list[tuple[tuple[float, float, float, float], str, object]] = []
        for p in w.polygons:
            items.append((p.bbox, "poly", (p.xy, p.material)))
        cars = w.cars if st.cars == "ground" else w.cars_aerial
        sun = np.array([np.cos(st.sun_az_rad), np.sin(st.sun_az_rad)])
        shadow_len = 1.0 / np.tan(st.sun_elev_rad)
        # shadows: buildings, trees, cars (cast away from the sun)
        for b in w.buildings:
            c = b.corners()
            ext = np.concatenate([c, c - sun * b.z1 * shadow_len])
            hull = cv2.convexHull(ext.astype(np.float32)).reshape(-1, 2).astype(np.float64)
            items.append((_bbox(hull), "shade", (hull, st.shadow)))
        for t in w.trees:
            cxy = np.array([t.cx, t.cy]) - sun * t.crown_z * shadow_len
            items.append(((cxy[0] - t.crown_r, cxy[1] - t.crown_r, cxy[0] + t.crown_r, cxy[1] + t.crown_r), "shade_disc",
                          (cxy, t.crown_r * 0.9, 0.5 + 0.5 * st.shadow)))
        for car in cars:
            c = car.corners()
            ext = np.concatenate([c, c - sun * 0.8 * shadow_len])
            hull = cv2.convexHull(ext.astype(np.float32)).reshape(-1, 2).astype(np.float64)
            items.append((_bbox(hull), "shade", (hull, 0.45)))
            if st.cars == "aerial":
                items.append((_bbox(c), "car_top", car))
            else:
                # the dark ground right under a car (seen between the wheels)
                items.append((_bbox(c), "shade", (_shrink(c, 0.1), 0.3)))
        if st.roofs:
            for b in w.buildings:
                items.append((_bbox(b.corners()), "roof", b))
        if st.canopies:
            for t in w.trees:
                items.append(((t.cx - t.crown_r, t.cy - t.crown_r, t.cx + t.crown_r, t.cy + t.crown_r), "canopy", t))
        for mx, my, r in w.markers:
            items.append(((mx - 3 * r, my - 3 * r, mx + 3 * r, my + 3 * r), "marker", (mx, my, r)))
        return items

    # --- tiles ---------------------------------------------------------------------------------
    def tile(self, i: int, j: int) -> np.ndarray:
        """Tile (i, j): HxWx3 uint8 BGR, covering local x in [i T, (i+1) T), y in [j T, (j+1) T)."""
        key = (i, j)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        img = self._paint(i, j)
        self._cache[key] = img
        if len(self._cache) > self.cache_tiles:
            self._cache.popitem(last=False)
        return img

    def _paint(self, i: int, j: int) -> np.ndarray:
        n = self.tile_px
        g = self.gsd
        x_left = i * self.tile_m
        y_top = (j + 1) * self.tile_m
        tb = (x_left, y_top - self.tile_m, x_left + self.tile_m, y_top)
        pal = self.style.palette

        def px(xy: np.ndarray) -> np.ndarray:
            # local metres -> fixed-point pixel coordinates of this tile (corner frame: centre at +0.5)
            u = (xy[:, 0] - x_left) / g - 0.5
            v = (y_top - xy[:, 1]) / g - 0.5
            return np.round(np.stack([u, v], 1) * (1 << _SHIFT)).astype(np.int32)

        col = np.empty((n, n, 3), np.uint8)
        col[:] = np.array(pal["grass"][0], dtype=np.uint8)
        amp = np.empty((n, n, 3), np.uint8)
        amp[:] = np.array([v * 255 for v in pal["grass"][1:]], dtype=np.uint8)
        shade = np.full((n, n), 255, np.uint8)
        overlay: list[tuple[str, object]] = []
        for bb, kind, payload in self._items:
            if bb[2] < tb[0] or bb[0] > tb[2] or bb[3] < tb[1] or bb[1] > tb[3]:
                continue
            if kind == "poly":
                xy, mat = cast(tuple[np.ndarray, str], payload)
                c, af, am, al = pal[mat]
                pts = [px(xy)]
                cv2.fillPoly(col, pts, c, cv2.LINE_AA, _SHIFT)
                cv2.fillPoly(amp, pts, (af * 255, am * 255, al * 255), cv2.LINE_AA, _SHIFT)
            elif kind == "shade":
                xy, f = cast(tuple[np.ndarray, float], payload)
                cv2.fillPoly(shade, [px(xy)], int(255 * f), cv2.LINE_AA, _SHIFT)
            elif kind == "shade_disc":
                cxy, r, f = cast(tuple[np.ndarray, float, float], payload)
                c = px(np.asarray(cxy)[None])[0]
                cv2.circle(shade, (int(c[0]), int(c[1])), int(round(r / g * (1 << _SHIFT))), int(255 * f), -1,
                           cv2.LINE_AA, _SHIFT)
            else:
                overlay.append((kind, payload))
        # texture: colour * (1 + sum_k amp_k * noise_k)
        tex = np.zeros((n, n), np.float32)
        ampf = amp.astype(np.float32) * (1.0 / 255.0)
        for k in range(3):
            tex += ampf[:, :, k] * self.noise.grid(k, g, i * n, -(j + 1) * n, n, n)
        out = col.astype(np.float32) * (1.0 + tex)[:, :, None]
        out *= (shade.astype(np.float32) * (1.0 / 255.0))[:, :, None]
        for kind, payload in overlay:
            self._paint_overlay(out, kind, payload, px, (i * n, -(j + 1) * n))
        st = self.style
        out *= np.array(st.tint, np.float32) * st.gain
        if st.contrast != 1.0:
            out = (out - 110.0) * st.contrast + 110.0
        return np.clip(out, 0, 255).astype(np.uint8)

    def _paint_overlay(self, out: np.ndarray, kind: str, payload: object, px, origin: tuple[int, int]) -> None:
        g = self.gsd
        if kind == "car_top":
            car = payload
            c = car.corners()  # type: ignore[attr-defined]
            col = np.array(car.color, np.float32)  # type: ignore[attr-defined]
            layer = np.zeros(out.shape[:2], np.uint8)
            cv2.fillPoly(layer, [px(c)], 255, cv2.LINE_AA, _SHIFT)
            _blend(out, layer, col)
            # windscreen and rear window: dark bands across the car
            for f0, f1, shade in ((0.12, 0.30, 0.25), (-0.38, -0.25, 0.3)):
                band = _car_band(car, f0, f1)
                layer[:] = 0
                cv2.fillPoly(layer, [px(band)], 255, cv2.LINE_AA, _SHIFT)
                _blend(out, layer, col * shade)
        elif kind == "roof":
            b = payload
            layer = np.zeros(out.shape[:2], np.uint8)
            cv2.fillPoly(layer, [px(b.corners())], 255, cv2.LINE_AA, _SHIFT)  # type: ignore[attr-defined]
            rc = np.array(b.color, np.float32) * 0.7  # type: ignore[attr-defined]
            _blend(out, layer, rc)
        elif kind == "canopy":
            t = payload
            c = px(np.array([[t.cx, t.cy]]))[0]  # type: ignore[attr-defined]
            layer = np.zeros(out.shape[:2], np.uint8)
            cv2.circle(layer, (int(c[0]), int(c[1])), int(round(t.crown_r / g * (1 << _SHIFT))), 255, -1,  # type: ignore[attr-defined]
                       cv2.LINE_AA, _SHIFT)
            leaf = self.noise.grid(1, g, origin[0], origin[1], out.shape[1], out.shape[0])
            m = layer > 0
            a = (layer[m].astype(np.float32) / 255.0)[:, None]
            foliage = np.array([40, 95, 60], np.float32)[None, :] * (1 + 0.35 * leaf[m])[:, None]
            out[m] = out[m] * (1 - a) + foliage * a
        elif kind == "marker":
            mx, my, r = cast(tuple[float, float, float], payload)
            sq = np.array([[mx - 3 * r, my - 3 * r], [mx + 3 * r, my - 3 * r], [mx + 3 * r, my + 3 * r],
                           [mx - 3 * r, my + 3 * r]])
            layer = np.zeros(out.shape[:2], np.uint8)
            cv2.fillPoly(layer, [px(sq)], 255, cv2.LINE_AA, _SHIFT)
            _blend(out, layer, np.array([10, 10, 10], np.float32))
            layer[:] = 0
            c = px(np.array([[mx, my]]))[0]
            cv2.circle(layer, (int(c[0]), int(c[1])), int(round(r / g * (1 << _SHIFT))), 255, -1, cv2.LINE_AA, _SHIFT)
            _blend(out, layer, np.array([250, 250, 250], np.float32))

    # --- mosaics -------------------------------------------------------------------------------
    def tile_range(self, xmin: float, ymin: float, xmax: float, ymax: float) -> tuple[int, int, int, int]:
        T = self.tile_m
        return (int(np.floor(xmin / T)), int(np.floor(ymin / T)), int(np.floor(xmax / T)), int(np.floor(ymax / T)))

    def mosaic(self, xmin: float, ymin: float, xmax: float, ymax: float) -> tuple[np.ndarray, float, float]:
        """The tiles covering the local window; returns (image, x_left, y_top) of the mosaic's
        top-left pixel corner in local metres."""
        i0, j0, i1, j1 = self.tile_range(xmin, ymin, xmax, ymax)
        key = (i0, j0, i1, j1)
        if self._last_mosaic is not None and self._last_mosaic[0] == key:
            return self._last_mosaic[1]
        n = self.tile_px
        img = np.empty(((j1 - j0 + 1) * n, (i1 - i0 + 1) * n, 3), np.uint8)
        for j in range(j0, j1 + 1):
            r = (j1 - j) * n
            for i in range(i0, i1 + 1):
                c = (i - i0) * n
                img[r:r + n, c:c + n] = self.tile(i, j)
        res = (img, i0 * self.tile_m, (j1 + 1) * self.tile_m)
        self._last_mosaic = (key, res)
        return res

    def sample_points(self, p: np.ndarray) -> np.ndarray:
        """Bilinear samples at finite (N, 2) local metres -> (N, 3) float32 BGR."""
        img, x_left, y_top = self.mosaic(p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max())
        m = len(p)
        cols = 1024
        rows = -(-m // cols)
        u = np.zeros(rows * cols, np.float32)
        v = np.zeros(rows * cols, np.float32)
        u[:m] = (p[:, 0] - x_left) * (1.0 / self.gsd) - 0.5
        v[:m] = (y_top - p[:, 1]) * (1.0 / self.gsd) - 0.5
        got = cv2.remap(img, u.reshape(rows, cols), v.reshape(rows, cols), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return got.reshape(-1, 3)[:m].astype(np.float32)

    def sample(self, xy_local: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """Bilinear samples of the painting at (H*W, 2) local metres -> HxWx3 uint8 (NaN -> 0)."""
        ok = np.isfinite(xy_local).all(1)
        out = np.zeros((shape[0] * shape[1], 3), np.uint8)
        if not ok.any():
            return out.reshape(shape[0], shape[1], 3)
        p = xy_local[ok]
        img, x_left, y_top = self.mosaic(p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max())
        # remap wants maps under 32767 rows: lay the queries out 1024 wide
        m = len(p)
        cols = 1024
        rows = -(-m // cols)
        u = np.zeros(rows * cols, np.float32)
        v = np.zeros(rows * cols, np.float32)
        u[:m] = (p[:, 0] - x_left) / self.gsd - 0.5
        v[:m] = (y_top - p[:, 1]) / self.gsd - 0.5
        got = cv2.remap(img, u.reshape(rows, cols), v.reshape(rows, cols), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        out[ok] = got.reshape(-1, 3)[:m]
        return out.reshape(shape[0], shape[1], 3)


def _bbox(xy: np.ndarray) -> tuple[float, float, float, float]:
    return float(xy[:, 0].min()), float(xy[:, 1].min()), float(xy[:, 0].max()), float(xy[:, 1].max())


def _shrink(c: np.ndarray, m: float) -> np.ndarray:
    cen = c.mean(0)
    d = c - cen
    n = np.linalg.norm(d, axis=1, keepdims=True)
    return cen + d * np.maximum(n - m, 0) / np.maximum(n, 1e-9)


def _car_band(car: object, f0: float, f1: float) -> np.ndarray:
    """A band across the car between fractions f0..f1 of its length (from the centre, + forward)."""
    c, s = np.cos(car.yaw), np.sin(car.yaw)  # type: ignore[attr-defined]
    L, W = car.length, car.width * 0.9  # type: ignore[attr-defined]
    loc = np.array([[f1 * L, W / 2], [f0 * L, W / 2], [f0 * L, -W / 2], [f1 * L, -W / 2]])
    return loc @ np.array([[c, s], [-s, c]]) + [car.cx, car.cy]  # type: ignore[attr-defined]


def _blend(out: np.ndarray, layer: np.ndarray, color: np.ndarray) -> None:
    m = layer > 0
    if not m.any():
        return
    a = (layer[m].astype(np.float32) / 255.0)[:, None]
    out[m] = out[m] * (1 - a) + color[None, :] * a
