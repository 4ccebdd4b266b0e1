"""The camera height from the registrations' scale (frontend/height.py, fusion/camera_height.py)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from frontend.height import MIN_FRAMES, SYSTEMATIC_REL, BevGeometry, HeightEstimate, bev_scale
from fusion.camera_height import OnlineHeight, scale_delta
from fusion.core.camera import Intrinsics
from fusion.core.types import OdometryDelta


def _texture(h: int, w: int, seed: int) -> np.ndarray:
    """Blobs and lines at several scales: something an edge-strength ECC can lock on."""
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for sigma in (1.5, 4.0, 10.0):
        img += cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), sigma) * sigma
    img = (img - img.min()) / (img.max() - img.min()) * 255
    for _ in range(12):
        p = rng.integers(0, [w, h], 2)
        q = p + rng.integers(-80, 80, 2)
        cv2.line(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), 255.0, 2)
    return img.astype(np.uint8)


def _geometry(origin_px) -> BevGeometry:  # noqa: ANN001
    """A helmet camera's BEV grid (2 m up, 10 deg down, 0.1 m cells) with the camera point at ``origin_px``."""
    return BevGeometry(Intrinsics(960, 540, 480.0, 480.0, 479.5, 269.5), 2.0, np.deg2rad(10.0), 0.0,
                       (float(origin_px[0]), float(origin_px[1])), 0.1)


@pytest.mark.parametrize("true_scale", [0.92, 1.0, 1.07])
def test_bev_scale_measures_the_scale_a_rigid_registration_leaves_out(true_scale: float) -> None:
    # the BEV is the window seen with the camera height off by 1 / true_scale: window px = s R bev px + t
    win = _texture(420, 420, 3)
    bh, bw, phi = 180, 200, np.deg2rad(8.0)
    o = np.array([bw / 2, bh + 10.0])  # the camera's ground point below the BEV, as in the IPM
    cam_w = np.array([215.0, 300.0])
    R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    A_true = np.hstack([true_scale * R, (cam_w - true_scale * R @ o)[:, None]])
    bev = cv2.warpAffine(win, A_true, (bw, bh), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    valid = np.ones((bh, bw), bool)
    # what a rigid fit gives: the rotation, and the BEV's centre where the true map puts it
    c = np.array([bw / 2, bh / 2])
    A_rigid = np.vstack([np.hstack([R, (A_true[:, :2] @ c + A_true[:, 2] - R @ c)[:, None]]), [0, 0, 1]])
    s = bev_scale(bev, valid, win.astype(np.float32), np.ones(win.shape, bool), A_rigid, _geometry(o))
    # 0.008: the model's pitch and roll trade a little against the scale on a BEV this short (1-19 m)
    assert s is not None and abs(s - true_scale) < 0.008


def test_bev_scale_refuses_a_bev_that_lands_outside_the_window() -> None:
    win = _texture(200, 200, 1)
    A = np.array([[1.0, 0, 900.0], [0, 1.0, 900.0], [0, 0, 1]])
    assert bev_scale(win[:100, :100], np.ones((100, 100), bool), win.astype(np.float32), np.ones(win.shape, bool),
                     A, _geometry((50.0, 110.0))) is None


def test_the_pooled_height_is_the_median_scale_with_its_standard_error() -> None:
    rng = np.random.default_rng(5)
    scales = 0.92 + 0.01 * rng.standard_normal(60)
    scales[:5] = 1.15  # a few frames whose pitch was off
    est = HeightEstimate.pool(2.2, list(scales) + [float("nan")])
    assert est is not None and est.frames == 60
    assert abs(est.estimated_m - 2.2 * 0.92) < 3 * est.sigma_m + 1e-3
    # the median's standard error over 60 frames of 1 %, with the floor more frames do not shrink
    floor = 2.2 * SYSTEMATIC_REL * 0.92
    assert np.hypot(floor, 0.5 * 2.2 * 0.01 / np.sqrt(60)) < est.sigma_m < np.hypot(floor, 3 * 2.2 * 0.01 / np.sqrt(60))
    assert est.significant()
    same = HeightEstimate.pool(2.0, 1.0 + 0.01 * rng.standard_normal(40))
    assert same is not None and not same.significant()
    assert HeightEstimate.pool(2.0, [1.1] * (MIN_FRAMES - 1)) is None


def test_a_camera_odometry_step_scales_with_the_height_and_others_do_not() -> None:
    cov = np.diag([0.04, 0.01, 1e-4])
    d = OdometryDelta(0, 1, 3.0, 0.2, 0.05, cov, "ground")
    g = scale_delta(d, 0.9)
    assert np.allclose([g.dx, g.dy, g.dyaw], [2.7, 0.18, 0.05], atol=1e-12)
    assert np.allclose(np.diag(g.cov), [0.04 * 0.81, 0.01 * 0.81, 1e-4], atol=1e-15)
    for src in ("kiss-icp", "external", "standstill"):
        assert scale_delta(OdometryDelta(0, 1, 3.0, 0.2, 0.05, cov, src), 0.9).dx == 3.0


class _Fix:
    def __init__(self, s: float) -> None:
        self.quality = type("Q", (), {"scale": s})()


class _Localizer:
    def __init__(self, h: float) -> None:
        self.h = h

    def with_height(self, h: float) -> _Localizer:
        return _Localizer(h)


def test_online_the_height_switches_once_the_pool_is_significant_and_is_measured_again_after() -> None:
    cfg = type("C", (), {"calibration": type("K", (), {"estimate_height": True, "height_min_change": 0.025})()})()
    fe = type("F", (), {"localizer": _Localizer(2.2)})()
    oh = OnlineHeight(cfg, 2.2)
    rng = np.random.default_rng(2)
    for k in range(oh.min_frames + oh.confirm - 2):  # the pool is big enough at 19, confirmed on the 5th after
        oh.observe(k, _Fix(2.0 / 2.2 + 0.005 * rng.standard_normal()), fe)
    assert fe.localizer.h == 2.2 and oh.delta(OdometryDelta(0, 1, 1.0, 0, 0, np.eye(3), "vo")).dx == 1.0
    k_switch = oh.min_frames + oh.confirm - 2
    oh.observe(k_switch, _Fix(2.0 / 2.2), fe)
    assert abs(fe.localizer.h - 2.0) < 0.01 and oh.switches == [k_switch]
    assert abs(oh.delta(OdometryDelta(0, 1, 1.0, 0, 0, np.eye(3), "vo")).dx - fe.localizer.h / 2.2) < 1e-12
    for k in range(k_switch + 1, k_switch + 40):  # measured against the new height: near 1, no further switch
        oh.observe(k, _Fix(1.0 + 0.005 * rng.standard_normal()), fe)
    d, note = oh.result()
    assert d is not None and d["applied"] and abs(d["estimated_m"] - 2.0) < 0.02 and oh.switches == [k_switch]
    assert note is not None and "2.20 m" in note


@pytest.mark.parametrize("pitch_err_deg", [0.0, 0.3])
def test_the_height_scale_is_told_apart_from_a_pitch_error_on_a_level_car_camera(pitch_err_deg: float) -> None:
    # a BEV drawn at a height 10 % too large and a pitch off by pitch_err_deg, of a camera 1.65 m up and
    # pitched 1 deg down: the homography's model gives the height's 1 / 1.1 (an affine fit said 0.977 with
    # the 0.3 deg: the pitch's stretch is 2-3 % per 0.1 deg at these distances)
    from fusion.core.camera import ground_from_pixel, pixel_from_ground

    intr = Intrinsics(960, 540, 480.0, 480.0, 479.5, 269.5)
    h_true, p_true, gsd = 1.65, np.deg2rad(1.0), 0.1
    h_used, p_used = 1.1 * h_true, p_true + np.deg2rad(pitch_err_deg)
    win = _texture(600, 600, 7)
    uw0, vw0 = 300.0, 560.0  # the camera's ground point in the window, heading up (-v)
    bw, bh, near = 200, 240, 4.0
    geo = BevGeometry(intr, h_used, p_used, 0.0, (bw / 2, bh + near / gsd), gsd)
    vv, uu = np.mgrid[0:bh, 0:bw].astype(np.float64)
    g_used = geo.ground(np.stack([uu.ravel(), vv.ravel()], 1))
    g_true = ground_from_pixel(intr, h_true, p_true, 0.0, pixel_from_ground(intr, h_used, p_used, 0.0, g_used))
    mu = (uw0 - g_true[:, 1] / gsd).reshape(bh, bw).astype(np.float32)
    mv = (vw0 - g_true[:, 0] / gsd).reshape(bh, bw).astype(np.float32)
    bev = cv2.remap(win, mu, mv, cv2.INTER_LINEAR)
    valid = np.isfinite(mu) & (mu > 0) & (mu < 599) & (mv > 0) & (mv < 599)
    # the rigid registration: BEV px -> window px, the camera's ground point onto its true place
    A = np.array([[1.0, 0.0, uw0 - geo.origin_px[0]], [0.0, 1.0, vw0 - geo.origin_px[1]], [0.0, 0.0, 1.0]])
    s = bev_scale(bev, valid, win.astype(np.float32), np.ones(win.shape, bool), A, geo)
    assert s is not None and abs(s - 1 / 1.1) < 0.003
