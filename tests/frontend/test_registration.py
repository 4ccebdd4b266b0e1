"""Robust registration: exact recovery of known transforms, every rejection reason, and a covariance that
matches the scatter of the camera point under match noise."""

from __future__ import annotations

import numpy as np
import pytest

from frontend.aerial import AerialWindow
from frontend.ipm import Bev
from frontend.matchers import DenseAlignment, Matches
from frontend.registration import REASONS, Registrar, floor_cov
from fusion.core.config import RegistrationConfig
from fusion.core.raster import RasterGeoref

ORIGIN = (100.0, 230.0)  # the camera point below a 200x200 BEV


def _bev() -> Bev:
    return Bev(np.zeros((200, 200), np.uint8), np.ones((200, 200), bool), 0.1, ORIGIN)


def _window(yaw_up: float = np.pi / 2) -> AerialWindow:
    g = RasterGeoref.centred(690_000.0, 5_335_000.0, 0.1, 400, 400, yaw_up_rad=yaw_up)
    z = np.zeros((400, 400), np.uint8)
    return AerialWindow(z, z.astype(np.float32), np.zeros((400, 400, 2), np.float32), np.ones((400, 400), bool), g,
                        yaw_up, (199.5, 199.5), np.eye(2, 3))


def _similar(src: np.ndarray, phi: float, s: float, t: np.ndarray) -> np.ndarray:
    c, si = np.cos(phi), np.sin(phi)
    return s * src @ np.array([[c, -si], [si, c]]).T + t


def _matches(rng: np.random.Generator, n_in: int, n_out: int, phi: float = 0.0, s: float = 1.0,
             t: tuple[float, float] = (100.0, 80.0), noise_px: float = 0.0) -> Matches:
    src = rng.uniform(0, 200, (n_in + n_out, 2))
    dst = _similar(src, phi, s, np.array(t))
    dst[:n_in] += rng.normal(0, noise_px, (n_in, 2)) if noise_px else 0.0
    dst[n_in:] = rng.uniform(0, 400, (n_out, 2))
    return Matches(src, dst, np.ones(len(src)))


def _truth_xy(win: AerialWindow, phi: float, s: float, t: tuple[float, float]) -> np.ndarray:
    cam = _similar(np.array([ORIGIN]), phi, s, np.array(t))
    return win.georef.map_from_px(cam)[0]


@pytest.mark.parametrize("model", ["similarity", "homography"])
def test_exact_shift_and_rotation_with_outliers(model: str) -> None:
    rng = np.random.default_rng(1)
    phi, t = np.deg2rad(7.0), (95.0, 70.0)
    m = _matches(rng, 60, 30, phi, 1.0, t)
    win = _window()
    reg = Registrar(RegistrationConfig(model=model)).register(m, _bev(), win, _truth_xy(win, phi, 1, t), np.eye(2) * 9)
    assert reg.ok, reg.detail
    assert np.linalg.norm(reg.xy_m - _truth_xy(win, phi, 1.0, t)) < 1e-6
    assert reg.inliers == 60
    # the BEV's up is the heading: a clockwise on-screen turn of the BEV by phi means a heading phi less
    assert reg.yaw_rad == pytest.approx(np.pi / 2 - phi, abs=1e-6)
    assert np.linalg.eigvalsh(reg.cov_m2).min() >= 0.05**2 - 1e-12  # the floor, min_sigma_m


def test_rotated_window_maps_to_world_yaw() -> None:
    rng = np.random.default_rng(2)
    win = _window(yaw_up=0.3)
    m = _matches(rng, 40, 0, 0.0, 1.0, (100.0, 80.0))
    reg = Registrar(RegistrationConfig()).register(m, _bev(), win, _truth_xy(win, 0, 1, (100, 80)), np.eye(2) * 9)
    assert reg.ok and reg.yaw_rad == pytest.approx(0.3, abs=1e-9)


def test_covariance_matches_monte_carlo_scatter() -> None:
    rng = np.random.default_rng(3)
    win = _window()
    reg0 = Registrar(RegistrationConfig(min_sigma_m=1e-6, reproj_px=5.0))
    pts, covs = [], []
    src = rng.uniform(0, 200, (40, 2))
    for _ in range(200):
        dst = _similar(src, 0.05, 1.0, np.array([100.0, 80.0])) + rng.normal(0, 0.7, src.shape)
        r = reg0.register(Matches(src, dst, np.ones(40)), _bev(), win, _truth_xy(win, 0.05, 1, (100, 80)),
                          np.eye(2) * 100)
        assert r.ok
        pts.append(r.xy_m)
        covs.append(r.cov_m2)
    emp = np.cov(np.array(pts).T)
    pred = np.mean(covs, axis=0)
    ratio = np.trace(emp) / np.trace(pred)
    assert 0.7 < ratio < 1.4
    # the camera point lies below the BEV: the covariance is larger than that of the BEV's centre
    assert np.sqrt(np.trace(pred)) > 0.7 * 0.1 * np.sqrt(2 / 40)


def test_reason_few_matches() -> None:
    reg = Registrar(RegistrationConfig()).register(_matches(np.random.default_rng(0), 3, 0), _bev(), _window(),
                                                   np.zeros(2), np.eye(2))
    assert reg.status == "few-matches"


def test_reason_few_inliers() -> None:
    reg = Registrar(RegistrationConfig()).register(_matches(np.random.default_rng(0), 0, 40), _bev(), _window(),
                                                   np.zeros(2), np.eye(2))
    assert reg.status == "few-inliers"


def test_reason_low_inlier_ratio() -> None:
    m = _matches(np.random.default_rng(0), 20, 200)
    reg = Registrar(RegistrationConfig(min_inliers=12, min_inlier_ratio=0.25)).register(
        m, _bev(), _window(), np.zeros(2), np.eye(2))
    assert reg.status == "low-inlier-ratio" and reg.inliers >= 12


@pytest.mark.parametrize("model", ["similarity", "homography"])
def test_reason_bad_scale(model: str) -> None:
    m = _matches(np.random.default_rng(0), 50, 0, 0.0, 1.4, (50.0, 40.0))
    reg = Registrar(RegistrationConfig(model=model)).register(m, _bev(), _window(), np.zeros(2), np.eye(2))
    assert reg.status == "bad-scale" and reg.scale == pytest.approx(1.4, abs=1e-3)


def test_reason_far_from_prior() -> None:
    win = _window()
    m = _matches(np.random.default_rng(0), 50, 0)
    truth = _truth_xy(win, 0, 1, (100, 80))
    r = Registrar(RegistrationConfig(max_prior_sigma=4.0))
    assert r.register(m, _bev(), win, truth + [5.0, 0.0], np.eye(2) * 4.0).ok  # 2.5 sigma
    assert r.register(m, _bev(), win, truth + [9.0, 0.0], np.eye(2) * 4.0).status == "far-from-prior"  # 4.5 sigma


def _dense(score: float, ratio: float, cov_px: float = 1.0) -> DenseAlignment:
    return DenseAlignment((150.0, 300.0), 0.0, np.eye(2) * cov_px, 0.01, score, ratio, ORIGIN)


def test_dense_alignment_and_reason_weak_peak() -> None:
    win = _window()
    r = Registrar(RegistrationConfig(min_score=0.25, min_peak_ratio=1.2, max_fix_sigma_m=2.0))
    truth = win.georef.map_from_px(np.array([[150.0, 300.0]]))[0]
    ok = r.register(_dense(0.5, 1.5), _bev(), win, truth, np.eye(2))
    assert ok.ok and np.allclose(ok.xy_m, truth, atol=1e-9)
    assert np.allclose(ok.cov_m2, np.eye(2) * 0.01, atol=1e-12)  # 1 px^2 at 0.1 m/px
    assert r.register(_dense(0.1, 1.5), _bev(), win, truth, np.eye(2)).status == "weak-peak"
    assert r.register(_dense(0.5, 1.1), _bev(), win, truth, np.eye(2)).status == "weak-peak"
    assert r.register(_dense(0.5, 1.5, cov_px=900.0), _bev(), win, truth, np.eye(2)).status == "weak-peak"
    assert r.register(None, _bev(), win, truth, np.eye(2)).status == "weak-peak"


def test_floor_cov_keeps_large_and_raises_small() -> None:
    c = floor_cov(np.diag([4.0, 1e-6]), 0.1)
    assert np.allclose(np.sort(np.linalg.eigvalsh(c)), [0.01, 4.0])


def test_reason_vocabulary() -> None:
    assert set(REASONS) == {"few-matches", "few-inliers", "low-inlier-ratio", "bad-scale", "far-from-prior",
                            "weak-peak", "roll-gate", "no-aerial"}
