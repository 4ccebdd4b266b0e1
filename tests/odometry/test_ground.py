"""Ground-plane (homography) odometry on rendered views of a textured ground plane."""

from __future__ import annotations

import numpy as np
import pytest
from odo_synth import arc_trajectory, default_camera, make_ground, relative, render

from frontend.calibration import GroundFlowCalibrator
from frontend.odometry import FallbackOdometry, make_odometry
from frontend.odometry.common import OdometryFrame, integrate
from frontend.odometry.ground import GroundOdometry
from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.config import CalibrationConfig, OdometryConfig


@pytest.fixture(scope="module")
def ground():
    return make_ground(np.random.default_rng(7), size_m=100.0, res_m=0.05)


@pytest.fixture(scope="module")
def drive(ground):
    """An arc with pitch and roll varying by 1 deg: poses, angles and the rendered frames."""
    rng = np.random.default_rng(21)
    poses = arc_trajectory(12, 2.0, 2.0, wiggle=1.5, rng=rng) + [-20.0, -10.0, 0.3]
    pitch = np.deg2rad(8.0 + rng.normal(0, 1.0, len(poses)))
    roll = np.deg2rad(rng.normal(0, 1.0, len(poses)))
    cam = default_camera()
    images = [render(ground, cam, *p, pitch[k], roll[k]) for k, p in enumerate(poses)]
    return poses, pitch, roll, images


def _frames(drive, keypoints=None, pairs=None):
    poses, pitch, roll, images = drive
    return [OdometryFrame(k, 0.25 * k, index=k, image=img, pitch_rad=pitch[k], roll_rad=roll[k],
                          ground=None if keypoints is None else keypoints[k],
                          ground_pair=None if pairs is None else pairs[k]) for k, img in enumerate(images)]


def _run(odo, frames):
    return [r for r in (odo.push(f) for f in frames) if r is not None]


def test_ground_odometry_metric_steps_and_drift_below_half_percent(drive):
    poses = drive[0]
    res = _run(GroundOdometry(OdometryConfig(), default_camera()), _frames(drive))
    assert len(res) == len(poses) - 1 and all(r.ok and r.delta.source == "ground" for r in res)
    errs = []
    for k, r in enumerate(res, start=1):
        tx, ty, tyaw = relative(poses[k - 1], poses[k])
        errs.append((r.delta.dx - tx, r.delta.dy - ty, r.delta.dyaw - tyaw))
        assert np.all(np.abs(errs[-1]) < 4 * np.sqrt(np.diag(r.delta.cov)))  # the covariance covers it
        assert r.residual < 1.5  # px, the inliers' transfer error
    errs = np.array(errs)
    assert np.abs(errs[:, :2]).max() < 0.03  # m per 2 m step: the scale comes from the camera height
    assert np.rad2deg(np.abs(errs[:, 2]).max()) < 0.15
    track = integrate([r.delta for r in res], *poses[0])
    assert np.hypot(*(track[-1, :2] - poses[-1, :2])) < 0.005 * 2.0 * (len(poses) - 1)


def test_the_calibrators_features_are_reused_exactly(drive, monkeypatch):
    """Keypoints handed over in ``OdometryFrame.ground`` (the ground-flow calibrator's, found for the
    same attitude) give the deltas of the source's own detection to 1e-9, and no detection runs."""
    poses, pitch, roll, images = drive
    cal = GroundFlowCalibrator(CalibrationConfig(), default_camera())
    kps = []
    for k, img in enumerate(images):
        cal.measure(img, (pitch[k], roll[k]))
        kps.append(cal.last_keypoints)
    own = _run(GroundOdometry(OdometryConfig(), default_camera()), _frames(drive))
    odo = GroundOdometry(OdometryConfig(), default_camera())
    monkeypatch.setattr(odo.features_of, "detect", lambda *a: pytest.fail("detected again"))
    shared = _run(odo, _frames(drive, kps))
    for a, b in zip(own, shared, strict=True):
        assert np.allclose([a.delta.dx, a.delta.dy, a.delta.dyaw], [b.delta.dx, b.delta.dy, b.delta.dyaw],
                           atol=1e-9, rtol=0)
        assert np.allclose(a.delta.cov, b.delta.cov, atol=1e-12, rtol=0)


def test_the_calibrators_fit_is_reused(drive, monkeypatch):
    """With the calibrator's fit of the same two frames (``OdometryFrame.ground_pair``) the odometry
    fits nothing: its deltas equal those of its own fit to 1e-9 (the same MAGSAC homography, the
    decomposition picked with the odometry's own prior) and their covariances still cover the truth.
    A fit of other keypoints is not taken."""
    poses, pitch, roll, images = drive
    cal = GroundFlowCalibrator(CalibrationConfig(), default_camera())
    kps, pairs = [], []
    for k, img in enumerate(images):
        cal.measure(img, (pitch[k] + 0.01, roll[k] - 0.01))  # another prior than the odometry's
        kps.append(cal.last_keypoints)
        pairs.append(cal.last_pair)
    assert pairs[0] is None and all(p is not None for p in pairs[1:])
    own = _run(GroundOdometry(OdometryConfig(), default_camera()), _frames(drive, kps))
    odo = GroundOdometry(OdometryConfig(), default_camera())
    monkeypatch.setattr(odo.features_of, "pair", lambda *a: pytest.fail("fitted again"))
    shared = _run(odo, _frames(drive, kps, pairs))
    for k, (a, b) in enumerate(zip(own, shared, strict=True), start=1):
        assert np.allclose([a.delta.dx, a.delta.dy, a.delta.dyaw], [b.delta.dx, b.delta.dy, b.delta.dyaw],
                           atol=1e-9, rtol=0)
        e = np.subtract([b.delta.dx, b.delta.dy, b.delta.dyaw], relative(poses[k - 1], poses[k]))
        assert np.all(np.abs(e) < 4 * np.sqrt(np.diag(b.delta.cov)))
    # pairs shifted by one frame: their keypoints are not this pair's, so the odometry fits its own
    calls = []
    odo = GroundOdometry(OdometryConfig(), default_camera())
    real = odo.features_of.pair
    monkeypatch.setattr(odo.features_of, "pair", lambda *a: calls.append(1) or real(*a))
    _run(odo, _frames(drive, kps, [None] + pairs[:-1]))
    assert len(calls) == len(images) - 1


def test_ground_odometry_reasons(drive):
    cam = default_camera()
    flat = np.full((cam.intrinsics.height, cam.intrinsics.width, 3), 128, np.uint8)
    odo = GroundOdometry(OdometryConfig(), cam)
    assert odo.push(OdometryFrame(0, 0.0, image=flat)) is None
    assert odo.push(OdometryFrame(1, 0.1, image=flat)).status == "few-ground-matches"
    r = odo.push(OdometryFrame(2, 0.2, image=None))
    assert r.status == "no-image" and (r.frame_i, r.frame_j) == (1, 2)
    frames = _frames(drive)[:2]
    odo = GroundOdometry(OdometryConfig(max_speed_mps=1.0), cam)  # 2 m in 0.25 s is 8 m/s
    assert _run(odo, frames)[0].status == "implausible-motion"
    odo = GroundOdometry(OdometryConfig(ground_min_inlier_ratio=1.0), cam)  # every match an inlier: never
    assert _run(odo, frames)[0].status == "few-ground-matches"


def test_auto_is_the_ground_source_first(drive):
    """``auto`` without LiDAR: ground, then vo, then bev per pair (the order is tested with stubs in
    test_camera.py); on textured road the ground homography answers every pair."""
    cam = default_camera()
    auto = make_odometry(OdometryConfig(source="auto"), cam)
    assert isinstance(auto, FallbackOdometry)
    frames = _frames(drive)[:3]
    res = _run(auto, frames)
    assert all(r.ok and r.delta.source == "ground" for r in res)


@pytest.fixture(scope="module")
def level_drive(ground):
    """A KITTI-like rig (1242x375, 81.5 deg, 1.65 m up) about 1 deg from level, 1 m steps at 10 Hz, its
    pitch jittering 0.2 deg from frame to frame: the road is a narrow band of rows."""
    rng = np.random.default_rng(5)
    poses = arc_trajectory(14, 1.0, 0.6, wiggle=0.3, rng=rng) + [-20.0, -10.0, 0.3]
    pitch = np.deg2rad(1.0 + rng.normal(0, 0.2, len(poses)))
    roll = np.deg2rad(0.3 + rng.normal(0, 0.1, len(poses)))
    cam = CameraMount(Intrinsics.from_hfov(1242, 375, 81.5), 1.65)
    images = [render(ground, cam, *p, pitch[k], roll[k]) for k, p in enumerate(poses)]
    return cam, poses, pitch, roll, images


def _level_errors(level_drive, solver, pitch_error_deg=0.0, sigma_deg=None, **cfg):
    cam, poses, pitch, roll, images = level_drive
    sig = None if sigma_deg is None else (np.deg2rad(sigma_deg),) * 2
    frames = [OdometryFrame(k, 0.1 * k, index=k, image=img, pitch_rad=pitch[k] + np.deg2rad(pitch_error_deg),
                            roll_rad=roll[k], attitude_sigma_rad=sig) for k, img in enumerate(images)]
    res = _run(GroundOdometry(OdometryConfig(ground_solver=solver, **cfg), cam), frames)
    assert len(res) == len(poses) - 1 and all(r.ok for r in res)
    e = np.array([np.subtract([r.delta.dx, r.delta.dy, r.delta.dyaw], relative(poses[k - 1], poses[k]))
                  for k, r in enumerate(res, start=1)])
    sd = np.array([np.sqrt(np.diag(r.delta.cov)) for r in res])
    return e, sd


def test_a_level_camera_takes_the_plane_from_its_attitude(level_drive):
    """Near level, the homography's own plane estimate trades against the step's length; given the plane
    by the frame's attitude (PnP on the back-projected points) the steps are metric to 1 %."""
    e_plane, sd_plane = _level_errors(level_drive, "plane")
    e_hom, _ = _level_errors(level_drive, "homography")
    assert np.abs(e_plane[:, 0]).max() < 0.01  # m per 1 m step
    assert np.rad2deg(np.abs(e_plane[:, 2]).max()) < 0.1
    assert np.abs(e_plane[:, 0]).mean() < 0.5 * np.abs(e_hom[:, 0]).mean()
    assert np.all(np.abs(e_plane) < 4 * sd_plane)
    e_auto, _ = _level_errors(level_drive, "auto")
    assert np.abs(e_auto[:, 0]).mean() <= np.abs(e_hom[:, 0]).mean()


def test_the_attitudes_sigma_covers_its_error(level_drive):
    """A pitch 0.3 deg off (the camera's height over a 10-deg ray: 3 % of the step) is inside the
    covariance the calibrator's 0.3-deg sigma gives, and outside the one a 0.02-deg sigma gives (the
    source's floor set small, so that the fit's own covariance shows)."""
    small = {"sigma_frac": 0.001, "min_sigma_m": 0.001}
    e, sd = _level_errors(level_drive, "plane", pitch_error_deg=0.3, sigma_deg=0.3, **small)
    assert np.abs(e[:, 0]).mean() > 0.01  # the pitch error does scale the steps
    assert np.all(np.abs(e[:, 0]) < 3 * sd[:, 0])
    e, sd = _level_errors(level_drive, "plane", pitch_error_deg=0.3, sigma_deg=0.02, **small)
    assert np.mean(np.abs(e[:, 0]) > 3 * sd[:, 0]) > 0.5


def test_without_an_attitude_auto_keeps_the_homographys_step(drive):
    """A frame whose calibration failed comes without pitch and roll (and the sequence gives no mount):
    the plane would be the level one, 8 deg off, so ``auto`` keeps the homography's own step."""
    poses, _pitch, _roll, images = drive
    frames = [OdometryFrame(k, 0.25 * k, index=k, image=img) for k, img in enumerate(images[:4])]
    cam = default_camera()
    auto = _run(GroundOdometry(OdometryConfig(ground_solver="auto"), cam), frames)
    hom = _run(GroundOdometry(OdometryConfig(ground_solver="homography"), cam), frames)
    assert [r.status for r in auto] == [r.status for r in hom] and any(r.ok for r in auto)
    for a, h in zip(auto, hom, strict=True):
        if a.ok:
            assert (a.delta.dx, a.delta.dy, a.delta.dyaw) == (h.delta.dx, h.delta.dy, h.delta.dyaw)
