"""IPM: the pinhole BEV recovers the ground it saw; pixel <-> ground round trips; the report's geometric
IPM equals the pinhole one where the report's formulas are right, and its printed column formula is not."""

from __future__ import annotations

import numpy as np
import pytest
from street_scene import Street, StreetRenderer

from frontend.ipm import Bev, PinholeIpm
from frontend.ipm_report import (
    IPMS,
    ReportGeometry,
    ReportIpm,
    make_ipm,
    pinhole_column_scale,
    printed_column_scale,
    report_bev_layout,
)
from fusion.core.camera import Intrinsics, ground_from_pixel, pixel_from_ground
from fusion.core.config import IpmConfig
from fusion.core.errors import ConfigError

HEIGHT_M = 2.0
INTR = Intrinsics.from_hfov(480, 270, 80.0)
DIST = Intrinsics(640, 480, 520.0, 515.0, 322.0, 236.0, (-0.08, 0.02, 0.001, -0.0015, 0.0))


def _ground_truth_on_bev(r: StreetRenderer, bev: Bev, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
    """The ground texture the camera at (x_m, y_m, yaw_rad) of the road frame sees at each BEV pixel."""
    h, w = bev.valid.shape
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    g = bev.ground_from_px(np.stack([uu.ravel(), vv.ravel()], axis=1))
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    X = x_m + c * g[:, 0] - s * g[:, 1]
    Y = y_m + s * g[:, 0] + c * g[:, 1]
    return r.ground_gray(X, Y).reshape(h, w)


@pytest.fixture(scope="module")
def open_road() -> tuple[StreetRenderer, np.ndarray, dict[str, float]]:
    r = StreetRenderer(Street(seed=4, facade_y_m=None))
    pose = {"pitch_rad": np.deg2rad(10.0), "roll_rad": np.deg2rad(2.0), "x_m": 3.0, "y_m": 0.5,
            "yaw_rad": np.deg2rad(5.0)}
    img = r.render(INTR, HEIGHT_M, pose["pitch_rad"], pose["roll_rad"], x_m=pose["x_m"], y_m=pose["y_m"],
                   yaw_rad=pose["yaw_rad"], supersample=2)
    return r, img, pose


def _bev_vs_texture(r: StreetRenderer, bev: Bev, pose: dict[str, float], far_m: float) -> tuple[float, float]:
    """(correlation, median |error| in gray levels) of the BEV against the true ground, up to far_m ahead."""
    truth = _ground_truth_on_bev(r, bev, pose["x_m"], pose["y_m"], pose["yaw_rad"])
    gray = bev.image.mean(axis=2) if bev.image.ndim == 3 else bev.image.astype(np.float64)
    h, w = bev.valid.shape
    vv = np.arange(h)[:, None] * np.ones((1, w))
    x_fwd = (bev.origin_px[1] - vv) * bev.gsd_m
    m = bev.valid & (x_fwd <= far_m)
    assert m.sum() > 5000
    a, b = gray[m], truth[m]
    return float(np.corrcoef(a, b)[0, 1]), float(np.median(np.abs(a - b)))


def test_pinhole_ipm_recovers_the_ground_texture(open_road) -> None:
    r, img, pose = open_road
    ipm = PinholeIpm(IpmConfig(gsd_m=0.05, near_m=2.0, far_m=12.0, half_width_m=6.0), INTR, HEIGHT_M)
    corr, err = _bev_vs_texture(r, ipm.project(img, pose["pitch_rad"], pose["roll_rad"]), pose, 12.0)
    assert corr > 0.9
    assert err < 3.0  # gray levels (measured: 0.76, correlation 0.94; with +2 deg of pitch 12.3 and 0.34)
    # the same check fails for a wrong attitude: it is not satisfied by any BEV of the frame
    corr_bad, err_bad = _bev_vs_texture(r, ipm.project(img, pose["pitch_rad"] + np.deg2rad(2.0),
                                                       pose["roll_rad"]), pose, 12.0)
    assert corr_bad < corr - 0.2
    assert err_bad > 2 * err


def test_report_ipm_bev_agrees_with_pinhole_on_a_rendered_frame(open_road) -> None:
    r, _img, pose = open_road
    img = r.render(INTR, HEIGHT_M, pose["pitch_rad"], 0.0, x_m=pose["x_m"], y_m=pose["y_m"],
                   yaw_rad=pose["yaw_rad"], supersample=1)
    cfg = IpmConfig(gsd_m=0.05, near_m=2.0, far_m=14.0, half_width_m=6.0)
    a = PinholeIpm(cfg, INTR, HEIGHT_M).project(img, pose["pitch_rad"], 0.0)
    b = ReportIpm(cfg, INTR, HEIGHT_M).project(img, pose["pitch_rad"], 0.0)
    assert a.gsd_m == b.gsd_m and a.origin_px == b.origin_px and a.image.shape == b.image.shape
    assert np.array_equal(a.valid, b.valid)
    diff = np.abs(a.image.astype(np.int32) - b.image.astype(np.int32))[a.valid]
    assert diff.mean() < 0.5 and diff.max() <= 2  # the remap tables differ by < 1e-3 px (next test)
    corr, _ = _bev_vs_texture(r, b, pose, 12.0)
    assert corr > 0.9


@pytest.mark.parametrize("intr", [INTR, Intrinsics(640, 480, 500.0, 520.0, 300.0, 250.0), DIST],
                         ids=["centred", "off-centre", "distorted"])
@pytest.mark.parametrize("pitch_deg,roll_deg", [(10.0, 0.0), (3.0, 0.0), (-4.0, 0.0), (8.0, 2.5), (12.0, -3.5)])
def test_report_ipm_maps_equal_the_pinhole_maps(intr: Intrinsics, pitch_deg: float, roll_deg: float) -> None:
    cfg = IpmConfig()
    pa, pr = np.deg2rad(pitch_deg), np.deg2rad(roll_deg)
    mu_a, mv_a, va = PinholeIpm(cfg, intr, HEIGHT_M).maps(pa, pr)
    mu_b, mv_b, vb = ReportIpm(cfg, intr, HEIGHT_M).maps(pa, pr)
    assert va.sum() > 1000
    # the masks may differ only where a float32 table sits on the image border
    assert np.sum(va != vb) <= 0.001 * va.size
    m = va & vb
    assert np.abs(mu_a[m] - mu_b[m]).max() < 1e-3
    assert np.abs(mv_a[m] - mv_b[m]).max() < 1e-3


@pytest.mark.parametrize("pitch_deg", [-5.0, 2.0, 10.0, 25.0])
def test_report_row_formula_is_the_pinhole_projection(pitch_deg: float) -> None:
    intr = Intrinsics.from_hfov(960, 540, 90.0)
    g = ReportGeometry.from_intrinsics(intr, np.deg2rad(pitch_deg))
    s = g.metres_per_unit(HEIGHT_M)
    x = np.linspace(1.5, 60.0, 200)
    y = np.linspace(-9.0, 9.0, 200)
    uv = pixel_from_ground(intr, HEIGHT_M, np.deg2rad(pitch_deg), 0.0, np.stack([x, y], axis=1))
    ok = np.isfinite(uv[:, 0])
    # report coordinates are continuous (top-left corner 0); skyfix pixels have centres at integers
    assert np.abs(g.front_row(x / s)[ok] - 0.5 - uv[ok, 1]).max() < 1e-9
    assert np.abs(g.front_col(x / s, -y / s)[ok] - 0.5 - uv[ok, 0]).max() < 1e-9


def test_the_printed_column_formula_gives_2_88_at_the_bottom_row() -> None:
    # 60 deg vertical field of view (f_ov = 30 deg, half of it), 10 deg pitch
    g = ReportGeometry.from_fov(1000.0, 1000.0, np.deg2rad(30.0), np.deg2rad(10.0))
    bottom_v_f = g.H_f  # the BEV's bottom row (d = f') maps to the image's bottom edge
    assert abs(float(g.front_row(g.f_prime)) - bottom_v_f) < 1e-9
    assert abs(float(printed_column_scale(g, bottom_v_f)) - 2.879385) < 1e-5
    # where the BEV plane touches the image plane, a pinhole camera has lateral scale exactly 1
    assert abs(float(pinhole_column_scale(g, g.f_prime)) - 1.0) < 1e-12


def test_report_units_are_metric_with_the_stated_layout() -> None:
    intr = Intrinsics.from_hfov(960, 540, 90.0)
    pitch = np.deg2rad(11.0)
    g = ReportGeometry.from_intrinsics(intr, pitch)
    H_b = 400
    gsd, (u0, v0) = report_bev_layout(g, HEIGHT_M, H_b)
    assert abs(gsd - HEIGHT_M / g.h) < 1e-15
    bev = Bev(np.zeros((H_b, int(g.W_f)), np.uint8), np.ones((H_b, int(g.W_f)), bool), gsd, (u0, v0))
    # report-native BEV pixel centres (u_b, v_b) -> metres through the layout -> image pixels
    ub, vb = np.meshgrid(np.linspace(0, g.W_f - 1, 7), np.linspace(0, H_b - 1, 9))
    uv_b = np.stack([ub.ravel(), vb.ravel()], axis=1)
    xy = bev.ground_from_px(uv_b)
    uv = pixel_from_ground(intr, HEIGHT_M, pitch, 0.0, xy)
    d = g.f_prime + H_b - (uv_b[:, 1] + 0.5)  # the report's d = f' + H_b - v_b in continuous coordinates
    lateral = (uv_b[:, 0] + 0.5) - g.W_f / 2
    assert np.abs(g.front_row(d) - 0.5 - uv[:, 1]).max() < 1e-9
    assert np.abs(g.front_col(d, lateral) - 0.5 - uv[:, 0]).max() < 1e-9


@pytest.mark.parametrize("intr,tol", [(INTR, 1e-9), (DIST, 1e-6)], ids=["pinhole", "distorted"])
def test_pixel_ground_pixel_round_trip(intr: Intrinsics, tol: float) -> None:
    rng = np.random.default_rng(5)
    pitch, roll = np.deg2rad(9.0), np.deg2rad(-2.0)
    # pixels in the lower half of the image (below the horizon for this pitch)
    uv = np.stack([rng.uniform(0, intr.width - 1, 500), rng.uniform(intr.height * 0.55, intr.height - 1, 500)],
                  axis=1)
    xy = ground_from_pixel(intr, HEIGHT_M, pitch, roll, uv)
    assert np.all(np.isfinite(xy)) and np.all(xy[:, 0] > 0)
    back = pixel_from_ground(intr, HEIGHT_M, pitch, roll, xy)
    assert np.abs(back - uv).max() < tol
    # and ground -> pixel -> ground
    g = np.stack([rng.uniform(3.0, 30.0, 500), rng.uniform(-6.0, 6.0, 500)], axis=1)
    px = pixel_from_ground(intr, HEIGHT_M, pitch, roll, g)
    inside = (px[:, 0] > 0) & (px[:, 0] < intr.width - 1) & (px[:, 1] > 0) & (px[:, 1] < intr.height - 1)
    assert inside.sum() > 200
    g2 = ground_from_pixel(intr, HEIGHT_M, pitch, roll, px[inside])
    assert np.abs(g2 - g[inside]).max() < tol * 30.0  # metres: 1 px of error is ~1 cm at 30 m here


def test_pixels_above_the_horizon_do_not_hit_the_ground() -> None:
    xy = ground_from_pixel(INTR, HEIGHT_M, np.deg2rad(5.0), 0.0, np.array([[240.0, 0.0], [240.0, 260.0]]))
    assert np.all(np.isnan(xy[0])) and np.all(np.isfinite(xy[1]))


def test_ipm_registry() -> None:
    assert set(IPMS) == {"pinhole", "report"}
    assert isinstance(make_ipm(IpmConfig(method="report"), INTR, HEIGHT_M), ReportIpm)
    assert isinstance(make_ipm(IpmConfig(), INTR, HEIGHT_M), PinholeIpm)
    with pytest.raises(ConfigError, match="supported: pinhole, report"):
        make_ipm(IpmConfig().model_copy(update={"method": "learned"}), INTR, HEIGHT_M)


@pytest.mark.parametrize("intr", [INTR, DIST], ids=["centred", "distorted"])
@pytest.mark.parametrize("pitch_deg,roll_deg", [(10.0, 0.0), (-4.0, 0.0), (12.0, -3.5)])
def test_pinhole_tables_are_pixel_from_ground_of_each_bev_pixel(intr: Intrinsics, pitch_deg: float,
                                                                roll_deg: float) -> None:
    """The tables are built by rows and columns; each entry equals pixel_from_ground of its pixel
    centre's ground point to 1e-9 px (before the float32 cast)."""
    ipm = PinholeIpm(IpmConfig(), intr, HEIGHT_M)
    pa, pr = np.deg2rad(pitch_deg), np.deg2rad(roll_deg)
    u, v, _ok = ipm._image_coords(pa, pr)
    uu, vv = ipm._grid()
    g = ipm.cfg.gsd_m
    xy = np.stack([(ipm.origin_px[1] - vv) * g, (ipm.origin_px[0] - uu) * g], axis=1)
    ref = pixel_from_ground(intr, HEIGHT_M, pa, pr, xy)
    fin = np.isfinite(ref[:, 0])
    assert fin.sum() > 1000 and np.array_equal(fin, np.isfinite(u))
    assert np.abs(u[fin] - ref[fin, 0]).max() < 1e-9 and np.abs(v[fin] - ref[fin, 1]).max() < 1e-9
