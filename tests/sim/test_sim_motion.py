"""The vehicle's motion and the camera's attitude: roll beyond the report's 4 deg gate in some
frames, a drifting pitch, turns, stops, speed changes, the frame clock; positions on the road."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from fusion.sim import plan_sequence
from fusion.sim.shapes import seg_dist


@functools.cache
def _plan(preset: str, seed: int):
    return plan_sequence(preset, seed)


def test_set_like_roll_has_frames_beyond_4_deg() -> None:
    shares = []
    for seed in range(4):
        roll = np.rad2deg(_plan("set-like", seed).truth.roll_rad)
        shares.append(float(np.mean(np.abs(roll) > 4.0)))
        assert np.abs(roll).max() < 15.0
    assert all(s > 0.0 for s in shares), shares
    assert 0.03 < float(np.mean(shares)) < 0.4, shares  # some frames, not most


def test_helmet_pitch_drifts_in_range() -> None:
    for seed in range(4):
        tr = _plan("set-like", seed).truth
        pitch = np.rad2deg(tr.pitch_rad)
        assert 8.0 - 1e-9 <= pitch.min() and pitch.max() <= 15.0 + 1e-9
        # slow drift: a range of degrees over the sequence, yet small frame-to-frame steps
        assert np.ptp(pitch) > 1.5
        assert np.median(np.abs(np.diff(pitch))) < 0.5 * np.ptp(pitch) / 3


def test_car_attitude_is_steady() -> None:
    tr = _plan("dense", 0).truth
    assert np.abs(np.rad2deg(tr.roll_rad)).max() < 1.5
    assert np.ptp(np.rad2deg(tr.pitch_rad)) < 3.0
    np.testing.assert_allclose(tr.height_m, 1.65, atol=0.06)


@pytest.mark.parametrize("preset", ["demo", "set-like", "dense", "lidar"])
def test_trajectory_turns_and_changes_speed(preset: str) -> None:
    for seed in range(3):
        p = _plan(preset, seed)
        yaw = np.unwrap(p.truth.yaw)
        assert np.ptp(yaw) > np.deg2rad(60), f"{preset} seed {seed}: no turn"
        v = p.motion.speed
        assert v.std() > 0.3 and v.max() < 15.0


def test_some_set_like_drives_stop() -> None:
    stopped = [float((_plan("set-like", s).motion.speed < 0.05).sum() * 0.02) for s in range(4)]
    assert sum(x > 1.5 for x in stopped) >= 2, stopped


def test_frame_clock_and_dropped_frames() -> None:
    gaps = 0
    for seed in range(4):
        tr = _plan("set-like", seed).truth
        assert 50 <= len(tr) <= 220 and np.all(np.diff(tr.t) > 0)
        dt = np.diff(tr.t) / np.diff(tr.frame)
        np.testing.assert_allclose(dt, 1 / 1.6, atol=0.005)
        gaps += int((np.diff(tr.frame) > 1).sum())
    assert gaps > 0  # dropped frames leave gaps in the ids


def test_camera_stays_on_the_asphalt() -> None:
    for preset in ("demo", "set-like"):
        p = _plan(preset, 1)
        w = p.world
        xy = w.to_local(p.truth.x, p.truth.y)
        inside = np.zeros(len(xy), bool)
        for road in w.roads:
            d = seg_dist(xy, road.path.xy[:-1], road.path.xy[1:]).min(1)
            inside |= d < road.width_m / 2 - 0.2
        assert inside.all(), f"{preset}: {np.count_nonzero(~inside)} frames off the road"
