"""The per-frame localizer end to end on the synthetic street world: a fix where the view is distinctive, the
gate reasons (roll-gate, no-aerial), stage timings and debug images."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from frontend.ipm import Bev
from frontend.localize import FrameLocalizer, attitude_cov
from fusion.core.camera import R_body_from_cam
from fusion.core.config import load_config

sys.path.insert(0, str(Path(__file__).parent))
from synthetic_scene import default_camera, make_world, render_camera  # noqa: E402


@pytest.fixture(scope="module")
def setup():  # noqa: ANN201
    w = make_world(0)
    cam = default_camera()
    loc = FrameLocalizer(load_config(overrides={"matcher": {"name": "dense"}}), cam, w.ortho)
    return w, cam, loc


def test_fix_on_a_distinctive_frame(setup) -> None:  # noqa: ANN001
    w, cam, loc = setup
    i = 515  # a zebra crossing and a stop line in view
    xy, yaw = w.path_xy[i], float(w.path_yaw[i])
    img = render_camera(w, cam, *xy, yaw, np.deg2rad(12.0), 0.0)
    prior = xy + np.array([1.5, -2.0])
    r = loc.localize(7, 3.5, img, prior, np.eye(2) * 9.0, yaw + np.deg2rad(4.0), np.deg2rad(8.0), debug=True)
    assert r.status == "ok", r.registration.detail
    assert r.fix.frame == 7 and r.fix.t == 3.5
    assert np.linalg.norm(r.fix.xy - xy) < 0.3
    assert abs(np.rad2deg(r.fix.quality.yaw_rad - yaw)) < 1.0
    assert set(r.timings_ms) >= {"ipm", "aerial", "match", "register", "total"}
    assert {"bev", "overlay"} <= set(r.debug)


def test_roll_gate_and_no_aerial(setup) -> None:  # noqa: ANN001
    w, cam, loc = setup
    xy, yaw = w.path_xy[300], float(w.path_yaw[300])
    img = render_camera(w, cam, *xy, yaw, np.deg2rad(12.0), 0.0)

    class Att:  # the calibration's verdict
        pitch_rad, roll_rad, status = np.deg2rad(12.0), np.deg2rad(6.0), "roll-gate"

    r = loc.localize(1, 0.0, img, xy, np.eye(2) * 9.0, yaw, 0.1, attitude=Att())
    assert r.status == "roll-gate" and r.fix is None
    from fusion.core.camera import CameraMount

    tilted = CameraMount(cam.intrinsics, cam.height_m, 12.0, 12.0)  # a fixed mount beyond max_abs_roll_deg
    r = FrameLocalizer(loc.cfg, tilted, w.ortho).localize(1, 0.0, img, xy, np.eye(2) * 9.0, yaw, 0.1)
    assert r.status == "roll-gate"
    r = loc.localize(1, 0.0, img, xy + [1000.0, 0.0], np.eye(2) * 9.0, yaw, 0.1)
    assert r.status == "no-aerial" and r.fix is None


def test_pitch_uncertainty_widens_the_fix_along_the_heading(setup) -> None:  # noqa: ANN001
    w, cam, loc = setup
    i = 515
    xy, yaw = w.path_xy[i], float(w.path_yaw[i])
    img = render_camera(w, cam, *xy, yaw, np.deg2rad(12.0), 0.0)

    class Att:
        pitch_rad, roll_rad, status, sigma_pitch_rad = np.deg2rad(12.0), 0.0, "ok", np.deg2rad(0.5)

    prior, heading = xy + np.array([1.5, -2.0]), yaw + np.deg2rad(4.0)
    sharp = loc.localize(1, 0.0, img, prior, np.eye(2) * 9.0, heading, np.deg2rad(8.0))
    wide = loc.localize(1, 0.0, img, prior, np.eye(2) * 9.0, heading, np.deg2rad(8.0), attitude=Att())
    assert sharp.status == wide.status == "ok"
    f = np.array([np.cos(yaw), np.sin(yaw)])
    lat = np.array([-f[1], f[0]])
    d_along = f @ (wide.fix.cov - sharp.fix.cov) @ f
    assert d_along > 0.5  # m^2: ~(E[d^2] / h * 0.5 deg)^2 with d up to 30 m, h = 1.6 m
    assert abs(lat @ (wide.fix.cov - sharp.fix.cov) @ lat) < 0.01 * d_along  # along the fix's own heading


def test_a_far_from_prior_registration_keeps_its_fix_as_a_candidate(setup) -> None:  # noqa: ANN001
    """A fix the prior gate refuses is not emitted, but the result carries it (``candidate``) for a
    causal caller that checks refused fixes against each other: the same position as without the gate."""
    w, cam, loc = setup
    i = 515
    xy, yaw = w.path_xy[i], float(w.path_yaw[i])
    img = render_camera(w, cam, *xy, yaw, np.deg2rad(12.0), 0.0)
    prior = xy + np.array([1.5, -2.0])
    args = (7, 3.5, img, prior, np.eye(2) * 9.0, yaw + np.deg2rad(4.0), np.deg2rad(8.0))
    ok = loc.localize(*args)
    gated = FrameLocalizer(load_config(overrides={"matcher": {"name": "dense"},
                                                  "registration": {"max_prior_sigma": 0.1}}), cam, w.ortho)
    r = gated.localize(*args)
    assert ok.status == "ok" and ok.candidate is None
    assert r.status == "far-from-prior" and r.fix is None
    assert np.allclose(r.candidate.xy, ok.fix.xy, atol=1e-9) and np.allclose(r.candidate.cov, ok.fix.cov, atol=1e-12)


@pytest.mark.parametrize("pitch_deg", [0.5, 6.0, 12.0])
def test_the_localizers_bev_ends_where_a_row_covers_its_footprint_of_cells(pitch_deg) -> None:
    # one image row at distance d covers (d^2 + h^2) / (f_y h) m of ground, whatever the pitch: at the range
    # supported_range_m gives, the ground of one row is max_footprint cells long
    from frontend.localize import supported_range_m
    from fusion.core.camera import Intrinsics, pixel_from_ground

    intr = Intrinsics(960, 540, 480.0, 480.0, 479.5, 269.5)
    h, gsd, k = 1.65, 0.1, 5.0
    d = supported_range_m(intr.fy, h, gsd, k)
    v = pixel_from_ground(intr, h, np.deg2rad(pitch_deg), 0.0, np.array([[d - 0.05, 0.0], [d + 0.05, 0.0]]))[:, 1]
    cells_per_row = (0.1 / gsd) / abs(v[0] - v[1])
    assert abs(cells_per_row - k) < 0.02 * k


def _ground_shift(pts: np.ndarray, h: float, pitch: float, roll: float, dp: float, dr: float) -> np.ndarray:
    """Where ground points (N, 2: forward, left) land when seen at (pitch, roll) and projected back to
    the ground at (pitch + dp, roll + dr): their displacement (N, 2) m."""
    b = np.column_stack([pts, np.full(len(pts), -h)])
    c = b @ R_body_from_cam(pitch, roll)  # camera-frame rays, (R.T @ b) per row
    b2 = c @ R_body_from_cam(pitch + dp, roll + dr).T
    b2 = b2 * (-h / b2[:, 2:3])
    return b2[:, :2] - pts


@pytest.mark.parametrize("h", [1.2, 1.65, 2.0])
def test_the_attitude_term_is_the_mean_ground_shift_of_a_pitch_and_a_roll_error(h: float) -> None:
    """The fix's attitude covariance predicts how far the BEV's content moves (on average) for a pitch
    error along the heading and a roll error across it, to within 5 %, for the BEV's own valid pixels.
    (The roll is taken on a level camera: a pitched camera's roll also yaws the BEV about the camera
    point, which the registration's rotation takes and which does not move the camera point.)"""
    gsd, u0, v0 = 0.1, 60.0, 260.0
    valid = np.zeros((200, 121), dtype=bool)
    valid[10:200, 0:121] = True  # 6-25 m ahead, 6 m either side
    bev = Bev(np.zeros(valid.shape, np.uint8), valid, gsd, (u0, v0))
    vv, uu = np.nonzero(valid)
    pts = bev.ground_from_px(np.column_stack([uu, vv])[::7].astype(float))
    s = np.deg2rad(0.2)
    cov = attitude_cov(bev, h, 0.0, s, s)  # heading along world x: along = x, across = y
    along = abs(float(np.mean(_ground_shift(pts, h, 0.03, 0.0, s, 0.0)[:, 0])))
    across = abs(float(np.mean(_ground_shift(pts, h, 0.0, 0.0, 0.0, s)[:, 1])))
    assert along == pytest.approx(np.sqrt(cov[0, 0]), rel=0.05)
    assert across == pytest.approx(np.sqrt(cov[1, 1]), rel=0.05)
    assert abs(cov[0, 1]) < 1e-12
    rot = attitude_cov(bev, h, np.pi / 2, s, s)  # heading along world y: the two axes swap
    assert rot[1, 1] == pytest.approx(cov[0, 0]) and rot[0, 0] == pytest.approx(cov[1, 1])
