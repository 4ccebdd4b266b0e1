"""Georeferenced rasters: the orthophoto and BEV grids share one pixel <-> map convention.

Convention (GDAL's): pixel (col, row) = (u, v) with u to the right and v down; integer coordinates
are pixel CENTRES, so the top-left corner of the top-left pixel is (-0.5, -0.5). The affine
``transform`` is in GDAL order ``(x0, a, b, y0, d, e)`` and maps the *corner* frame:
``x = x0 + a * uc + b * vc``, ``y = y0 + d * uc + e * vc`` with ``uc = u + 0.5``, ``vc = v + 0.5``.
A north-up raster has ``b = d = 0`` and ``e < 0``; its ground sample distance is ``a`` metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RasterGeoref:
    """Pixel <-> map for a raster of ``width`` x ``height`` pixels in CRS ``crs`` (a string)."""

    transform: tuple[float, float, float, float, float, float]
    width: int
    height: int
    crs: str = ""

    def __post_init__(self) -> None:
        t = tuple(float(v) for v in self.transform)
        if len(t) != 6 or not all(np.isfinite(t)):
            raise ValueError(f"transform must be 6 finite numbers (GDAL order), got {self.transform}")
        object.__setattr__(self, "transform", t)
        if abs(t[1] * t[5] - t[2] * t[4]) < 1e-300:
            raise ValueError(f"transform {t} is singular")

    # --- constructors -------------------------------------------------------------------------
    @classmethod
    def north_up(cls, x_left: float, y_top: float, gsd_m: float, width: int, height: int,
                 crs: str = "") -> RasterGeoref:
        """A north-up grid whose top-left pixel's top-left corner is at (x_left, y_top)."""
        return cls((x_left, gsd_m, 0.0, y_top, 0.0, -gsd_m), width, height, crs)

    @classmethod
    def centred(cls, x_c: float, y_c: float, gsd_m: float, width: int, height: int, yaw_up_rad: float = np.pi / 2,
                crs: str = "") -> RasterGeoref:
        """A grid whose centre ((width-1)/2, (height-1)/2) is at (x_c, y_c) and whose 'up' (-v)
        direction points along map heading ``yaw_up_rad`` (CCW from east; pi/2 = north-up)."""
        # unit vectors of +u and +v in the map frame
        up = np.array([np.cos(yaw_up_rad), np.sin(yaw_up_rad)])
        right = np.array([up[1], -up[0]])  # up rotated clockwise by 90 deg
        a, d = right * gsd_m
        b, e = -up * gsd_m
        # corner of pixel (-0.5, -0.5) -> map: centre minus half extents
        x0 = x_c - a * (width / 2.0) - b * (height / 2.0)
        y0 = y_c - d * (width / 2.0) - e * (height / 2.0)
        return cls((x0, a, b, y0, d, e), width, height, crs)

    # --- properties ---------------------------------------------------------------------------
    @property
    def is_north_up(self) -> bool:
        t = self.transform
        return t[2] == 0.0 and t[4] == 0.0 and t[1] > 0 and t[5] < 0

    @property
    def gsd_m(self) -> float:
        """Metres per pixel along u (the pixel width)."""
        return float(np.hypot(self.transform[1], self.transform[4]))

    @property
    def matrix(self) -> np.ndarray:
        """3x3 homogeneous matrix mapping pixel-centre (u, v, 1) -> map (x, y, 1)."""
        x0, a, b, y0, d, e = self.transform
        return np.array([[a, b, x0 + 0.5 * (a + b)], [d, e, y0 + 0.5 * (d + e)], [0.0, 0.0, 1.0]])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the raster's outer corners in map units."""
        uv = np.array([[-0.5, -0.5], [self.width - 0.5, -0.5], [-0.5, self.height - 0.5],
                       [self.width - 0.5, self.height - 0.5]])
        xy = self.map_from_px(uv)
        return float(xy[:, 0].min()), float(xy[:, 1].min()), float(xy[:, 0].max()), float(xy[:, 1].max())

    # --- conversions --------------------------------------------------------------------------
    def map_from_px(self, uv_px: np.ndarray) -> np.ndarray:
        """(N, 2) pixel (u, v), centres at integers -> (N, 2) map (x, y) metres."""
        uv = np.asarray(uv_px, dtype=np.float64)
        m = self.matrix
        return uv @ m[:2, :2].T + m[:2, 2]

    def px_from_map(self, xy_m: np.ndarray) -> np.ndarray:
        """(N, 2) map (x, y) metres -> (N, 2) pixel (u, v), centres at integers."""
        xy = np.asarray(xy_m, dtype=np.float64)
        m = self.matrix
        a = m[:2, :2]
        return np.linalg.solve(a, (xy - m[:2, 2]).T).T

    def contains(self, xy_m: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        uv = np.atleast_2d(self.px_from_map(np.atleast_2d(xy_m)))
        return ((uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= self.width - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= self.height - 0.5 - margin_px))

    def sub(self, col0: int, row0: int, width: int, height: int) -> RasterGeoref:
        """The georeference of the sub-window whose top-left pixel is (col0, row0) of this raster."""
        x0, a, b, y0, d, e = self.transform
        return RasterGeoref((x0 + a * col0 + b * row0, a, b, y0 + d * col0 + e * row0, d, e), width, height,
                            self.crs)


@dataclass(frozen=True)
class Orthophoto:
    """An aerial image with its georeference. ``image``: HxW or HxWx3 uint8 BGR; ``valid``: HxW bool
    (alpha or nodata mask; all True where the file has none)."""

    image: np.ndarray
    georef: RasterGeoref
    valid: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        h, w = self.image.shape[:2]
        if (w, h) != (self.georef.width, self.georef.height):
            raise ValueError(f"{self.source}: image is {w}x{h} but the georeference says "
                             f"{self.georef.width}x{self.georef.height}")
        if self.valid.shape != (h, w):
            raise ValueError(f"{self.source}: valid mask shape {self.valid.shape} != image {(h, w)}")
