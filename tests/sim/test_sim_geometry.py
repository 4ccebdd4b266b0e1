"""The world's geometry lines up: a marker painted at a known map position appears where the
camera model (fusion.core.camera.pixel_from_ground through the true pose) and the orthophoto's
georeference (RasterGeoref.px_from_map) say it should, to well below a pixel."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from fusion.core.camera import Intrinsics, R_body_from_cam, ground_from_pixel, pixel_from_ground
from fusion.sim import PRESETS, Effects, FrameRenderer, World, render_aerial

#: marker positions in the body frame of the pose (x forward, y left, metres); within ~10 m, where a
#: 0.24 m disc is still several pixels tall (farther, point-sampled rendering aliases small features)
BODY_PTS = np.array([[4.5, -1.0], [6.0, 1.5], [8.0, -2.0], [10.0, 0.8], [10.5, 2.5]])


def _world_and_pose(seed: int, s_m: float = 70.0):
    world = World.generate(PRESETS["demo"], np.random.default_rng(seed))
    xy_l = world.drive.at(s_m)[0]
    yaw = float(world.drive.heading(s_m)[0]) + 0.05
    xy_m = world.to_map(xy_l[None])[0]
    return world, xy_m, yaw


def _to_map(xy_m: np.ndarray, yaw: float, body: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return xy_m + np.stack([c * body[:, 0] - s * body[:, 1], s * body[:, 0] + c * body[:, 1]], 1)


def _blob_centroid(img: np.ndarray, uv_guess: np.ndarray, half: int) -> np.ndarray:
    """Intensity-weighted centroid of the bright blob nearest ``uv_guess`` inside a window."""
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float64)
    u0, v0 = int(round(uv_guess[0])), int(round(uv_guess[1]))
    r0, r1 = max(v0 - half, 0), min(v0 + half + 1, gray.shape[0])
    c0, c1 = max(u0 - half, 0), min(u0 + half + 1, gray.shape[1])
    win = gray[r0:r1, c0:c1]
    n, lab = cv2.connectedComponents((win > 128).astype(np.uint8))
    assert n > 1, "no bright blob near the expected position"
    best, best_d = 0, np.inf
    for k in range(1, n):
        vv, uu = np.nonzero(lab == k)
        d = np.hypot(uu.mean() + c0 - uv_guess[0], vv.mean() + r0 - uv_guess[1])
        if d < best_d:
            best, best_d = k, d
    # weights: brightness above the black surround, over the blob grown by 2 px (anti-aliased rim)
    m = cv2.dilate((lab == best).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    w = np.clip(win - 10.0, 0, None) * m
    vv, uu = np.mgrid[r0:r1, c0:c1]
    return np.array([(w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()])


@pytest.mark.parametrize(("distortion", "roll_deg"), [((0.0,) * 5, 0.0), ((-0.05, 0.01, 0.001, -0.001, 0.0), 5.5)])
def test_marker_in_ground_frame_at_projected_pixel(distortion: tuple[float, ...], roll_deg: float) -> None:
    world, xy_m, yaw = _world_and_pose(3)
    pts_m = _to_map(xy_m, yaw, BODY_PTS)
    for p in pts_m:
        world.add_marker(float(p[0]), float(p[1]), radius_m=0.12)
    intr = Intrinsics.from_hfov(800, 450, 90.0, distortion)
    pitch, roll, h = np.deg2rad(12.0), np.deg2rad(roll_deg), 1.97
    renderer = FrameRenderer(world, intr, cars=[])  # no parked car may hide a marker
    img = renderer.render(float(xy_m[0]), float(xy_m[1]), yaw, pitch, roll, h, Effects.none())
    uv_expected = pixel_from_ground(intr, h, pitch, roll, BODY_PTS)
    errs = []
    for uv in uv_expected:
        assert 0 <= uv[0] < intr.width and 0 <= uv[1] < intr.height
        got = _blob_centroid(img, uv, 30)
        errs.append(float(np.hypot(*(got - uv))))
    print(f"frame reprojection errors (px): {np.round(errs, 3)}")
    assert max(errs) < 0.75, f"reprojection errors {np.round(errs, 3)} px"


def test_marker_in_orthophoto_at_georeferenced_pixel() -> None:
    world, xy_m, yaw = _world_and_pose(4)
    pts_m = _to_map(xy_m, yaw, BODY_PTS)
    for p in pts_m:
        world.add_marker(float(p[0]), float(p[1]), radius_m=0.15)
    lo, hi = pts_m.min(0) - 5, pts_m.max(0) + 5
    ortho = render_aerial(world, 0.05, blur_px=0.8, jpeg_quality=70, bounds_map=(lo[0], lo[1], hi[0], hi[1]))
    uv_expected = ortho.georef.px_from_map(pts_m)
    errs = [float(np.hypot(*(_blob_centroid(ortho.image, uv, 12) - uv))) for uv in uv_expected]
    print(f"orthophoto errors (px): {np.round(errs, 3)}")
    assert max(errs) < 0.5, f"orthophoto errors {np.round(errs, 3)} px"


def test_frame_and_orthophoto_agree_through_ground_from_pixel() -> None:
    """A marker found in the frame, lifted to the map with ground_from_pixel and the true pose,
    lands on the same orthophoto pixel as the marker found in the orthophoto."""
    world, xy_m, yaw = _world_and_pose(5, 90.0)
    body = np.array([[7.0, -1.2]])
    pm = _to_map(xy_m, yaw, body)[0]
    world.add_marker(float(pm[0]), float(pm[1]), radius_m=0.12)
    intr = Intrinsics.from_hfov(640, 360, 90.0)
    pitch, roll, h = np.deg2rad(10.0), np.deg2rad(-3.0), 2.03
    img = FrameRenderer(world, intr, cars=[]).render(float(xy_m[0]), float(xy_m[1]), yaw, pitch, roll, h)
    uv = _blob_centroid(img, pixel_from_ground(intr, h, pitch, roll, body)[0], 30)
    g = ground_from_pixel(intr, h, pitch, roll, uv[None])
    p_frame = _to_map(xy_m, yaw, g)[0]
    ortho = render_aerial(world, 0.05, bounds_map=(pm[0] - 5, pm[1] - 5, pm[0] + 5, pm[1] + 5))
    uv_o = _blob_centroid(ortho.image, ortho.georef.px_from_map(pm[None])[0], 12)
    p_ortho = ortho.georef.map_from_px(uv_o[None])[0]
    print(f"frame -> map vs orthophoto -> map: {np.hypot(*(p_frame - p_ortho)):.4f} m")
    assert np.hypot(*(p_frame - p_ortho)) < 0.05  # metres: one orthophoto pixel


def test_parked_car_occludes_the_ground() -> None:
    """A car is a raised object: where it stands, the frame shows the car, not the ground behind."""
    world, xy_m, yaw = _world_and_pose(6)
    intr = Intrinsics.from_hfov(640, 360, 90.0)
    xy_l = world.to_local(np.array([xy_m[0]]), np.array([xy_m[1]]))[0]
    from fusion.sim.world import Box

    c, s = np.cos(yaw), np.sin(yaw)
    car = Box(float(xy_l[0] + 9 * c), float(xy_l[1] + 9 * s), yaw, 4.5, 1.8, 0.18, 1.5, "car", (40.0, 40.0, 160.0))
    pose = (float(xy_m[0]), float(xy_m[1]), yaw, np.deg2rad(11.0), 0.0, 2.0)
    with_car = FrameRenderer(world, intr, cars=[car]).render(*pose)
    without = FrameRenderer(world, intr, cars=[]).render(*pose)
    diff = np.abs(with_car.astype(int) - without.astype(int)).sum(2) > 30
    pitch = np.deg2rad(11.0)
    # the ground at the middle of the car's footprint is hidden behind it
    u, v = np.round(pixel_from_ground(intr, 2.0, pitch, 0.0, np.array([[9.0, 0.0]]))[0]).astype(int)
    assert diff[v - 3:v + 4, u - 3:u + 4].all()
    # and the car rises above its footprint: a point 1 m up its near face shows the car too
    p_body = np.array([[6.75, 0.0, 1.0 - 2.0]])
    u, v = np.round(intr.project(p_body @ R_body_from_cam(pitch, 0.0))[0]).astype(int)
    u_g, v_g = pixel_from_ground(intr, 2.0, pitch, 0.0, np.array([[6.75, 0.0]]))[0]
    assert v < v_g - 20  # well above where the footprint's near edge lies on the image
    assert diff[v - 3:v + 4, u - 3:u + 4].all()
