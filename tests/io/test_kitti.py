"""KITTI raw loader: the real calibration/OXTS sample, and a small generated drive round-tripped."""

from __future__ import annotations

import datetime as dt
import shutil

import cv2
import numpy as np
import pytest

from fusion.core.errors import InputError
from fusion.core.geodesy import WorkingFrame
from fusion.io.csvtable import read_csv
from fusion.io.kitti import (
    GpsNoise,
    camera_track,
    convert_kitti_raw,
    mount_angles,
    parse_kitti_time,
    read_calibration,
    read_oxts,
    read_timestamps,
    simulate_gps,
)
from fusion.io.sequence import load_sequence

DRIVE = "kitti_raw_calib_oxts_sample/2011_09_26_drive_0001_sync"


def test_timestamps_parse_exactly():
    t = parse_kitti_time("2011-09-26 13:02:25.961661696")
    whole = dt.datetime(2011, 9, 26, 13, 2, 25, tzinfo=dt.timezone.utc).timestamp()
    assert t == whole + 0.961661696
    assert parse_kitti_time("2011-09-26 13:02:26.064785152") - t == pytest.approx(0.103123456, abs=1e-6)
    with pytest.raises(InputError, match="YYYY-MM-DD"):
        parse_kitti_time("26.09.2011 13:02:25")


def test_sample_timestamps_and_oxts(shared_data):
    d = shared_data / DRIVE
    t_img = read_timestamps(d / "image_02" / "timestamps.txt")
    assert len(t_img) == 108 and np.all(np.diff(t_img) > 0.09) and np.all(np.diff(t_img) < 0.12)  # ~10 Hz
    assert t_img.dtype == np.float64
    o = read_oxts(d)
    assert len(o) == 1
    assert o["lat"][0] == 49.015003823272 and o["lon"][0] == 8.4342971002335
    assert o["yaw"][0] == pytest.approx(-2.6087, abs=1e-4)
    assert o["vf"][0] == pytest.approx(13.17, abs=0.01)
    assert o.t[0] == parse_kitti_time("2011-09-26 13:02:25.964389445")


def test_sample_calibration(shared_data):
    c = read_calibration(shared_data / DRIVE)  # the calib files sit one folder above the drive
    K = c.intrinsics
    assert (K.width, K.height) == (1242, 375)
    assert (K.fx, K.cx, K.cy) == (7.215377e02, 6.095593e02, 1.728540e02)
    assert c.camera_height_m() == pytest.approx(1.65, abs=0.02)
    # camera 2 is ~1.08 m ahead of the IMU and the LiDAR ~8 cm above the camera (KITTI setup figure)
    assert c.cam_in_imu_m[0] == pytest.approx(1.08, abs=0.02)
    assert c.T_body_from_velo[2, 3] == pytest.approx(0.08, abs=0.02)
    # projecting a LiDAR point through the extrinsic reproduces KITTI's own P_rect_02 R_rect_00 T_velo chain
    p_velo = np.array([12.0, 1.5, -0.7, 1.0])
    p_body = c.T_body_from_velo @ p_velo
    p_cam = np.linalg.inv(c.T_imu_from_cam) @ np.linalg.inv(c.T_body_from_imu) @ p_body
    uv = K.project(p_cam[None, :3])[0]
    from fusion.io.kitti import read_calib_file

    cc = read_calib_file(c.folder / "calib_cam_to_cam.txt")
    vc = read_calib_file(c.folder / "calib_velo_to_cam.txt")
    Tv = np.eye(4)
    Tv[:3, :3], Tv[:3, 3] = vc["R"].reshape(3, 3), vc["T"]
    Rr = np.eye(4)
    Rr[:3, :3] = cc["R_rect_00"].reshape(3, 3)
    h = cc["P_rect_02"].reshape(3, 4) @ Rr @ Tv @ p_velo
    assert np.allclose(uv, h[:2] / h[2], atol=1e-6)
    # the mount is close to level: |pitch|, |roll| < 2 deg
    pitch, roll = mount_angles(c.R_body_from_cam)
    assert abs(np.rad2deg(pitch)) < 2 and abs(np.rad2deg(roll)) < 2


def test_mount_angles_invert_the_camera_model():
    from fusion.core.camera import R_body_from_cam

    for p, r in ((0.1, -0.05), (-0.2, 0.3), (0.0, 0.0)):
        assert np.allclose(mount_angles(R_body_from_cam(p, r)), (p, r), atol=1e-12)


def test_gps_noise_is_seeded_and_of_the_stated_size():
    t = np.arange(0, 1800.0, 0.1)
    x, y = 10.0 * t, np.zeros_like(t)
    a = simulate_gps(t, x, y, GpsNoise(), seed=4)
    b = simulate_gps(t, x, y, GpsNoise(), seed=4)
    c = simulate_gps(t, x, y, GpsNoise(), seed=5)
    assert all(np.array_equal(u, v) for u, v in zip(a, b, strict=True))
    assert not np.array_equal(a[1], c[1])
    tg, xg, yg, _ = a
    assert np.allclose(np.diff(tg), 1.0)
    err = np.hypot(xg - 10 * tg, yg)
    rms = np.sqrt(np.mean(err**2))
    assert 2.0 < rms < 12.0  # bias 3 m/axis + white 1 m + bursts 8 m: about 4.5-6 m
    quiet = simulate_gps(t, x, y, GpsNoise(bias_sigma_m=1e-6, white_sigma_m=0.5, burst_rate_per_min=0), seed=1)
    assert np.std(quiet[1] - 10 * quiet[0]) == pytest.approx(0.5, rel=0.15)


def _write_drive(root, calib_src, n=6, seed=0, size=(1242, 375)):
    """A KITTI-format drive: n frames at 10 Hz driving 1 m/frame north-east, with images (of ``size``) and
    scans."""
    rng = np.random.default_rng(seed)
    for f in ("calib_cam_to_cam.txt", "calib_imu_to_velo.txt", "calib_velo_to_cam.txt"):
        shutil.copyfile(calib_src / f, root / f)
    d = root / "2011_09_26_drive_0099_sync"
    for sub in ("oxts/data", "image_02/data", "velodyne_points/data"):
        (d / sub).mkdir(parents=True)
    wf = WorkingFrame(32632)
    x0, y0 = wf.to_xy(8.4342971002335, 49.015003823272)
    yaw = np.deg2rad(45.0)
    t0 = dt.datetime(2011, 9, 26, 13, 2, 25, 500000)
    stamps = [(t0 + dt.timedelta(seconds=0.1 * k)).strftime("%Y-%m-%d %H:%M:%S.%f") + "123" for k in range(n)]
    truth = []
    for k in range(n):
        x, y = x0 + k * np.cos(yaw), y0 + k * np.sin(yaw)
        lon, lat = wf.to_lonlat(x, y)
        rec = [float(lat), float(lon), 116.0, 0.01, -0.02, yaw] + [0.0] * 17 + [0.05, 0.02, 4, 11, 6, 6, 6]
        (d / "oxts" / "data" / f"{k:010d}.txt").write_text(" ".join(repr(float(v)) for v in rec))
        img = rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8)
        cv2.imwrite(str(d / "image_02" / "data" / f"{k:010d}.png"), img)
        rng.normal(0, 10, (100, 4)).astype(np.float32).tofile(d / "velodyne_points" / "data" / f"{k:010d}.bin")
        truth.append((x, y))
    for sub in ("oxts", "image_02", "velodyne_points"):
        (d / sub / "timestamps.txt").write_text("\n".join(stamps) + "\n")
    return d, np.array(truth)


def test_generated_drive_round_trips_through_load_sequence(shared_data, tmp_path):
    drive, imu_xy = _write_drive(tmp_path, shared_data / "kitti_raw_calib_oxts_sample")
    aerial = tmp_path / "ortho.png"
    cv2.imwrite(str(aerial), np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "ortho.json").write_text('{"crs": "EPSG:32632", "transform": [0, 1, 0, 0, 0, -1]}')
    out = convert_kitti_raw(drive, tmp_path / "seq", aerial=aerial, seed=3)
    seq = load_sequence(out)
    calib = read_calibration(drive)
    assert len(seq) == 6 and list(seq.frames.frame) == list(range(6))
    assert seq.working.name == "EPSG:32632"
    assert seq.frames.t[0] == parse_kitti_time("2011-09-26 13:02:25.500000123")
    assert np.allclose(np.diff(seq.frames.t), 0.1, atol=1e-6)
    # camera, extrinsic, images and scans
    assert seq.camera.intrinsics == calib.intrinsics
    assert seq.camera.height_m == pytest.approx(calib.camera_height_m())
    assert np.allclose(seq.meta.lidar.T_body_from_lidar, calib.T_body_from_velo, atol=1e-12)
    img = seq.read_image(2)
    assert img.shape == (375, 1242, 3)
    assert np.array_equal(img, cv2.imread(str(drive / "image_02" / "data" / "0000000002.png")))
    assert np.array_equal(seq.read_lidar(3), np.fromfile(drive / "velodyne_points/data/0000000003.bin",
                                                          np.float32).reshape(-1, 4))
    assert seq.aerial_path is not None and seq.aerial_path.name == "aerial.png"
    # the reference is the camera centre: IMU position + the lever arm rotated by the attitude
    o = read_oxts(drive)
    cam = camera_track(o, calib, seq.working)
    assert np.allclose(seq.reference.x, cam["x"], atol=1e-6) and np.allclose(seq.reference.y, cam["y"], atol=1e-6)
    lever = np.hypot(seq.reference.x - imu_xy[:, 0], seq.reference.y - imu_xy[:, 1])
    assert np.allclose(lever, np.hypot(*calib.cam_in_imu_m[:2]), atol=0.02)
    # heading 45 deg: the camera 1.08 m ahead and 0.25 m right of the IMU lies north-east of it
    fwd = (seq.reference.x - imu_xy[:, 0]) * np.cos(np.pi / 4) + (seq.reference.y - imu_xy[:, 1]) * np.sin(np.pi / 4)
    assert np.allclose(fwd, calib.cam_in_imu_m[0], atol=0.03)
    # the GPS track: 1 Hz, noisy but near the reference
    assert len(seq.gps) == 1 and seq.gps.sigma_h_m is not None
    truth = read_csv(out / "truth.csv")
    assert np.allclose(truth.floats("x"), cam["x"], atol=1e-6)
    assert np.allclose(truth.floats("yaw"), np.deg2rad(45.0), atol=1e-9)
    # the same seed writes the same folder; a second conversion replaces the first whole with --force
    with pytest.raises(InputError, match="previous skyfix output.*--force"):
        convert_kitti_raw(drive, tmp_path / "seq", seed=3)
    again = convert_kitti_raw(drive, tmp_path / "seq", seed=3, force=True)
    assert (again / "gps.csv").read_text() == (out / "gps.csv").read_text()
    assert not (again / "aerial.png").exists()


def test_resized_images_scale_the_camera_matrix(shared_data, tmp_path):
    """Images resized from S_rect_02's 1242x375 to 640x192 (a common network input): fx, cx scale by
    640/1242 and fy, cy by 192/375, pixel centres kept; a drive of mixed sizes is refused, naming the file."""
    drive, _ = _write_drive(tmp_path, shared_data / "kitti_raw_calib_oxts_sample", n=3, size=(640, 192))
    K = read_calibration(drive).intrinsics
    got = load_sequence(convert_kitti_raw(drive, tmp_path / "seq")).camera.intrinsics
    sx, sy = 640 / K.width, 192 / K.height
    assert (got.width, got.height) == (640, 192)
    assert got.fx == pytest.approx(K.fx * sx, rel=1e-12) and got.fy == pytest.approx(K.fy * sy, rel=1e-12)
    assert got.cx == pytest.approx((K.cx + 0.5) * sx - 0.5, rel=1e-12)
    assert got.cy == pytest.approx((K.cy + 0.5) * sy - 0.5, rel=1e-12)
    odd = drive / "image_02" / "data" / "0000000001.png"
    cv2.imwrite(str(odd), np.zeros((375, 1242, 3), np.uint8))
    with pytest.raises(InputError, match="0000000001.png.*1242x375 px.*640x192"):
        convert_kitti_raw(drive, tmp_path / "seq2")


def test_broken_drive_names_the_file(shared_data, tmp_path):
    drive, _ = _write_drive(tmp_path, shared_data / "kitti_raw_calib_oxts_sample", n=3)
    (drive / "oxts" / "data" / "0000000001.txt").write_text("49.0 8.4 116.0")
    with pytest.raises(InputError, match="0000000001.txt.*3 values"):
        convert_kitti_raw(drive, tmp_path / "seq")
    assert not (tmp_path / "seq").exists()
    (tmp_path / "calib_velo_to_cam.txt").unlink()
    with pytest.raises(InputError, match="calib_velo_to_cam"):
        read_calibration(drive)


def test_the_one_record_sample_is_refused_with_a_reason(shared_data, tmp_path):
    with pytest.raises(InputError, match="1 OXTS record.*at least 2"):
        convert_kitti_raw(shared_data / DRIVE, tmp_path / "seq")
    assert not (tmp_path / "seq").exists()
