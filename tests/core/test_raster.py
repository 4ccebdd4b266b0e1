from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion.core.raster import RasterGeoref


def test_pixel_centre_convention_north_up() -> None:
    g = RasterGeoref.north_up(500000.0, 5300000.0, 0.05, 100, 80, "EPSG:32632")
    # the centre of the top-left pixel is half a pixel inside the corner
    np.testing.assert_allclose(g.map_from_px(np.array([[0.0, 0.0]])), [[500000.025, 5299999.975]], atol=1e-9)
    # the outer corner of the top-left pixel is (-0.5, -0.5)
    np.testing.assert_allclose(g.map_from_px(np.array([[-0.5, -0.5]])), [[500000.0, 5300000.0]], atol=1e-9)
    assert g.bounds == pytest.approx((500000.0, 5300000.0 - 4.0, 500005.0, 5300000.0))
    assert g.is_north_up and g.gsd_m == pytest.approx(0.05)


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-1e6, 1e6), y=st.floats(-1e7, 1e7), yaw=st.floats(-np.pi, np.pi), gsd=st.floats(0.01, 2.0),
       u=st.floats(-500, 500), v=st.floats(-500, 500))
def test_round_trip_px_map_px(x: float, y: float, yaw: float, gsd: float, u: float, v: float) -> None:
    g = RasterGeoref.centred(x, y, gsd, 201, 151, yaw_up_rad=yaw)
    uv = np.array([[u, v]])
    back = g.px_from_map(g.map_from_px(uv))
    np.testing.assert_allclose(back, uv, atol=1e-9 * max(1.0, abs(x) + abs(y)) / gsd)


def test_centred_grid_orientation() -> None:
    # heading east (yaw 0): the window's up is east, its right is south
    g = RasterGeoref.centred(100.0, 200.0, 0.5, 11, 11, yaw_up_rad=0.0)
    c = g.map_from_px(np.array([[5.0, 5.0], [5.0, 4.0], [6.0, 5.0]]))
    np.testing.assert_allclose(c[0], [100.0, 200.0], atol=1e-12)
    np.testing.assert_allclose(c[1] - c[0], [0.5, 0.0], atol=1e-12)  # one row up = 0.5 m east
    np.testing.assert_allclose(c[2] - c[0], [0.0, -0.5], atol=1e-12)  # one column right = 0.5 m south


def test_sub_window_georef_matches_parent() -> None:
    g = RasterGeoref.north_up(1000.0, 2000.0, 0.1, 300, 200)
    s = g.sub(40, 30, 50, 60)
    uv = np.array([[0.0, 0.0], [10.3, 7.7]])
    np.testing.assert_allclose(s.map_from_px(uv), g.map_from_px(uv + [40, 30]), atol=1e-9)


def test_contains() -> None:
    g = RasterGeoref.north_up(0.0, 10.0, 1.0, 10, 10)
    assert g.contains(np.array([[5.0, 5.0]]))[0]
    assert not g.contains(np.array([[11.0, 5.0]]))[0]


def test_real_geotiff_georef(shared_data) -> None:
    from fusion.io.aerial import read_orthophoto

    o = read_orthophoto(shared_data / "orthophoto_pix4d" / "pix4d_alpha_nodata.tif")
    assert o.georef.crs == "EPSG:32750"
    assert o.georef.gsd_m == pytest.approx(0.35272, abs=1e-6)
    assert o.image.shape == (758, 686, 3) and o.image.dtype == np.uint8
    assert 0.5 < o.valid.mean() < 1.0  # the alpha mask marks a real nodata border
    uv = np.array([[0.0, 0.0], [685.0, 757.0], [123.25, 456.5]])
    np.testing.assert_allclose(o.georef.px_from_map(o.georef.map_from_px(uv)), uv, atol=1e-6)
