"""The dense BEV alignment's covariance (frontend.odometry.bev.dense_alignment_cov) and its corridor.

Properties: a texture that constrains both directions gives small, similar sigmas; stripes that run
along the direction of travel (a road with only its lane lines) leave the along-track shift
unconstrained, and the covariance must say so instead of claiming a fraction of a pixel.
"""

from __future__ import annotations

import cv2
import numpy as np

from frontend.odometry.bev import BevOdometry, dense_alignment_cov
from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.config import IpmConfig, OdometryConfig

GSD = 0.1
H, W = 200, 200
ORIGIN = (100.0, 220.0)  # (u0, v0): the camera's ground point just below the image, as a BEV has it
IDENTITY = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], np.float32)


def _texture(rng: np.random.Generator) -> np.ndarray:
    img = cv2.GaussianBlur(rng.normal(0.0, 1.0, (H, W)).astype(np.float32), (0, 0), 2.0)
    return (img - img.mean()) / img.std()


def _sigmas(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    noisy = img + 0.05 * rng.normal(0.0, 1.0, img.shape).astype(np.float32)
    m = np.full((H, W), 255, np.uint8)
    cov = dense_alignment_cov(img, noisy, m, m, IDENTITY, GSD, ORIGIN)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    return np.sqrt(np.diag(cov))


def test_texture_constrains_both_directions():
    rng = np.random.default_rng(0)
    s = _sigmas(_texture(rng), rng)
    assert s[0] < 0.02 and s[1] < 0.02  # m: well under a 0.1 m pixel on a rich texture
    assert 0.5 < s[0] / s[1] < 2.0
    assert np.rad2deg(s[2]) < 0.2


def test_lines_along_the_road_leave_the_step_unconstrained():
    rng = np.random.default_rng(1)
    # the BEV's forward axis is -v: stripes constant along v are lines parallel to the travel direction
    u = np.arange(W, dtype=np.float32)
    stripes = np.repeat(np.sin(2 * np.pi * u / 17.0)[None, :], H, axis=0)
    s = _sigmas(stripes, rng)
    assert s[1] < 0.02  # across the lines: still well measured
    assert s[0] > 1.0  # along them: metres, the image has nothing to hold on to
    assert s[0] / s[1] > 100.0


def test_noisier_residual_gives_larger_sigma():
    rng = np.random.default_rng(2)
    img = _texture(rng)
    m = np.full((H, W), 255, np.uint8)
    quiet = dense_alignment_cov(img, img + 0.02 * rng.normal(0, 1, img.shape).astype(np.float32), m, m,
                                IDENTITY, GSD, ORIGIN)
    loud = dense_alignment_cov(img, img + 0.5 * rng.normal(0, 1, img.shape).astype(np.float32), m, m,
                               IDENTITY, GSD, ORIGIN)
    assert np.all(np.diag(loud) > 4.0 * np.diag(quiet))


def test_fallback_corridor_keeps_only_ground_near_the_path():
    cam = CameraMount(Intrinsics(640, 480, 500.0, 500.0, 320.0, 240.0), height_m=1.6, pitch_deg=10.0)
    odo = BevOdometry(OdometryConfig(bev_max_lateral_m=3.0), cam, IpmConfig())
    ipm = odo.ipm
    shape = (int(round((ipm.cfg.far_m - ipm.cfg.near_m) / ipm.cfg.gsd_m)), int(round(2 * ipm.cfg.half_width_m / ipm.cfg.gsd_m)))
    c = odo._corridor(shape) > 0
    u = np.arange(shape[1])
    lateral = (ipm.origin_px[0] - u) * ipm.cfg.gsd_m
    assert np.array_equal(c[0], np.abs(lateral) < 3.0)
    assert np.all(c == c[0])  # the same columns on every row
