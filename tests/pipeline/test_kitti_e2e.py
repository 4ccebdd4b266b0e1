"""The KITTI path end to end: a simulated drive written in the KITTI raw layout, imported with
``import-kitti`` (its truth must come back exactly), then localised and fused with the drive's consumer GPS."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.core.errors import InputError
from fusion.io.kitti import convert_kitti_raw
from fusion.io.sequence import load_sequence
from fusion.pipeline import localize_sequence, smooth_sequence
from fusion.sim import load_truth, simulate
from fusion.sim.kitti_raw import write_kitti_raw

pytestmark = pytest.mark.slow


def _round_trip(sim: Path, imported: Path) -> None:
    a, b = load_sequence(sim), load_sequence(imported)
    ta, tb = load_truth(sim), load_truth(imported)
    np.testing.assert_array_equal(b.frames.t, a.frames.t)  # nanosecond stamps, parsed exactly
    assert np.abs(tb.x - ta.x).max() < 1e-6 and np.abs(tb.y - ta.y).max() < 1e-6  # m
    assert np.abs(np.rad2deg(tb.pitch_rad - ta.pitch_rad)).max() < 1e-9
    assert np.abs(np.rad2deg(tb.roll_rad - ta.roll_rad)).max() < 1e-9
    assert np.allclose(tb.yaw, ta.yaw, atol=1e-12)
    ia, ib = a.camera.intrinsics, b.camera.intrinsics
    assert (ib.width, ib.height) == (ia.width, ia.height)
    assert np.allclose([ib.fx, ib.fy, ib.cx, ib.cy], [ia.fx, ia.fy, ia.cx, ia.cy], rtol=0, atol=1e-9)
    assert b.camera.height_m == pytest.approx(a.camera.height_m, abs=1e-9)
    for k in (0, len(a) - 1):
        assert np.array_equal(b.read_image(k), a.read_image(k))


def test_a_simulated_kitti_drive_imports_exactly_and_is_localised(tmp_path: Path) -> None:
    sim = tmp_path / "sim"
    simulate(sim, "kitti-like-sharp", 21, n_frames=40)
    drive = write_kitti_raw(sim, tmp_path / "raw")
    assert (drive.parent / "calib_cam_to_cam.txt").exists() and len(list((drive / "oxts" / "data").iterdir())) == 40
    assert sorted(p.name for p in drive.parent.iterdir() if p.name.startswith(".")) == []  # no partial left
    with pytest.raises(InputError, match="already exists"):
        write_kitti_raw(sim, tmp_path / "raw")
    assert write_kitti_raw(sim, tmp_path / "raw", drive=2).name.endswith("_drive_0002_sync")  # same day, same rig
    (drive.parent / "calib_velo_to_cam.txt").write_text("R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n")
    with pytest.raises(InputError, match="calib_velo_to_cam.txt.*another calibration"):
        write_kitti_raw(sim, tmp_path / "raw", drive=3)
    assert not (drive.parent / drive.name.replace("_0001_", "_0003_")).exists()
    write_kitti_raw(sim, tmp_path / "raw2")
    drive = next((tmp_path / "raw2").glob("*/*_drive_0001_sync"))
    seq = convert_kitti_raw(drive, tmp_path / "seq", aerial=sim / "aerial.tif", seed=2)
    _round_trip(sim, seq)
    run = smooth_sequence(seq, tmp_path / "run", progress=False)
    tr = load_truth(seq)
    est = {e.frame: e for e in run.estimates}
    assert list(est) == list(tr.frame)  # every frame localised
    err = np.hypot([est[f].x for f in tr.frame] - tr.x, [est[f].y for f in tr.frame] - tr.y)
    s = load_sequence(seq)
    gps_err = np.hypot(np.interp(tr.t, s.gps.t, s.gps.x) - tr.x, np.interp(tr.t, s.gps.t, s.gps.y) - tr.y)
    assert np.median(err) < 0.5 and np.median(err) < 0.25 * np.median(gps_err)


def test_a_drive_with_scans_gets_lidar_odometry(tmp_path: Path) -> None:
    sim = tmp_path / "sim"
    simulate(sim, "lidar", 3, n_frames=24, width=320, height=180)
    drive = write_kitti_raw(sim, tmp_path / "raw")
    seq = convert_kitti_raw(drive, tmp_path / "seq", aerial=sim / "aerial.tif", seed=2)
    a, b = load_sequence(sim), load_sequence(seq)
    assert np.allclose(b.meta.lidar.T_body_from_lidar, a.meta.lidar.T_body_from_lidar, atol=1e-9)
    assert np.array_equal(b.read_lidar(7), a.read_lidar(7))
    run = localize_sequence(seq, tmp_path / "run", overrides={"odometry": {"source": "kiss-icp"}}, progress=False)
    tr = load_truth(seq)
    k = {int(f): n for n, f in enumerate(tr.frame)}
    steps = [(d, np.hypot(tr.x[k[d.frame_j]] - tr.x[k[d.frame_i]], tr.y[k[d.frame_j]] - tr.y[k[d.frame_i]]))
             for d in run.odometry]
    assert len(steps) >= 20 and all(d.source == "kiss-icp" for d, _ in steps)
    assert np.median([abs(np.hypot(d.dx, d.dy) - L) for d, L in steps]) < 0.05  # m per 10-Hz step
