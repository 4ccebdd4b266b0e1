"""Cut a simulated orthophoto the way real ones arrive: a strip along the road, a tile that ends at the
road's side, or several tiles. Everything outside what is kept becomes nodata (``valid`` False, pixels 0).

Positions are map metres in the orthophoto's CRS (x east, y north).
"""

from __future__ import annotations

import cv2
import numpy as np

from fusion.core.raster import Orthophoto


def with_valid(ortho: Orthophoto, keep: np.ndarray) -> Orthophoto:
    """``ortho`` with nodata wherever ``keep`` (HxW bool) is False: pixels zeroed, ``valid`` cleared."""
    valid = ortho.valid & keep
    img = ortho.image.copy()
    img[~valid] = 0
    return Orthophoto(img, ortho.georef, valid, ortho.source)


def corridor_mask(ortho: Orthophoto, track_xy_m: np.ndarray, half_width_m: float) -> np.ndarray:
    """HxW bool: the pixels whose centre lies within ``half_width_m`` of the polyline ``track_xy_m`` (N, 2)."""
    g = ortho.georef
    uv = g.px_from_map(np.asarray(track_xy_m, dtype=np.float64))
    line = np.full((g.height, g.width), 255, np.uint8)
    pts = np.round(uv * 16).astype(np.int32).reshape(-1, 1, 2)  # 4 fractional bits: sub-pixel polyline
    cv2.polylines(line, [pts], False, 0, 1, cv2.LINE_8, 4)
    dist_px = cv2.distanceTransform(line, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return dist_px * g.gsd_m <= half_width_m


def cut_to_corridor(ortho: Orthophoto, track_xy_m: np.ndarray, half_width_m: float) -> Orthophoto:
    """Only a strip of ``half_width_m`` either side of the track is kept; nodata elsewhere."""
    return with_valid(ortho, corridor_mask(ortho, track_xy_m, half_width_m))


def cut_beside_track(ortho: Orthophoto, track_xy_m: np.ndarray, offset_m: float, side: int = 1) -> Orthophoto:
    """Only the ground on one side of a straight edge along the track is kept: the edge is the track's
    least-squares line shifted ``offset_m`` to the other side; ``side`` +1 keeps the left of the direction
    of travel, -1 the right. For short, nearly straight drives: a tile that ends beside the road."""
    g = ortho.georef
    track = np.asarray(track_xy_m, dtype=np.float64)
    c = track.mean(axis=0)
    _, _, vt = np.linalg.svd(track - c, full_matrices=False)
    d = vt[0] if vt[0] @ (track[-1] - track[0]) >= 0 else -vt[0]  # unit direction of travel
    left = np.array([-d[1], d[0]])
    # signed distance to the left of the line, per pixel centre: linear in (u, v)
    m = g.matrix
    vv, uu = np.mgrid[0:g.height, 0:g.width].astype(np.float32)
    a_u, a_v = float(left @ m[:2, 0]), float(left @ m[:2, 1])
    dist0 = float(left @ (m[:2, 2] - c))
    keep = side * (a_u * uu + a_v * vv + dist0) >= -offset_m
    return with_valid(ortho, keep)


def crop(ortho: Orthophoto, col0: int, row0: int, width: int, height: int) -> Orthophoto:
    """The sub-raster whose top-left pixel is (col0, row0) of ``ortho``, with its georeference."""
    sl = (slice(row0, row0 + height), slice(col0, col0 + width))
    return Orthophoto(np.ascontiguousarray(ortho.image[sl]), ortho.georef.sub(col0, row0, width, height),
                      np.ascontiguousarray(ortho.valid[sl]), ortho.source)


def split_columns(ortho: Orthophoto, n: int, overlap_px: int = 0) -> list[Orthophoto]:
    """``n`` tiles side by side (west to east), each sharing ``overlap_px`` columns with the next."""
    w = ortho.georef.width
    edges = np.linspace(0, w, n + 1).round().astype(int)
    return [crop(ortho, int(edges[k]), 0, int(min(edges[k + 1] + overlap_px, w) - edges[k]), ortho.georef.height)
            for k in range(n)]
