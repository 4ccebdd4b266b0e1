from __future__ import annotations

import numpy as np
import pytest

from fusion.core.camera import (
    Intrinsics,
    R_body_from_cam,
    ground_from_pixel,
    ground_homography,
    pixel_from_ground,
)

INTR = Intrinsics.from_hfov(960, 540, 90.0)


def test_rotation_is_proper() -> None:
    for p, r in [(0.0, 0.0), (0.2, -0.05), (-0.1, 0.3)]:
        R = R_body_from_cam(p, r)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)


def test_pitch_down_puts_ground_ahead_lower_in_image() -> None:
    # a level camera sees the horizon at the principal point; pitched down, a far point moves up
    far = np.array([[1e6, 0.0]])
    uv0 = pixel_from_ground(INTR, 2.0, 0.0, 0.0, far)
    uv1 = pixel_from_ground(INTR, 2.0, np.deg2rad(10), 0.0, far)
    assert uv0[0, 1] == pytest.approx(INTR.cy, abs=0.01)
    assert uv1[0, 1] < uv0[0, 1] - 50  # horizon above the centre when looking down


def test_roll_sign_convention_right_end_of_horizon_lower() -> None:
    # sequence-format.md: roll positive when the right end of the horizon is lower than the left
    roll = np.deg2rad(3.0)
    left, right = np.array([[1e6, 3e5]]), np.array([[1e6, -3e5]])  # far left (y+) and far right (y-)
    ul = pixel_from_ground(INTR, 2.0, 0.1, roll, left)[0]
    ur = pixel_from_ground(INTR, 2.0, 0.1, roll, right)[0]
    assert ur[0] > ul[0]
    assert ur[1] > ul[1]  # larger v = lower in the image
    slope = np.degrees(np.arctan2(ur[1] - ul[1], ur[0] - ul[0]))
    assert slope == pytest.approx(3.0, abs=0.05)


@pytest.mark.parametrize("dist", [(0, 0, 0, 0, 0), (-0.12, 0.03, 0.001, -0.0005, 0.0)])
def test_ground_pixel_round_trip(dist: tuple[float, ...]) -> None:
    intr = Intrinsics(960, 540, 700.0, 702.0, 481.3, 268.9, dist)  # type: ignore[arg-type]
    rng = np.random.default_rng(1)
    xy = np.stack([rng.uniform(3, 30, 200), rng.uniform(-8, 8, 200)], axis=1)
    uv = pixel_from_ground(intr, 1.65, np.deg2rad(9.0), np.deg2rad(-2.5), xy)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < 960) & (uv[:, 1] >= 0) & (uv[:, 1] < 540)
    assert inside.sum() > 100
    xy, uv = xy[inside], uv[inside]
    back = ground_from_pixel(intr, 1.65, np.deg2rad(9.0), np.deg2rad(-2.5), uv)
    tol = 1e-9 if not any(dist) else 1e-6
    np.testing.assert_allclose(back, xy, atol=tol * 30)


def test_pixels_above_horizon_do_not_hit_ground() -> None:
    g = ground_from_pixel(INTR, 2.0, np.deg2rad(5), 0.0, np.array([[480.0, 10.0], [480.0, 530.0]]))
    assert np.isnan(g[0]).all() and np.isfinite(g[1]).all()


def test_ground_homography_equals_projection() -> None:
    H = ground_homography(INTR, 2.0, 0.15, 0.02)
    xy = np.array([[5.0, 1.0], [12.0, -3.0], [20.0, 4.0]])
    p = (H @ np.c_[xy, np.ones(3)].T).T
    np.testing.assert_allclose(p[:, :2] / p[:, 2:], pixel_from_ground(INTR, 2.0, 0.15, 0.02, xy), atol=1e-9)


def test_intrinsics_scaled_keeps_rays() -> None:
    s = INTR.scaled(0.5)
    r1 = INTR.rays(np.array([[100.0, 50.0]]))
    r2 = s.rays(np.array([[(100.0 + 0.5) * 0.5 - 0.5, (50.0 + 0.5) * 0.5 - 0.5]]))
    np.testing.assert_allclose(r1, r2, atol=1e-12)


@pytest.mark.parametrize("dist", [(-0.02, 0.004, 0.0, 0.0, 0.0), (-0.28, 0.07, 0.001, -0.0015, 0.0)])
def test_undistort_inverts_distort_and_stops_early_only_when_converged(dist: tuple[float, ...]) -> None:
    """Round trip to 1e-12 over the whole image (a mild lens and a strong wide-angle one); the early
    stop gives the 20-step answer to 1e-15."""
    from dataclasses import replace

    intr = replace(INTR, distortion=dist)
    rng = np.random.default_rng(3)
    xy = (rng.uniform([0, 0], [intr.width, intr.height], (500, 2)) - [intr.cx, intr.cy]) / [intr.fx, intr.fy]
    xy_u = intr.undistort_normalized(xy)
    np.testing.assert_allclose(intr.distort_normalized(xy_u), xy, atol=1e-12)
    np.testing.assert_allclose(xy_u, intr.undistort_normalized(xy, tol=-1.0), atol=1e-15)
    assert intr.undistort_normalized(np.zeros((0, 2))).shape == (0, 2)
