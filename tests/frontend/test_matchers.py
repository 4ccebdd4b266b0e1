"""Matchers: the registry, and the dense matcher's exact recovery of a pure shift and a pure rotation of a
window (to a fraction of a pixel), on the synthetic street world's orthophoto."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from frontend.aerial import AerialWindower, gradients
from frontend.ipm import Bev
from frontend.matchers import MATCHERS, DenseAlignment, Matches, make_matcher
from frontend.matchers.dense import DenseMatcher, doubled_angle
from frontend.registration import Registrar
from fusion.core.config import AerialConfig, MatcherConfig, RegistrationConfig
from fusion.core.errors import ConfigError

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_scene import make_world  # noqa: E402


@pytest.fixture(scope="module")
def world():  # noqa: ANN201
    return make_world(0, size_m=120.0)


def test_registry_names_and_unknown_name() -> None:
    assert set(MATCHERS) == {"sift", "orb", "xfeat", "superpoint-lightglue", "dense"}
    with pytest.raises(ConfigError) as e:
        make_matcher(MatcherConfig(name="surf"))
    for name in MATCHERS:
        assert name in str(e.value)
    with pytest.raises(ConfigError, match="model_path"):
        make_matcher(MatcherConfig(name="xfeat"))


def _window_and_bev(world, i: int, phi: float, shift_px: tuple[float, float], sweep_deg: float = 6.0):  # noqa: ANN001, ANN202
    """A heading-up window at path index i and a BEV cut from that window by a known transform:
    x_window = R(phi) (x_bev - origin) + camera_px, with a trapezoid valid mask like a camera's."""
    wdr = AerialWindower(AerialConfig(), world.ortho, 0.1)
    xy, yaw = world.path_xy[i], float(world.path_yaw[i])
    win = wdr.cut_box(xy, yaw, (-12.0, 34.0, -17.0, 17.0), np.deg2rad(sweep_deg))
    o = np.array([99.5, 219.5])
    cam = np.array(win.georef.px_from_map(xy[None])[0]) + np.asarray(shift_px)
    c, s = np.cos(phi), np.sin(phi)
    R = np.array([[c, -s], [s, c]])
    M = np.hstack([R, (cam - R @ o)[:, None]])  # bev px -> window px
    img = cv2.warpAffine(win.gray, M, (200, 200), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    valid = np.zeros((200, 200), np.uint8)
    cv2.fillConvexPoly(valid, np.array([[0, 0], [199, 0], [199, 120], [120, 199], [80, 199], [0, 120]], np.int32), 1)
    img[valid == 0] = 0
    return Bev(img.astype(np.uint8), valid > 0, 0.1, (float(o[0]), float(o[1]))), win, cam


@pytest.mark.parametrize("shift", [(0.0, 0.0), (7.3, -4.6), (-21.0, 13.5)])
def test_dense_recovers_a_pure_shift(world, shift: tuple[float, float]) -> None:  # noqa: ANN001
    bev, win, cam = _window_and_bev(world, 150, 0.0, shift)
    a = DenseMatcher(MatcherConfig(name="dense")).match(bev, win)
    assert isinstance(a, DenseAlignment)
    assert np.linalg.norm(np.array(a.camera_window_px) - cam) < 0.25  # px
    assert abs(a.rotation_rad) < np.deg2rad(0.3)
    assert a.score > 0.9


@pytest.mark.parametrize("phi_deg", [-4.7, 3.2])
def test_dense_recovers_a_pure_rotation(world, phi_deg: float) -> None:  # noqa: ANN001
    bev, win, cam = _window_and_bev(world, 200, np.deg2rad(phi_deg), (0.0, 0.0))
    a = DenseMatcher(MatcherConfig(name="dense")).match(bev, win)
    assert np.linalg.norm(np.array(a.camera_window_px) - cam) < 0.3  # px, 12 m from the BEV's centre
    assert abs(np.rad2deg(a.rotation_rad) - phi_deg) < 0.1


def test_doubled_angle_field_turns_with_the_image() -> None:
    """Rotating the field (warp + 2 phi turn of the values) equals the field of the rotated image."""
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (160, 160)).astype(np.float32), (0, 0), 3)
    valid = np.ones((160, 160), bool)
    phi = np.deg2rad(20.0)
    o = np.array([80.0, 80.0])
    f0 = doubled_angle(gradients(img), valid, 2.0)
    f_rot, m = DenseMatcher._rotate_field(f0, valid.astype(np.float32), o, phi, (160, 160), o)
    c, s = np.cos(phi), np.sin(phi)
    M = np.hstack([[[c, -s], [s, c]], (o - np.array([[c, -s], [s, c]]) @ o)[:, None]])
    img_rot = cv2.warpAffine(img, M, (160, 160))
    f1 = doubled_angle(gradients(img_rot), valid, 2.0)
    inner = np.zeros((160, 160), bool)
    inner[50:110, 50:110] = True
    a, b = f_rot[inner].ravel(), f1[inner].ravel()
    assert np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)) > 0.95


def test_sift_recovers_a_shift_on_same_modality(world) -> None:  # noqa: ANN001
    bev, win, cam = _window_and_bev(world, 150, 0.0, (6.0, -3.0))
    m = make_matcher(MatcherConfig(name="sift"))
    res = m.match(bev, win)
    assert isinstance(res, Matches)
    reg = Registrar(RegistrationConfig(min_inliers=6)).register(res, bev, win, win.georef.map_from_px(cam[None])[0],
                                                                np.eye(2) * 9)
    assert reg.ok, reg.detail
    p = reg.A_window_from_bev @ np.array([*bev.origin_px, 1.0])
    assert np.linalg.norm(p[:2] - cam) < 0.5
    assert "sift:keypoints" in win.base.cache  # the orthophoto's keypoints were cached on the base


def _dashed_road(h: int = 700, w: int = 400, seed: int = 0) -> np.ndarray:
    """A straight road along v: continuous edge lines and centre dashes of period 9 m (3 m on), 0.1 m/px."""
    img = np.full((h, w), 70, np.float32)
    img[:, 120:124] = img[:, 276:280] = 220  # edge lines
    for v0 in range(0, h, 90):
        img[v0:v0 + 30, 198:202] = 220  # dashes
    rng = np.random.default_rng(seed)
    return np.clip(cv2.GaussianBlur(img + rng.normal(0, 6, img.shape).astype(np.float32), (0, 0), 1.0), 0, 255)


def _road_pair(use_prior_at: np.ndarray | None):  # noqa: ANN202
    from frontend.aerial import AerialWindow
    from fusion.core.raster import RasterGeoref

    gray = _dashed_road()
    g = RasterGeoref.centred(0.0, 0.0, 0.1, gray.shape[1], gray.shape[0])
    cam = np.array([199.5, 499.5])  # the true camera point in the window
    win = AerialWindow(gray.astype(np.uint8), gray, gradients(gray), np.ones(gray.shape, bool), g, np.pi / 2,
                       tuple(use_prior_at if use_prior_at is not None else cam), np.eye(2, 3),
                       heading_sweep_rad=np.deg2rad(2.0), heading_sigma_rad=np.deg2rad(1.0),
                       prior_cov_px=np.eye(2) * 30.0**2 if use_prior_at is not None else None)
    o = np.array([99.5, 219.5])
    tl = np.array([100, 280])  # the BEV's top-left pixel in the window: the camera point is tl + o
    other = _dashed_road(seed=1)  # the same markings, another noise: a second view
    crop = other[tl[1]:tl[1] + 200, tl[0]:tl[0] + 200]
    valid = np.ones((200, 200), bool)
    return Bev(crop.astype(np.uint8), valid, 0.1, (float(o[0]), float(o[1]))), win, tl + o


def test_dense_dash_aliasing_is_flagged_and_elongated() -> None:
    """Repeated dashes alias every 9 m along the road: without a prior the other modes carry most of the
    posterior mass, and the covariance is long along the road (v) and short across it (u)."""
    bev, win, cam = _road_pair(None)
    a = DenseMatcher(MatcherConfig(name="dense", dense_use_prior=False)).match(bev, win)
    assert a.alias_prob > 0.3
    cov = np.asarray(a.cov_camera_px)
    assert np.sqrt(cov[1, 1]) > 5 * np.sqrt(cov[0, 0])
    reg = Registrar(RegistrationConfig()).register(a, bev, win, np.zeros(2), np.eye(2) * 100)
    assert reg.status == "weak-peak"


def test_dense_prior_resolves_the_alias() -> None:
    """With the prior at the truth (3 m sigma), the 9 m aliases are 3 sigma away: one mode wins."""
    bev, win, cam = _road_pair(np.array([199.5, 499.5]) + [0.0, 12.0])  # prior 1.2 m off along the road
    a = DenseMatcher(MatcherConfig(name="dense")).match(bev, win)
    assert a.alias_prob < 0.1
    assert np.linalg.norm(np.array(a.camera_window_px) - cam) < 0.5
