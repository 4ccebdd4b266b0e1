"""Reproject an orthophoto into the working CRS (only when its CRS differs)."""

from __future__ import annotations

import numpy as np

from fusion.core.geodesy import WorkingFrame
from fusion.core.raster import Orthophoto, RasterGeoref


def reproject_orthophoto(ortho: Orthophoto, working: WorkingFrame) -> Orthophoto:
    """Warp ``ortho`` onto a north-up grid of the same ground sample distance in ``working``."""
    import rasterio.warp
    from rasterio.crs import CRS as RioCRS
    from rasterio.transform import Affine

    src = ortho.georef
    x0, a, b, y0, d, e = src.transform
    src_crs = RioCRS.from_user_input(src.crs)
    dst_crs = RioCRS.from_wkt(working.crs.to_wkt())
    transform, w, h = rasterio.warp.calculate_default_transform(
        src_crs, dst_crs, src.width, src.height, *_bounds(src), resolution=src.gsd_m)
    bands = np.transpose(ortho.image if ortho.image.ndim == 3 else ortho.image[:, :, None], (2, 0, 1))
    out = np.zeros((bands.shape[0], h, w), dtype=np.uint8)
    valid = np.zeros((h, w), dtype=np.uint8)
    src_aff = Affine(a, b, x0, d, e, y0)
    rasterio.warp.reproject(bands, out, src_transform=src_aff, src_crs=src_crs, dst_transform=transform,
                            dst_crs=dst_crs, resampling=rasterio.warp.Resampling.bilinear)
    rasterio.warp.reproject(ortho.valid.astype(np.uint8), valid, src_transform=src_aff, src_crs=src_crs,
                            dst_transform=transform, dst_crs=dst_crs,
                            resampling=rasterio.warp.Resampling.nearest)
    img = np.ascontiguousarray(np.transpose(out, (1, 2, 0)))
    geo = RasterGeoref((transform.c, transform.a, transform.b, transform.f, transform.d, transform.e), w, h,
                       working.name)
    return Orthophoto(img if ortho.image.ndim == 3 else img[:, :, 0], geo, valid > 0, ortho.source)


def _bounds(g: RasterGeoref) -> tuple[float, float, float, float]:
    return g.bounds
