"""The unkind camera: optical blur that grows with depth (the near field kept sharp), per-seed draws of
the camera's imperfections on a stream of their own, and a sequence.yaml height off the truth."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from fusion.io.sequence import load_sequence
from fusion.sim import PRESETS, Effects, FrameRenderer, World, load_truth, simulate
from fusion.sim.presets import unkind
from fusion.sim.render import _optical_blur
from fusion.sim.run import CameraDraws


def test_blur_sigma_follows_depth_with_its_cap() -> None:
    fx = Effects(lens_blur_px=0.5, far_blur_px_per_m=0.1, far_blur_from_m=8.0, far_blur_max_px=2.5)
    s = fx.blur_sigma_px(np.array([2.0, 8.0, 18.0, 100.0, np.inf]))
    assert s == pytest.approx([0.5, 0.5, 1.5, 3.0, 3.0], abs=1e-6)


@pytest.mark.parametrize("sigma", [1.0, 2.5])
def test_optical_blur_of_one_sigma_is_that_gaussian(sigma: float) -> None:
    rng = np.random.default_rng(3)
    img = (rng.random((60, 80, 3)) * 255).astype(np.float32)
    got = _optical_blur(img, np.full((60, 80), sigma, np.float32))
    want = cv2.GaussianBlur(img, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    assert np.abs(got - want).max() < 1e-3


def test_optical_blur_between_levels_blends_the_two_nearest() -> None:
    rng = np.random.default_rng(4)
    img = (rng.random((40, 50, 3)) * 255).astype(np.float32)
    sig = np.full((40, 50), 1.0, np.float32)
    sig[:, 25:] = 1.125  # a quarter of the way from level 1.0 to 1.5
    sig[:, 45:] = 1.5
    got = _optical_blur(img, sig)
    b1 = cv2.GaussianBlur(img, (0, 0), 1.0, borderType=cv2.BORDER_REFLECT)
    b15 = cv2.GaussianBlur(img, (0, 0), 1.5, borderType=cv2.BORDER_REFLECT)
    assert np.abs(got[:, :25] - b1[:, :25]).max() < 1e-3
    assert np.abs(got[:, 25:45] - (0.75 * b1 + 0.25 * b15)[:, 25:45]).max() < 1e-3
    assert np.abs(got[:, 45:] - b15[:, 45:]).max() < 1e-3


def _hf_energy(gray: np.ndarray) -> float:
    return float(np.mean(cv2.Laplacian(gray.astype(np.float32), cv2.CV_32F) ** 2))


def test_far_field_loses_detail_and_the_near_field_keeps_it() -> None:
    """A level car camera: rows just below the horizon see the ground 20-60 m away, the bottom rows
    2-4 m away. Depth blur from 8 m on leaves the bottom rows as they were and takes most of the
    detail out of the far band."""
    world = World.generate(PRESETS["car-open"], np.random.default_rng(5))
    from fusion.core.camera import Intrinsics

    intr = Intrinsics.from_hfov(480, 270, 90.0)
    xy = world.to_map(world.drive.at(40.0)[0][None])[0]
    yaw = float(world.drive.heading(40.0)[0])
    r = FrameRenderer(world, intr, cars=[])
    sharp = r.render(float(xy[0]), float(xy[1]), yaw, np.deg2rad(6.0), 0.0, 1.65, Effects.none())
    soft = r.render(float(xy[0]), float(xy[1]), yaw, np.deg2rad(6.0), 0.0, 1.65,
                    Effects(1.0, 0.0, 0.0, 0.0, 0.0, far_blur_px_per_m=0.1, far_blur_from_m=8.0, far_blur_max_px=3.0))
    g0, g1 = (cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in (sharp, soft))
    near = slice(235, 270)  # depth below 4 m at 6 deg down: sigma 0, the same pixels
    assert np.abs(g0[near].astype(int) - g1[near].astype(int)).max() <= 1
    far = slice(113, 127)  # 25-100 m ahead
    assert _hf_energy(g1[far]) < 0.5 * _hf_energy(g0[far])


def test_a_preset_without_imperfections_draws_its_fixed_values() -> None:
    cam = CameraDraws.draw(PRESETS["set-like-sharp"], 7)
    assert cam == CameraDraws(0.0, 0.0, 2.5, 92, 0.0)
    cam_u = CameraDraws.draw(PRESETS["set-like"], 7)
    # the regimes' defaults are the unkind camera on the sharp world
    for name in ("set-like", "car-urban", "car-suburban", "kitti-like"):
        want = unkind(PRESETS[f"{name}-sharp"], name)
        assert PRESETS[name] == replace(want, about=PRESETS[name].about)
    assert 0.5 <= cam_u.lens_blur_px <= 1.0 and 0.04 <= cam_u.far_blur_px_per_m <= 0.12
    assert 75 <= cam_u.frame_jpeg <= 90 and abs(cam_u.height_error) <= 0.1
    heights = [CameraDraws.draw(PRESETS["set-like"], s).height_error for s in range(40)]
    assert min(heights) < -0.05 and max(heights) > 0.05  # both ways, per seed


def test_unkind_sequence_states_a_wrong_height_and_keeps_the_true_one(tmp_path) -> None:
    pr = PRESETS["set-like"]
    seed = next(s for s in range(50) if abs(CameraDraws.draw(pr, s).height_error) > 0.05)
    simulate(tmp_path / "seq", "set-like", seed, n_frames=3)
    seq = load_sequence(tmp_path / "seq")
    tr = load_truth(tmp_path / "seq")
    assert np.allclose(tr.height_m, 2.0, atol=0.3)  # the helmet's truth is about 2 m
    stated = seq.meta.camera.height_m
    assert stated == pytest.approx(2.0 * (1.0 + CameraDraws.draw(pr, seed).height_error), abs=1e-9)
    assert abs(stated / 2.0 - 1.0) > 0.05
