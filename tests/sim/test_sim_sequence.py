"""What simulate() writes loads with load_sequence unchanged and equals what the simulator meant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.core.errors import ConfigError, InputError
from fusion.io.csvtable import read_csv
from fusion.io.sequence import load_sequence
from fusion.sim import PRESETS, load_gps_truth, load_truth, plan_sequence, simulate

SMALL = dict(n_frames=8, width=320, height=180, aerial_gsd_m=0.1, distortion=(-0.03, 0.005, 0.0005, -0.0003, 0.0))


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("sim") / "seq"
    return simulate(out, "demo", seed=7, **SMALL)


def test_folder_loads_and_frames_match(sim) -> None:
    seq = load_sequence(sim.path)
    tr = sim.truth
    assert len(seq) == sim.n_frames == len(tr) == 8
    np.testing.assert_array_equal(seq.frames.frame, tr.frame)
    np.testing.assert_array_equal(seq.frames.t, tr.t)  # repr-exact float64 round trip at epoch ~1.7e9 s
    assert tr.t[0] > 1.7e9
    for i in range(len(seq)):
        img = seq.read_image(i)
        assert img.shape == (180, 320, 3)
        assert img.std() > 5.0  # a picture, not a blank


def test_camera_written_as_meant(sim) -> None:
    seq = load_sequence(sim.path)
    intr = seq.camera.intrinsics
    meant = plan_sequence("demo", 7, **SMALL).intrinsics
    for name in ("width", "height", "fx", "fy", "cx", "cy"):
        assert getattr(intr, name) == pytest.approx(getattr(meant, name), abs=1e-12), name
    np.testing.assert_allclose(intr.distortion, SMALL["distortion"], atol=1e-15)
    assert seq.camera.height_m == 2.0
    assert seq.camera.pitch_deg is None and seq.camera.roll_deg is None  # to be estimated
    assert seq.meta.crs == "EPSG:32632" and seq.working.name == "EPSG:32632"


def test_gps_lat_lon_round_trip(sim) -> None:
    seq = load_sequence(sim.path)
    g = sim.gps_truth
    meant_x = g.x + g.error.total[:, 0]
    meant_y = g.y + g.error.total[:, 1]
    np.testing.assert_array_equal(seq.gps.t, g.t)
    assert np.max(np.abs(seq.gps.x - meant_x)) < 1e-6
    assert np.max(np.abs(seq.gps.y - meant_y)) < 1e-6
    assert seq.gps.sigma_h_m is not None and np.all(seq.gps.sigma_h_m > 0)
    # gps_truth.csv: the true position at each fix time, the same numbers
    t, x, y = load_gps_truth(sim.path)
    np.testing.assert_array_equal(t, g.t)
    np.testing.assert_array_equal(x, g.x)
    # its own 1 Hz clock, not in phase with the frames
    np.testing.assert_allclose(np.diff(seq.gps.t), 1.0, atol=1e-6)
    phase = (seq.gps.t[0] - seq.frames.t[0]) % 1.0
    assert 0.05 < phase < 0.95


def test_reference_and_truth(sim) -> None:
    seq = load_sequence(sim.path)
    tr = load_truth(sim.path)
    for name in ("frame", "t", "x", "y", "yaw", "height_m"):
        np.testing.assert_array_equal(getattr(tr, name), getattr(sim.truth, name), err_msg=name)
    np.testing.assert_allclose(tr.pitch_rad, sim.truth.pitch_rad, atol=1e-15)
    assert seq.reference is not None
    np.testing.assert_array_equal(seq.reference.t, tr.t)
    np.testing.assert_array_equal(seq.reference.x, tr.x)
    np.testing.assert_array_equal(seq.reference.y, tr.y)
    # real UTM magnitudes near Munich: float precision matters downstream
    assert 6.0e5 < tr.x.min() and 5.3e6 < tr.y.min() < 5.4e6
    header = read_csv(sim.path / "truth.csv").header
    assert header == ["frame", "t", "x", "y", "yaw", "pitch_deg", "roll_deg", "height_m"]


def test_aerial_covers_the_drive(sim) -> None:
    seq = load_sequence(sim.path)
    ortho = seq.read_aerial()
    assert ortho.georef.crs == "EPSG:32632" and ortho.georef.is_north_up
    assert ortho.georef.gsd_m == pytest.approx(0.1, abs=1e-12)
    assert ortho.georef.contains(np.stack([sim.truth.x, sim.truth.y], 1), margin_px=200).all()


def test_seed_changes_world_and_is_deterministic() -> None:
    a = plan_sequence("demo", 1, n_frames=5)
    b = plan_sequence("demo", 1, n_frames=5)
    c = plan_sequence("demo", 2, n_frames=5)
    np.testing.assert_array_equal(a.truth.x, b.truth.x)
    np.testing.assert_array_equal(a.gps.x, b.gps.x)
    assert a.world.origin_xy != c.world.origin_xy
    assert not np.allclose(a.gps_truth.error.total[:5], c.gps_truth.error.total[:5])


def test_unknown_override_and_preset_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="heigth"):
        plan_sequence("demo", 0, heigth=3)
    with pytest.raises(ConfigError, match="available: demo"):
        plan_sequence("no-such-preset", 0)
    with pytest.raises(InputError, match="truth.csv"):
        load_truth(tmp_path)


def test_failed_run_leaves_no_folder(tmp_path: Path) -> None:
    out = tmp_path / "seq"

    def boom(done: int, total: int) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        simulate(out, "demo", 0, progress=boom, n_frames=4, width=160, height=90, aerial_gsd_m=0.2)
    assert not out.exists()
    assert not any(tmp_path.iterdir())


def test_presets_exist() -> None:
    assert {"demo", "set-like", "dense", "long", "lidar"} <= set(PRESETS)
    assert PRESETS["set-like"].frame_rate_hz == 1.6 and PRESETS["dense"].frame_rate_hz == 10.0
    assert PRESETS["lidar"].lidar and PRESETS["set-like"].n_frames == (50, 220)
