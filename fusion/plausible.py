"""Plausibility before work: does the GPS track touch the orthophoto at all?

Checked before the front end starts (and before an orthophoto in another CRS is reprojected): the
orthophoto's footprint is read from its header (GeoTIFF, VRT, a tile folder; the JSON and the image size
for PNG/JPEG), the GPS positions at the frames' times are put into the orthophoto's own CRS, and

- a track none of whose frames lies on the footprint is refused, with its distance and the likely cause:
  latitude and longitude swapped (tested: swapped, the track would lie on it), a wrong CRS or another
  area's file;
- a track that touches it only partly gives a note with the share of frames on it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.core.errors import InputError

#: frames on the footprint below this share get a note (the rest get no visual fix)
PARTIAL_NOTE_SHARE = 0.9


def footprint(path: Path) -> tuple[tuple[float, float, float, float], str]:
    """(x0, y0, x1, y1) of the orthophoto in its own CRS, and that CRS (as text), from the header only."""
    from fusion.io.aerial import tile_paths

    if path.suffix.lower() in (".png", ".jpg", ".jpeg"):
        from fusion.io.aerial import read_orthophoto

        geo = read_orthophoto(path).georef  # validates aerial.json (these images are small)
        return geo.bounds, geo.crs
    import rasterio

    files = tile_paths(path) if path.is_dir() else [path]
    boxes, crs = [], ""
    for f in files:
        with rasterio.open(f) as ds:
            b = ds.bounds
            boxes.append((b.left, b.bottom, b.right, b.top))
            crs = crs or (f"EPSG:{ds.crs.to_epsg()}" if ds.crs is not None and ds.crs.to_epsg() else
                          (ds.crs.to_wkt() if ds.crs is not None else ""))
    a = np.array(boxes)
    return (float(a[:, 0].min()), float(a[:, 1].min()), float(a[:, 2].max()), float(a[:, 3].max())), crs


def _distance_m(xy: np.ndarray, box: tuple[float, float, float, float]) -> np.ndarray:
    """Per point, the distance (m) to the rectangle (0 inside)."""
    x0, y0, x1, y1 = box
    dx = np.maximum(np.maximum(x0 - xy[:, 0], 0.0), xy[:, 0] - x1)
    dy = np.maximum(np.maximum(y0 - xy[:, 1], 0.0), xy[:, 1] - y1)
    return np.hypot(dx, dy)


def _in_crs(crs: str, lon: np.ndarray, lat: np.ndarray) -> np.ndarray:
    from pyproj import Transformer

    tr = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    x, y = tr.transform(lon, lat)
    return np.column_stack([x, y])


def check_track_on_orthophoto(seq: object) -> list[str]:
    """Refuse (InputError naming gps.csv) a GPS track that never touches the orthophoto; notes otherwise."""
    aerial = getattr(seq, "aerial_path", None)
    gps, frames, root = seq.gps, seq.frames, Path(seq.root)  # type: ignore[attr-defined]
    if aerial is None or len(gps) == 0:
        return []
    box, crs = footprint(Path(aerial))
    if not crs:
        return []
    t = np.clip(frames.t, gps.t[0], gps.t[-1])
    lat, lon = np.interp(t, gps.t, gps.lat_deg), np.interp(t, gps.t, gps.lon_deg)
    with np.errstate(all="ignore"):
        d = _distance_m(_in_crs(crs, lon, lat), box)
    on = d == 0.0
    if on.any():
        share = float(on.mean())
        if share < PARTIAL_NOTE_SHARE:
            return [f"{100 * share:.0f} % of the frames' GPS positions lie on the orthophoto {Path(aerial).name}: "
                    "the others get no visual fix"]
        return []
    nearest = float(np.nanmin(d)) if np.isfinite(d).any() else float("inf")
    swapped_ok = False
    if np.all(np.abs(lon) <= 90):
        with np.errstate(all="ignore"):
            swapped_ok = bool((_distance_m(_in_crs(crs, lat, lon), box) == 0.0).any())
    cause = ("latitude and longitude look swapped in gps.csv (swapped, the track lies on the orthophoto)"
             if swapped_ok else "check gps.csv's lat/lon columns, the orthophoto's CRS and that it shows this drive")
    where = f"{nearest / 1000:.1f} km" if np.isfinite(nearest) else "outside the CRS's area of use"
    raise InputError(root / "gps.csv", f"the GPS track never touches the orthophoto {Path(aerial).name} (its "
                     f"nearest frame is {where} from it): {cause}")
