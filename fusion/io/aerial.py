"""Read and write orthophotos: GeoTIFF (rasterio), a GDAL VRT, a folder of GeoTIFF tiles read as one
mosaic, or PNG/JPEG + a JSON georeference.

Validity (``Orthophoto.valid``): an alpha band, else the file's nodata value, else its GDAL mask band; a
file that declares none of them has its black fill (0 in every band, connected to the border) and, for a
VRT, the gaps between its source tiles marked as nodata.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape as xml_escape

import cv2
import numpy as np

from fusion.core.errors import InputError
from fusion.core.geodesy import parse_crs
from fusion.core.raster import Orthophoto, RasterGeoref
from fusion.io.csvtable import atomic_write_bytes, atomic_write_text

#: the file names a single orthophoto may have, in the order they are looked for
_SINGLE = ("aerial.tif", "aerial.tiff", "aerial.vrt")
_IMAGES = ("aerial.png", "aerial.jpg", "aerial.jpeg")
_TILE_SUFFIXES = (".tif", ".tiff")


def find_aerial(root: Path) -> Path | None:
    """The sequence's orthophoto: aerial.tif/.tiff, else aerial.vrt (a GDAL mosaic), else the folder
    aerial/ when it holds GeoTIFF tiles (read as one mosaic), else aerial.png/.jpg/.jpeg with aerial.json."""
    for name in _SINGLE:
        if (root / name).is_file():
            return root / name
    if (root / "aerial").is_dir() and tile_paths(root / "aerial"):
        return root / "aerial"
    for name in _IMAGES:
        if (root / name).exists():
            return root / name
    return None


def tile_paths(folder: Path) -> list[Path]:
    """The GeoTIFF tiles of a mosaic folder (``*.tif``, ``*.tiff``, not hidden), sorted by name."""
    return sorted(p for p in Path(folder).iterdir()
                  if p.is_file() and p.suffix.lower() in _TILE_SUFFIXES and not p.name.startswith("."))


def _check_georef(path: Path, crs_text: str, transform: tuple[float, ...]) -> None:
    if not all(math.isfinite(v) for v in transform):
        raise InputError(path, f"transform {list(transform)} has non-finite numbers; expected 6 finite numbers",
                         field="transform")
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
    """Load an orthophoto as BGR uint8 with its georeference and a validity mask: a GeoTIFF, a GDAL VRT,
    a folder of GeoTIFF tiles (one mosaic; :func:`read_mosaic`) or a PNG/JPEG with its .json."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "file not found")
    if path.is_dir():
        return read_mosaic(tile_paths(path), folder=path)
    if path.suffix.lower() in (*_TILE_SUFFIXES, ".vrt"):
        r = _read_raster(path)
        return Orthophoto(_to_bgr_u8(r.bands, r.valid, path), r.georef, r.valid, str(path))
    return _read_png_json(path)


def _to_bgr_u8(bands: np.ndarray, valid: np.ndarray, path: Path) -> np.ndarray:
    # bands: (C, H, W); a non-uint8 raster is stretched over its valid pixels' 0.5-99.5 percentiles
    if bands.dtype != np.uint8:
        b = bands.astype(np.float64)
        data = b[:, valid]
        data = data[np.isfinite(data)]
        lo, hi = (np.percentile(data, 0.5), np.percentile(data, 99.5)) if data.size else (0.0, 1.0)
        bands = np.clip(np.nan_to_num((b - lo) / max(hi - lo, 1e-9) * 255.0), 0, 255).astype(np.uint8)
        bands[:, ~valid] = 0
    if bands.shape[0] == 1:
        img = bands[0]
        return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    if bands.shape[0] >= 3:
        # GDAL's band order is R, G, B; interleaved by cv2.merge (a 49-Mpx orthophoto: 0.28 s against
        # 0.79 s for numpy's strided transpose copy)
        return cv2.merge([np.ascontiguousarray(bands[k]) for k in (2, 1, 0)])
    raise InputError(path, f"expected 1, 3 or 4 bands, got {bands.shape[0]}")


def all_bands(bands: np.ndarray, test: Any) -> np.ndarray:
    """HxW bool: ``test(band)`` holds in every band. Band by band: ``np.all(..., axis=0)`` over a
    (C, H, W) stack took 4 s on a 10752 x 8192 orthophoto, this 0.1 s."""
    out = np.asarray(test(bands[0]), dtype=bool)
    for b in bands[1:]:
        out &= test(b)
    return out


def black_collar(bands: np.ndarray) -> np.ndarray:
    """HxW bool: the pixels that are 0 in every band and connected (8-neighbour) to the raster's border:
    the black fill around a tile whose file declares no nodata, alpha or mask. Black inside the
    image (a shadow, a dark roof) is left valid."""
    zero = all_bands(bands, lambda b: b == 0)
    if not (zero[0].any() or zero[-1].any() or zero[:, 0].any() or zero[:, -1].any()):
        return np.zeros(zero.shape, bool)
    # a zero ring around the raster joins every border pixel; one flood fill from its corner marks the collar
    z = np.pad(zero.astype(np.uint8), 1, constant_values=1)
    cv2.floodFill(z, np.zeros((z.shape[0] + 2, z.shape[1] + 2), np.uint8), (0, 0), 2, flags=8)
    return z[1:-1, 1:-1] == 2


@dataclass
class _Raster:
    """One file's bands (C, H, W, alpha removed, dtype as stored), validity, georeference and CRS."""

    bands: np.ndarray
    valid: np.ndarray
    georef: RasterGeoref
    crs: Any  # rasterio CRS, for comparing tiles


def _read_raster(path: Path) -> _Raster:
    import rasterio
    from rasterio.enums import MaskFlags
    from rasterio.errors import RasterioIOError

    kind = "VRT" if path.suffix.lower() == ".vrt" else "GeoTIFF"
    try:
        ds = rasterio.open(path)
    except RasterioIOError as e:
        raise InputError(path, f"not a readable {kind} ({e})") from None
    with ds:
        if ds.crs is None:
            raise InputError(path, f"the {kind} has no CRS; expected a projected CRS in metres", field="crs")
        t = ds.transform
        transform = (t.c, t.a, t.b, t.f, t.d, t.e)
        if ds.transform.is_identity:
            raise InputError(path, f"the {kind} has no geotransform", field="transform")
        _check_georef(path, ds.crs.to_wkt(), transform)
        data = ds.read()
        interp = [ci.name for ci in ds.colorinterp]
        valid = np.ones((ds.height, ds.width), dtype=bool)
        declared = False  # whether the file says where its data is (alpha, nodata or a mask band)
        if (ds.count in (2, 4) and interp and interp[-1] == "alpha") or ds.count == 4:
            valid = data[-1] > 0
            data = data[:-1]
            declared = True
        if ds.nodata is not None:
            nd = ds.nodata
            valid &= ~all_bands(data, np.isnan if np.isnan(nd) else (lambda b: b == nd))
            declared = True
        if not declared and MaskFlags.per_dataset in ds.mask_flag_enums[0]:
            valid &= ds.dataset_mask() > 0
            declared = True
        if np.issubdtype(data.dtype, np.floating):
            valid &= all_bands(data, np.isfinite)
        if not declared:
            if kind == "VRT":
                valid &= _source_footprints(ds)
            valid &= ~black_collar(data)
        epsg = ds.crs.to_epsg()
        crs_text = f"EPSG:{epsg}" if epsg else ds.crs.to_wkt()
        return _Raster(data, valid, RasterGeoref(transform, ds.width, ds.height, crs_text), ds.crs)


def _source_footprints(ds: Any) -> np.ndarray:
    """HxW bool: the pixels of a VRT that one of its source files covers (a mosaic's gaps read as 0)."""
    import rasterio
    from rasterio.windows import from_bounds

    out = np.zeros((ds.height, ds.width), dtype=bool)
    own = Path(ds.name).resolve()
    for f in ds.files:
        if Path(f).resolve() == own:
            continue
        with rasterio.open(f) as src:
            w = from_bounds(*src.bounds, transform=ds.transform)
        r0, c0 = max(int(round(w.row_off)), 0), max(int(round(w.col_off)), 0)
        r1, c1 = int(round(w.row_off + w.height)), int(round(w.col_off + w.width))
        out[r0:max(r1, r0), c0:max(c1, c0)] = True
    return out


def read_mosaic(paths: list[Path], folder: Path | None = None) -> Orthophoto:
    """GeoTIFF tiles as one orthophoto on the first tile's pixel grid (names sorted; where tiles overlap, the
    first valid pixel wins). Tiles on another grid (pixel size, or an origin off by a fraction of a pixel) are
    resampled onto it (bilinear). Every tile must have the same CRS and band count; InputError otherwise."""
    where = folder if folder is not None else (paths[0].parent if paths else Path("."))
    if not paths:
        raise InputError(where, "no GeoTIFF tiles (*.tif, *.tiff) in the orthophoto folder")
    tiles = [_read_raster(Path(p)) for p in paths]
    first = tiles[0]
    for p, t in zip(paths[1:], tiles[1:], strict=True):
        if t.crs != first.crs:
            raise InputError(p, f"CRS {t.georef.crs} differs from {first.georef.crs} of {Path(paths[0]).name}; "
                             "the tiles of an orthophoto mosaic must share one CRS", field="crs")
        if t.bands.shape[0] != first.bands.shape[0]:
            raise InputError(p, f"{t.bands.shape[0]} colour bands, {Path(paths[0]).name} has "
                             f"{first.bands.shape[0]}; the tiles of a mosaic must have the same bands")
    grid = mosaic_grid([t.georef for t in tiles])
    dtype = np.result_type(*[t.bands.dtype for t in tiles])
    bands = np.zeros((first.bands.shape[0], grid.height, grid.width), dtype)
    valid = np.zeros((grid.height, grid.width), bool)
    for t in tiles:
        _paste(t, grid, bands, valid)
    return Orthophoto(_to_bgr_u8(bands, valid, where), grid, valid, str(where))


def mosaic_grid(georefs: list[RasterGeoref]) -> RasterGeoref:
    """The north-up grid of the first georeference's pixel size and alignment that covers all of them."""
    x0, a, _, y0, _, e = georefs[0].transform
    b = np.array([g.bounds for g in georefs])
    col0 = np.floor((b[:, 0].min() - x0) / a + 1e-6)
    row0 = np.floor((y0 - b[:, 3].max()) / -e + 1e-6)
    col1 = np.ceil((b[:, 2].max() - x0) / a - 1e-6)
    row1 = np.ceil((y0 - b[:, 1].min()) / -e - 1e-6)
    return RasterGeoref((x0 + col0 * a, a, 0.0, y0 + row0 * e, 0.0, e), int(col1 - col0), int(row1 - row0),
                        georefs[0].crs)


def _paste(t: _Raster, grid: RasterGeoref, bands: np.ndarray, valid: np.ndarray) -> None:
    """Tile ``t`` into the mosaic's ``bands`` (C, H, W) and ``valid`` where no earlier tile has data."""
    M = np.linalg.inv(t.georef.matrix) @ grid.matrix  # mosaic px -> tile px
    off = M[:2, 2]
    if np.allclose(M[:2, :2], np.eye(2), atol=1e-9) and np.allclose(off, np.round(off), atol=1e-3):
        c, r = -int(round(off[0])), -int(round(off[1]))  # the tile's top-left in mosaic pixels
        h, w = t.valid.shape
        r0, c0, r1, c1 = max(r, 0), max(c, 0), min(r + h, grid.height), min(c + w, grid.width)
        src_valid = t.valid[r0 - r:r1 - r, c0 - c:c1 - c]
        src = t.bands[:, r0 - r:r1 - r, c0 - c:c1 - c]
        dst_valid = valid[r0:r1, c0:c1]
        take = src_valid & ~dst_valid
        bands[:, r0:r1, c0:c1][:, take] = src[:, take]
        dst_valid |= take
        return
    # another grid: resample the tile (bilinear; validity by nearest neighbour)
    size = (grid.width, grid.height)
    A = M[:2].astype(np.float64)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    tv = cv2.warpAffine(t.valid.astype(np.uint8), A, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
    take = tv & ~valid
    for k in range(t.bands.shape[0]):
        src = t.bands[k] if t.bands.dtype in (np.uint8, np.uint16, np.float32) else t.bands[k].astype(np.float32)
        band = cv2.warpAffine(src, A, size, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        bands[k][take] = band[take]
    valid |= take


def _read_json_object(path: Path) -> Any:
    """A JSON file's value; InputError naming it when unreadable, not UTF-8, not JSON or with a key twice."""
    def unique(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        keys = [k for k, _ in pairs]
        dup = next((k for k in keys if keys.count(k) > 1), None)
        if dup is not None:
            raise InputError(path, "is given twice; expected each key once", field=dup)
        return dict(pairs)

    try:
        text = path.read_bytes().decode("utf-8-sig")
    except OSError as e:
        raise InputError(path, f"cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise InputError(path, f"not UTF-8 text (byte {e.start})") from None
    try:
        return json.loads(text, object_pairs_hook=unique)
    except json.JSONDecodeError as e:
        raise InputError(path, f"not valid JSON ({e.msg})", line=e.lineno) from None
    except (ValueError, RecursionError) as e:  # an integer of more than 4300 digits, nesting too deep
        raise InputError(path, f"not valid JSON ({str(e)[:80]})") from None


def _read_png_json(path: Path) -> Orthophoto:
    jpath = path.with_suffix(".json")
    if not jpath.exists():
        raise InputError(jpath, f"missing: {path.name} needs its georeference in {jpath.name}")
    meta = _read_json_object(jpath)
    if not isinstance(meta, dict):
        raise InputError(jpath, "expected a JSON object with 'crs' and 'transform'")
    for key in ("crs", "transform"):
        if key not in meta:
            raise InputError(jpath, "missing key; expected 'crs' and 'transform'", field=key)
    tr = meta["transform"]
    # json reads NaN and Infinity, and True passes as an int: neither is a pixel size; an int too large
    # for a float (400 digits) is not one either
    if not (isinstance(tr, list) and len(tr) == 6 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e300 for v in tr)):
        raise InputError(jpath, f"expected 6 finite numbers in GDAL order, got {repr(tr)[:120]}", field="transform")
    if not isinstance(meta["crs"], str):
        raise InputError(jpath, f"expected a CRS string such as 'EPSG:32632', got {meta['crs']!r}", field="crs")
    transform = tuple(float(v) for v in tr)
    _check_georef(jpath, meta["crs"], transform)
    raw = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED) if raw.size else None
    if img is None:
        raise InputError(path, "not a readable image")
    if img.ndim == 3 and img.shape[2] == 4:
        valid = img[:, :, 3] > 0
        img = img[:, :, :3]
    else:  # no alpha: the black fill around the tile, if any, is nodata
        valid = ~black_collar(img[None] if img.ndim == 2 else np.moveaxis(img, 2, 0))
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    geo = RasterGeoref(transform, img.shape[1], img.shape[0], meta["crs"])  # type: ignore[arg-type]
    return Orthophoto(np.ascontiguousarray(img), geo, valid, str(path))


def write_orthophoto(path: Path, ortho: Orthophoto, *, jpeg_quality: int = 90) -> None:
    """Write a GeoTIFF (``.tif``) or an image + ``.json`` georeference, atomically. Where ``ortho.valid`` has
    nodata, an alpha band carries it (GeoTIFF, PNG; a JPEG cannot, and loses it)."""
    path = Path(path)
    geo = ortho.georef
    alpha = None if ortho.valid.all() else ortho.valid.astype(np.uint8) * 255
    if path.suffix.lower() in (".tif", ".tiff"):
        import rasterio
        from rasterio.enums import ColorInterp
        from rasterio.transform import Affine

        x0, a, b, y0, d, e = geo.transform
        tmp = path.with_name(f".{path.name}.tmp")
        rgb = ortho.image[:, :, ::-1] if ortho.image.ndim == 3 else ortho.image[:, :, None]
        bands = np.transpose(rgb, (2, 0, 1))
        colour = [ColorInterp.red, ColorInterp.green, ColorInterp.blue] if bands.shape[0] == 3 else [ColorInterp.gray]
        if alpha is not None:
            bands = np.concatenate([bands, alpha[None]])
        with rasterio.open(tmp, "w", driver="GTiff", width=geo.width, height=geo.height, count=bands.shape[0],
                           dtype="uint8", crs=geo.crs, transform=Affine(a, b, x0, d, e, y0),
                           compress="deflate", photometric="RGB" if len(colour) == 3 else "MINISBLACK") as ds:
            ds.write(bands)
            ds.colorinterp = colour + ([ColorInterp.alpha] if alpha is not None else [])
        tmp.replace(path)
        return
    ext = path.suffix.lower()
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if ext in (".jpg", ".jpeg") else []
    img = ortho.image
    if alpha is not None and ext == ".png":
        img = np.dstack([img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), alpha])
    ok, buf = cv2.imencode(ext, img, params)
    if not ok:
        raise OSError(f"{path}: cannot encode image")
    atomic_write_bytes(path, buf.tobytes())
    atomic_write_text(path.with_suffix(".json"), json.dumps({"crs": geo.crs, "transform": list(geo.transform)}))


def write_vrt(path: Path, tiles: list[Path]) -> None:
    """A GDAL VRT mosaic of GeoTIFF ``tiles`` (same CRS, pixel size and alignment; paths written relative
    to the VRT): each band a SimpleSource per tile, an alpha band where a tile has one."""
    import rasterio

    path = Path(path)
    infos = []
    for p in tiles:
        with rasterio.open(p) as ds:
            t = ds.transform
            interp = [ci.name for ci in ds.colorinterp]
            infos.append((Path(p), RasterGeoref((t.c, t.a, t.b, t.f, t.d, t.e), ds.width, ds.height),
                          ds.count, interp, ds.crs.to_wkt()))
    grid = mosaic_grid([i[1] for i in infos])
    n_col = infos[0][2] - (1 if infos[0][3][-1] == "alpha" else 0)
    has_alpha = any(i[3][-1] == "alpha" for i in infos)
    names = ["Red", "Green", "Blue"] if n_col == 3 else ["Gray"] * n_col
    bands_xml = []
    for k in range(n_col + (1 if has_alpha else 0)):
        is_alpha = k == n_col
        srcs = []
        for p, g, count, interp, _ in infos:
            c, r = np.round(np.linalg.solve(grid.matrix[:2, :2], g.matrix[:2, 2] - grid.matrix[:2, 2])).astype(int)
            rel = xml_escape(os.path.relpath(p.resolve(), path.resolve().parent))
            rects = (f'<SrcRect xOff="0" yOff="0" xSize="{g.width}" ySize="{g.height}"/>'
                     f'<DstRect xOff="{c}" yOff="{r}" xSize="{g.width}" ySize="{g.height}"/>')
            name = f'<SourceFilename relativeToVRT="1">{rel}</SourceFilename>'
            if is_alpha and interp[-1] != "alpha":  # a tile without alpha: 255 over its whole extent
                srcs.append(f"    <ComplexSource>{name}<SourceBand>1</SourceBand>{rects}"
                            "<ScaleOffset>255</ScaleOffset><ScaleRatio>0</ScaleRatio></ComplexSource>")
                continue
            srcs.append(f"    <SimpleSource>{name}<SourceBand>{count if is_alpha else k + 1}</SourceBand>"
                        f"{rects}</SimpleSource>")
        bands_xml.append(f'  <VRTRasterBand dataType="Byte" band="{k + 1}">\n'
                         f'    <ColorInterp>{"Alpha" if is_alpha else names[k]}</ColorInterp>\n'
                         + "\n".join(srcs) + "\n  </VRTRasterBand>")
    x0, a, b, y0, d, e = grid.transform
    doc = (f'<VRTDataset rasterXSize="{grid.width}" rasterYSize="{grid.height}">\n'
           f"  <SRS>{xml_escape(infos[0][4])}</SRS>\n"
           f"  <GeoTransform>{x0!r}, {a!r}, {b!r}, {y0!r}, {d!r}, {e!r}</GeoTransform>\n"
           + "\n".join(bands_xml) + "\n</VRTDataset>\n")
    atomic_write_text(path, doc)
