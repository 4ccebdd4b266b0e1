"""Aerial windows: exact georeference, heading up, extent covering the prior's uncertainty, the report
policy, and the real Pix4D orthophoto (alpha nodata)."""

from __future__ import annotations

import numpy as np
import pytest

from frontend.aerial import AerialWindower, gradients
from fusion.core.config import AerialConfig
from fusion.core.raster import Orthophoto, RasterGeoref


def _dot_ortho(xy_dot: np.ndarray, gsd: float = 0.15) -> Orthophoto:
    g = RasterGeoref.north_up(1000.0, 2060.0, gsd, 400, 400, "EPSG:32632")
    uv = g.px_from_map(xy_dot[None])[0]
    vv, uu = np.mgrid[0:400, 0:400]
    img = (200 * np.exp(-((uu - uv[0]) ** 2 + (vv - uv[1]) ** 2) / (2 * 3.0**2))).astype(np.uint8)
    return Orthophoto(img, g, np.ones((400, 400), bool), "dot")


def _centroid(img: np.ndarray) -> np.ndarray:
    w = img.astype(np.float64)
    w[w < 20] = 0
    vv, uu = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    return np.array([(uu * w).sum(), (vv * w).sum()]) / w.sum()


@pytest.mark.parametrize("heading_deg", [0.0, 37.0, 90.0, -120.0])
def test_window_pixel_maps_to_map_exactly_and_heading_is_up(heading_deg: float) -> None:
    dot = np.array([1030.0, 2030.0])
    ortho = _dot_ortho(dot)
    wdr = AerialWindower(AerialConfig(), ortho, 0.1)
    yaw = np.deg2rad(heading_deg)
    prior = dot - 5.0 * np.array([np.cos(yaw), np.sin(yaw)])  # the dot lies 5 m straight ahead
    win = wdr.cut_box(prior, yaw, (-8.0, 12.0, -6.0, 6.0))
    c = _centroid(win.gray)
    assert np.linalg.norm(win.georef.map_from_px(c[None])[0] - dot) < 0.02  # m
    # straight ahead = straight up in the window
    p = np.array(win.prior_px)
    assert abs(c[0] - p[0]) < 0.2 and c[1] - p[1] == pytest.approx(-50.0, abs=0.2)
    assert win.gsd_m == pytest.approx(0.1)


def test_window_gradients_are_the_gradients_of_the_window() -> None:
    rng = np.random.default_rng(0)
    g = RasterGeoref.north_up(0.0, 100.0, 0.1, 500, 500)
    img = np.clip(rng.normal(128, 40, (500, 500)), 0, 255).astype(np.uint8)
    import cv2
    img = cv2.GaussianBlur(img, (0, 0), 4)
    wdr = AerialWindower(AerialConfig(), Orthophoto(img, g, np.ones((500, 500), bool)), 0.1)
    win = wdr.cut_box(np.array([25.0, 75.0]), np.deg2rad(30.0), (-10, 10, -10, 10))
    direct = gradients(win.gray)[20:-20, 20:-20]
    cached = win.grad[20:-20, 20:-20]
    a, b = direct.ravel(), cached.ravel()
    assert np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)) > 0.98


def test_extent_covers_every_bev_within_the_prior_uncertainty() -> None:
    ortho = _dot_ortho(np.array([1030.0, 2030.0]))
    cfg = AerialConfig(sigma_k=3.0, min_margin_m=0.0)
    wdr = AerialWindower(cfg, ortho, 0.1)
    size, origin = (200, 200), (99.5, 219.5)  # 20 m x 20 m, 2..22 m ahead
    sig, hs = 2.0, np.deg2rad(8.0)
    prior, yaw = np.array([1030.0, 2030.0]), 0.4
    [win] = wdr.windows(prior, np.eye(2) * sig**2, yaw, hs, size, origin)
    assert win.heading_sweep_rad == pytest.approx(3 * hs)
    corners = np.array([[-0.5, -0.5], [199.5, -0.5], [199.5, 199.5], [-0.5, 199.5]])
    fl = np.stack([(origin[1] - corners[:, 1]) * 0.1, (origin[0] - corners[:, 0]) * 0.1], axis=1)
    for dpos in ([3 * sig, 0], [0, -3 * sig], [-2 * sig, 2 * sig]):
        for dyaw in (-3 * hs, 0.0, 3 * hs):
            y = yaw + dyaw
            R = np.array([[np.cos(y), -np.sin(y)], [np.sin(y), np.cos(y)]])
            pts = prior + np.asarray(dpos) + fl @ R.T
            assert win.georef.contains(pts).all()


def test_prior_outside_or_report_policy() -> None:
    ortho = _dot_ortho(np.array([1030.0, 2030.0]))
    wdr = AerialWindower(AerialConfig(), ortho, 0.1)
    assert wdr.windows(np.array([0.0, 0.0]), np.eye(2), 0.0, 0.1, (200, 200), (99.5, 219.5)) == []
    rep = AerialWindower(AerialConfig(policy="report"), ortho, 0.1)
    wins = rep.windows(np.array([1030.0, 2030.0]), np.eye(2), np.deg2rad(70.0), 0.1, (200, 200), (99.5, 219.5))
    assert len(wins) == 3
    assert all(w.heading_rad == pytest.approx(np.pi / 2) for w in wins)  # nearest multiple of 90 deg
    # all three lie ahead of the GPS point
    for w in wins:
        assert (w.georef.map_from_px(np.array([[w.georef.width / 2, w.georef.height / 2]]))[0][1] > 2030.0)


def test_base_features_are_computed_once() -> None:
    ortho = _dot_ortho(np.array([1030.0, 2030.0]))
    wdr = AerialWindower(AerialConfig(), ortho, 0.1)
    a = wdr.cut_box(np.array([1030.0, 2030.0]), 0.0, (-5, 5, -5, 5))
    b = wdr.cut_box(np.array([1031.0, 2031.0]), 1.0, (-5, 5, -5, 5))
    assert a.base is b.base is wdr.base


def test_real_orthophoto_windows_and_nodata(shared_data) -> None:  # noqa: ANN001
    from fusion.io.aerial import read_orthophoto

    ortho = read_orthophoto(shared_data / "orthophoto_pix4d" / "pix4d_alpha_nodata.tif")
    wdr = AerialWindower(AerialConfig(), ortho, 0.35)
    g = ortho.georef
    vv, uu = np.nonzero(ortho.valid)
    k = len(vv) // 2
    inside = g.map_from_px(np.array([[uu[k], vv[k]]], float))[0]
    [win] = wdr.windows(inside, np.eye(2) * 4.0, 0.3, 0.05, (60, 60), (29.5, 65.0))
    centre = win.georef.map_from_px(np.array([win.prior_px]))[0]
    assert np.linalg.norm(centre - inside) < 1e-6
    nv, nu = np.nonzero(~ortho.valid)
    if len(nv):
        # a prior over nodata: a window is still cut where it holds covered ground, with its nodata marked
        out = g.map_from_px(np.array([[nu[0], nv[0]]], float))[0]
        wins = wdr.windows(out, np.eye(2), 0.0, 0.05, (60, 60), (29.5, 65.0))
        assert all(0.0 < w.valid_fraction < 1.0 for w in wins)
    far = g.map_from_px(np.array([[-500.0, -500.0]]))[0]  # 176 m beyond the corner: nothing covered
    assert wdr.windows(far, np.eye(2), 0.0, 0.05, (60, 60), (29.5, 65.0)) == []
