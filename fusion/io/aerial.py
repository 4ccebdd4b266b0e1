"""Read and write orthophotos: GeoTIFF (rasterio) or PNG/JPEG + a JSON georeference."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from fusion.core.errors import InputError
from fusion.core.geodesy import parse_crs
from fusion.core.raster import Orthophoto, RasterGeoref
from fusion.io.csvtable import atomic_write_bytes, atomic_write_text


def find_aerial(root: Path) -> Path | None:
    """The sequence's orthophoto: aerial.tif/.tiff, else aerial.png/.jpg/.jpeg with aerial.json."""
    for name in ("aerial.tif", "aerial.tiff"):
        if (root / name).exists():
            return root / name
    for name in ("aerial.png", "aerial.jpg", "aerial.jpeg"):
        if (root / name).exists():
            return root / name
    return None


def _check_georef(path: Path, crs_text: str, transform: tuple[float, ...]) -> None:
    try:
        crs = parse_crs(crs_text)
    except ValueError as e:
        raise InputError(path, f"CRS: {e}") from None
    if not crs.is_projected:
        raise InputError(path, f"CRS {crs_text!r} is not projected; expected a projected CRS in metres", field="crs")
    _, a, b, _, d, e_ = transform
    if b != 0 or d != 0:
        raise InputError(path, f"the orthophoto is rotated (transform {list(transform)}); expected north-up "
                         "(rotation terms 0)", field="transform")
    if not (a > 0 and e_ < 0):
        raise InputError(path, f"the orthophoto is not north-up (pixel width {a}, pixel height {e_}); expected "
                         "a positive width and a negative height", field="transform")


def read_orthophoto(path: Path) -> Orthophoto:
    """Load an orthophoto as BGR uint8 with its georeference and a validity mask."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if path.suffix.lower() in (".tif", ".tiff"):
        return _read_geotiff(path)
    return _read_png_json(path)


def _to_bgr_u8(bands: np.ndarray, path: Path) -> np.ndarray:
    # bands: (C, H, W)
    if bands.dtype != np.uint8:
        b = bands.astype(np.float64)
        lo, hi = np.nanpercentile(b, 0.5), np.nanpercentile(b, 99.5)
        bands = np.clip((b - lo) / max(hi - lo, 1e-9) * 255.0, 0, 255).astype(np.uint8)
    if bands.shape[0] == 1:
        img = bands[0]
        return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    if bands.shape[0] >= 3:
        # GDAL's band order is R, G, B; interleaved by cv2.merge (a 49-Mpx orthophoto: 0.28 s against
        # 0.79 s for numpy's strided transpose copy)
        return cv2.merge([np.ascontiguousarray(bands[k]) for k in (2, 1, 0)])
    raise InputError(path, f"expected 1, 3 or 4 bands, got {bands.shape[0]}")


def _read_geotiff(path: Path) -> Orthophoto:
    import rasterio
    from rasterio.errors import RasterioIOError

    try:
        ds = rasterio.open(path)
    except RasterioIOError as e:
        raise InputError(path, f"not a readable GeoTIFF ({e})") from None
    with ds:
        if ds.crs is None:
            raise InputError(path, "the GeoTIFF has no CRS; expected a projected CRS in metres", field="crs")
        t = ds.transform
        transform = (t.c, t.a, t.b, t.f, t.d, t.e)
        if ds.transform.is_identity:
            raise InputError(path, "the GeoTIFF has no geotransform", field="transform")
        _check_georef(path, ds.crs.to_wkt(), transform)
        data = ds.read()
        count = ds.count
        interp = [ci.name for ci in ds.colorinterp]
        valid = np.ones((ds.height, ds.width), dtype=bool)
        if count in (2, 4) and (interp and interp[-1] == "alpha"):
            valid = data[-1] > 0
            data = data[:-1]
        elif count == 4:
            valid = data[3] > 0
            data = data[:3]
        if ds.nodata is not None:
            valid &= ~np.all(data == ds.nodata, axis=0)
        epsg = ds.crs.to_epsg()
        crs_text = f"EPSG:{epsg}" if epsg else ds.crs.to_wkt()
        img = _to_bgr_u8(data, path)
        geo = RasterGeoref(transform, ds.width, ds.height, crs_text)
    return Orthophoto(img, geo, valid, str(path))


def _read_png_json(path: Path) -> Orthophoto:
    jpath = path.with_suffix(".json")
    if not jpath.exists():
        raise InputError(jpath, f"missing: {path.name} needs its georeference in {jpath.name}")
    try:
        meta = json.loads(jpath.read_text())
    except json.JSONDecodeError as e:
        raise InputError(jpath, f"not valid JSON ({e.msg})", line=e.lineno) from None
    if not isinstance(meta, dict):
        raise InputError(jpath, "expected a JSON object with 'crs' and 'transform'")
    for key in ("crs", "transform"):
        if key not in meta:
            raise InputError(jpath, "missing key; expected 'crs' and 'transform'", field=key)
    tr = meta["transform"]
    if not (isinstance(tr, list) and len(tr) == 6 and all(isinstance(v, (int, float)) for v in tr)):
        raise InputError(jpath, f"expected 6 numbers in GDAL order, got {tr!r}", field="transform")
    if not isinstance(meta["crs"], str):
        raise InputError(jpath, f"expected a CRS string such as 'EPSG:32632', got {meta['crs']!r}", field="crs")
    transform = tuple(float(v) for v in tr)
    _check_georef(jpath, meta["crs"], transform)
    raw = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED) if raw.size else None
    if img is None:
        raise InputError(path, "not a readable image")
    valid = np.ones(img.shape[:2], dtype=bool)
    if img.ndim == 3 and img.shape[2] == 4:
        valid = img[:, :, 3] > 0
        img = img[:, :, :3]
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    geo = RasterGeoref(transform, img.shape[1], img.shape[0], meta["crs"])  # type: ignore[arg-type]
    return Orthophoto(np.ascontiguousarray(img), geo, valid, str(path))


def write_orthophoto(path: Path, ortho: Orthophoto, *, jpeg_quality: int = 90) -> None:
    """Write a GeoTIFF (``.tif``) or an image + ``.json`` georeference, atomically."""
    path = Path(path)
    geo = ortho.georef
    if path.suffix.lower() in (".tif", ".tiff"):
        import rasterio
        from rasterio.transform import Affine

        x0, a, b, y0, d, e = geo.transform
        tmp = path.with_name(f".{path.name}.tmp")
        rgb = ortho.image[:, :, ::-1] if ortho.image.ndim == 3 else ortho.image[:, :, None]
        bands = np.transpose(rgb, (2, 0, 1))
        with rasterio.open(tmp, "w", driver="GTiff", width=geo.width, height=geo.height, count=bands.shape[0],
                           dtype="uint8", crs=geo.crs, transform=Affine(a, b, x0, d, e, y0),
                           compress="deflate", photometric="RGB" if bands.shape[0] == 3 else "MINISBLACK") as ds:
            ds.write(bands)
        tmp.replace(path)
        return
    ext = path.suffix.lower()
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if ext in (".jpg", ".jpeg") else []
    ok, buf = cv2.imencode(ext, ortho.image, params)
    if not ok:
        raise OSError(f"{path}: cannot encode image")
    atomic_write_bytes(path, buf.tobytes())
    atomic_write_text(path.with_suffix(".json"), json.dumps({"crs": geo.crs, "transform": list(geo.transform)}))
