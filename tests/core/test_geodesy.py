from __future__ import annotations

import numpy as np
import pytest

from fusion.core.geodesy import WorkingFrame, compass_to_yaw, utm_epsg_for


def test_utm_zone_munich_and_exceptions() -> None:
    assert utm_epsg_for(11.45, 48.15) == 32632
    assert utm_epsg_for(115.16, -8.585) == 32750
    assert utm_epsg_for(5.0, 60.0) == 32632  # Norway exception
    with pytest.raises(ValueError):
        utm_epsg_for(0.0, 85.0)


def test_munich_known_value_and_round_trip() -> None:
    w = WorkingFrame.utm_for(11.45, 48.15)
    x, y = w.to_xy(11.45, 48.15)
    assert float(x) == pytest.approx(682222.530, abs=1e-3)
    assert float(y) == pytest.approx(5335875.245, abs=1e-3)
    lon = np.linspace(11.4, 11.5, 50)
    lat = np.linspace(48.1, 48.2, 50)
    xx, yy = w.to_xy(lon, lat)
    lo2, la2 = w.to_lonlat(xx, yy)
    np.testing.assert_allclose(lo2, lon, atol=1e-10)
    np.testing.assert_allclose(la2, lat, atol=1e-10)


def test_rejects_geographic_working_crs() -> None:
    with pytest.raises(ValueError, match="projected"):
        WorkingFrame("EPSG:4326")


def test_compass_to_yaw() -> None:
    assert compass_to_yaw(0.0) == pytest.approx(np.pi / 2)  # north
    assert compass_to_yaw(90.0) == pytest.approx(0.0)  # east
    np.testing.assert_allclose(compass_to_yaw(np.array([180.0, 270.0])), [-np.pi / 2, -np.pi])
