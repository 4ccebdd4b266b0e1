"""Orthophotos in several tiles (a folder of GeoTIFFs, a GDAL VRT) read as one mosaic equal to the single
orthophoto they were cut from; nodata (a nodata value, an alpha band, a black fill) becomes ``valid`` False."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.core.errors import InputError
from fusion.core.raster import Orthophoto, RasterGeoref
from fusion.io.aerial import find_aerial, read_orthophoto, write_orthophoto, write_vrt
from fusion.sim.cut import crop, split_columns


def _ortho(w: int = 90, h: int = 60, seed: int = 0) -> Orthophoto:
    rng = np.random.default_rng(seed)
    img = rng.integers(1, 256, (h, w, 3), dtype=np.uint8)  # no pixel is 0 in every band
    g = RasterGeoref.north_up(500000.0, 5300000.0, 0.1, w, h, "EPSG:32632")
    return Orthophoto(img, g, np.ones((h, w), bool), "whole")


def _write_tiles(folder: Path, tiles: list[Orthophoto]) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"tile_{k}.tif" for k in range(len(tiles))]
    for p, t in zip(paths, tiles, strict=True):
        write_orthophoto(p, t)
    return paths


def _assert_same(a: Orthophoto, b: Orthophoto) -> None:
    assert a.georef.transform == pytest.approx(b.georef.transform, abs=1e-9)
    assert (a.georef.width, a.georef.height) == (b.georef.width, b.georef.height)
    assert np.array_equal(a.image, b.image)
    assert np.array_equal(a.valid, b.valid)


@pytest.mark.parametrize("overlap_px", [0, 7])
def test_two_tile_folder_and_vrt_equal_the_single_orthophoto(tmp_path: Path, overlap_px: int) -> None:
    whole = _ortho()
    paths = _write_tiles(tmp_path / "aerial", split_columns(whole, 2, overlap_px))
    _assert_same(read_orthophoto(tmp_path / "aerial"), whole)
    write_vrt(tmp_path / "aerial.vrt", paths)
    _assert_same(read_orthophoto(tmp_path / "aerial.vrt"), whole)


def test_a_gap_between_tiles_is_nodata_in_folder_and_vrt(tmp_path: Path) -> None:
    whole = _ortho()
    west, _, east = split_columns(whole, 3)
    paths = _write_tiles(tmp_path / "aerial", [west, east])
    gap = np.zeros(whole.valid.shape, bool)
    gap[:, west.georef.width:whole.georef.width - east.georef.width] = True
    for mosaic in (read_orthophoto(tmp_path / "aerial"), (write_vrt(tmp_path / "m.vrt", paths),
                                                          read_orthophoto(tmp_path / "m.vrt"))[1]):
        assert mosaic.georef.transform == pytest.approx(whole.georef.transform)
        assert np.array_equal(mosaic.valid, ~gap)
        assert np.array_equal(mosaic.image[~gap], whole.image[~gap])


def test_tiles_with_alpha_keep_their_nodata_in_the_mosaic(tmp_path: Path) -> None:
    whole = _ortho()
    hole = np.ones(whole.valid.shape, bool)
    hole[20:30, 10:70] = False  # nodata across both tiles
    img = whole.image.copy()
    img[~hole] = 0
    with_hole = Orthophoto(img, whole.georef, hole, "hole")
    paths = _write_tiles(tmp_path / "aerial", split_columns(with_hole, 2))
    write_vrt(tmp_path / "aerial.vrt", paths)
    for p in (tmp_path / "aerial", tmp_path / "aerial.vrt"):
        _assert_same(read_orthophoto(p), with_hole)


def test_tile_off_the_grid_is_resampled_onto_it(tmp_path: Path) -> None:
    """A tile whose origin is half a pixel off the first tile's grid lands where its georeference says."""
    h, w = 40, 60
    vv, uu = np.mgrid[0:h, 0:2 * w]
    ramp = (30 + uu * 1.2 + vv).astype(np.uint8)  # linear: bilinear resampling is exact on it
    g = RasterGeoref.north_up(500000.0, 5300000.0, 0.1, 2 * w, h, "EPSG:32632")
    whole = Orthophoto(np.dstack([ramp] * 3), g, np.ones((h, 2 * w), bool))
    west = crop(whole, 0, 0, w, h)
    # the east tile sampled half a pixel to the east of the grid: values of the ramp at u + 0.5
    east_img = np.dstack([(30 + (uu[:, w:] + 0.5) * 1.2 + vv[:, w:]).astype(np.float64)] * 3)
    east_g = RasterGeoref.north_up(500000.0 + (w + 0.5) * 0.1, 5300000.0, 0.1, w, h, "EPSG:32632")
    east = Orthophoto(np.round(east_img).astype(np.uint8), east_g, np.ones((h, w), bool))
    _write_tiles(tmp_path / "aerial", [west, east])
    m = read_orthophoto(tmp_path / "aerial")
    assert m.georef.transform == pytest.approx(g.transform) and m.georef.width == 2 * w + 1
    inner = (slice(0, h - 1), slice(w + 1, 2 * w - 1))  # inside the east tile, away from its edges
    err = np.abs(m.image[inner].astype(int) - whole.image[inner].astype(int))
    assert err.max() <= 1  # grey levels: the rounding of the tile's own values
    assert m.valid[:, :2 * w].all()


def test_tiles_in_different_crs_are_refused_naming_the_tile(tmp_path: Path) -> None:
    whole = _ortho()
    west, east = split_columns(whole, 2)
    g = east.georef
    east33 = Orthophoto(east.image, RasterGeoref(g.transform, g.width, g.height, "EPSG:32633"), east.valid)
    _write_tiles(tmp_path / "aerial", [west, east33])
    with pytest.raises(InputError, match=r"tile_1\.tif.*CRS.*share one CRS"):
        read_orthophoto(tmp_path / "aerial")


def test_nodata_value_alpha_and_black_fill_become_invalid(tmp_path: Path) -> None:
    import rasterio
    from rasterio.transform import Affine

    whole = _ortho()
    bands = np.transpose(whole.image[:, :, ::-1], (2, 0, 1)).copy()
    bands[:, :, :15] = 0  # a black fill along the west edge
    bands[:, 30:33, 40:43] = 0  # black inside the image: a shadow, not nodata
    tr = Affine(0.1, 0, 500000.0, 0, -0.1, 5300000.0)
    for name, nodata in (("fill.tif", None), ("nodata.tif", 0)):
        with rasterio.open(tmp_path / name, "w", driver="GTiff", width=90, height=60, count=3, dtype="uint8",
                           crs="EPSG:32632", transform=tr, nodata=nodata) as ds:
            ds.write(bands)
    expect = np.ones((60, 90), bool)
    expect[:, :15] = False
    assert np.array_equal(read_orthophoto(tmp_path / "fill.tif").valid, expect)  # the shadow stays valid
    expect[30:33, 40:43] = False  # a declared nodata value means nodata wherever it occurs
    assert np.array_equal(read_orthophoto(tmp_path / "nodata.tif").valid, expect)
    with rasterio.open(tmp_path / "mask.tif", "w", driver="GTiff", width=90, height=60, count=3, dtype="uint8",
                       crs="EPSG:32632", transform=tr) as ds:  # a GDAL mask band, no nodata value
        ds.write(np.transpose(whole.image[:, :, ::-1], (2, 0, 1)))
        ds.write_mask(expect.astype(np.uint8) * 255)
    assert np.array_equal(read_orthophoto(tmp_path / "mask.tif").valid, expect)
    # write_orthophoto keeps nodata as an alpha band (GeoTIFF and PNG)
    cut = Orthophoto(whole.image, whole.georef, expect, "cut")
    for name in ("alpha.tif", "alpha.png"):
        write_orthophoto(tmp_path / name, cut)
        assert np.array_equal(read_orthophoto(tmp_path / name).valid, expect)


def test_find_aerial_layouts(tmp_path: Path) -> None:
    whole = _ortho()
    assert find_aerial(tmp_path) is None
    (tmp_path / "aerial").mkdir()
    assert find_aerial(tmp_path) is None  # an empty folder is no orthophoto
    paths = _write_tiles(tmp_path / "aerial", split_columns(whole, 2))
    assert find_aerial(tmp_path) == tmp_path / "aerial"
    write_vrt(tmp_path / "aerial.vrt", paths)
    assert find_aerial(tmp_path) == tmp_path / "aerial.vrt"
    write_orthophoto(tmp_path / "aerial.tif", whole)
    assert find_aerial(tmp_path) == tmp_path / "aerial.tif"  # a single file first
