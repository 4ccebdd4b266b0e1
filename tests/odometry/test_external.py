"""External trajectories (TUM, KITTI) turned into deltas at the frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from frontend.odometry import make_odometry
from frontend.odometry.common import OdometryFrame
from frontend.odometry.external import ExternalOdometry, deltas_from_file
from fusion.core.camera import CameraMount, Intrinsics, R_body_from_cam
from fusion.core.config import OdometryConfig
from fusion.core.errors import InputError

V, W = 10.0, 0.2  # m/s, rad/s: a circle of radius 50 m


def _pose_b(t: float) -> np.ndarray:
    """Body pose in the world at time t (4x4), with a little pitch/roll wobble."""
    yaw = W * t
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [yaw, 0.02 * np.sin(t), 0.01 * np.cos(2 * t)]).as_matrix()
    T[:3, 3] = [V / W * np.sin(yaw), V / W * (1 - np.cos(yaw)), 0.1 * np.sin(t)]
    return T


def _true_delta(t0: float, t1: float) -> tuple[float, float, float]:
    a, b = W * t0, W * t1
    p0 = np.array([V / W * np.sin(a), V / W * (1 - np.cos(a))])
    p1 = np.array([V / W * np.sin(b), V / W * (1 - np.cos(b))])
    c, s = np.cos(a), np.sin(a)
    d = p1 - p0
    return c * d[0] + s * d[1], -s * d[0] + c * d[1], b - a


def _write_tum(path, times, poses):
    with open(path, "w") as f:
        f.write("# t x y z qx qy qz qw\n")
        for t, T in zip(times, poses, strict=True):
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            f.write(" ".join(repr(float(v)) for v in (t, *T[:3, 3], *q)) + "\n")


def test_tum_interpolated_at_frame_times(tmp_path):
    tt = 1.7e9 + np.arange(0.0, 10.0, 0.05)  # Unix-epoch times, 20 Hz
    _write_tum(tmp_path / "traj.tum", tt, [_pose_b(t - tt[0]) for t in tt])
    cfg = OdometryConfig(source="external", external_path=tmp_path / "traj.tum")
    odo = make_odometry(cfg, CameraMount(Intrinsics.from_hfov(64, 48, 90.0), 1.5))
    assert isinstance(odo, ExternalOdometry) and odo.poses.format == "tum"
    ft = tt[0] + 0.013 + np.arange(0, 9.5, 1 / 7.0)  # 7 Hz, off the file's grid
    res = [odo.push(OdometryFrame(k, float(t), index=k)) for k, t in enumerate(ft)]
    assert res[0] is None
    for k, r in enumerate(res[1:], start=1):
        assert r.ok
        tx, ty, tyaw = _true_delta(ft[k - 1] - tt[0], ft[k] - tt[0])
        assert r.delta.dx == pytest.approx(tx, abs=2e-3) and r.delta.dy == pytest.approx(ty, abs=2e-3)
        assert r.delta.dyaw == pytest.approx(tyaw, abs=1e-4)
    # frames outside the file's span get a reason
    r = odo.push(OdometryFrame(99, float(tt[-1] + 5.0)))
    assert not r.ok and r.status == "no-pose"


def test_kitti_camera_poses_by_index(tmp_path):
    """ORB-SLAM style: OpenCV camera poses in the first camera's frame, one line per frame row."""
    pitch, roll = np.deg2rad(6.0), np.deg2rad(-1.0)
    T_bc = np.eye(4)
    T_bc[:3, :3] = R_body_from_cam(pitch, roll)
    ft = np.arange(0.0, 5.0, 0.1)
    T_c0 = np.linalg.inv(_pose_b(0.0) @ T_bc)
    rows = [(T_c0 @ _pose_b(t) @ T_bc)[:3, :4].ravel() for t in ft]
    np.savetxt(tmp_path / "poses.txt", np.array(rows))
    cam = CameraMount(Intrinsics.from_hfov(64, 48, 90.0), 1.5, np.rad2deg(pitch), np.rad2deg(roll))
    cfg = OdometryConfig(source="external", external_path=tmp_path / "poses.txt", external_frame="camera")
    deltas = deltas_from_file(tmp_path / "poses.txt", np.arange(len(ft)), ft, cfg, cam)
    assert len(deltas) == len(ft) - 1
    for k, d in enumerate(deltas, start=1):
        tx, ty, tyaw = _true_delta(ft[k - 1], ft[k])
        # the body poses wobble in pitch/roll, so the planar reduction is exact only to ~1e-3 m
        assert d.dx == pytest.approx(tx, abs=3e-3) and d.dy == pytest.approx(ty, abs=3e-3)
        assert d.dyaw == pytest.approx(tyaw, abs=1e-3)
    # without the camera-frame conversion the motion comes out along the optical axis (z), not x
    wrong = deltas_from_file(tmp_path / "poses.txt", np.arange(len(ft)), ft,
                             OdometryConfig(external_frame="body", external_frame_strict=True), cam)
    assert abs(wrong[5].dx) < 0.5 * abs(deltas[5].dx)
    # declared body-frame, the motion says camera-frame: read as camera, and the note says so
    notes: list[str] = []
    fixed = deltas_from_file(tmp_path / "poses.txt", np.arange(len(ft)), ft, OdometryConfig(external_frame="body"),
                             cam, notes=notes)
    assert [(d.dx, d.dy, d.dyaw) for d in fixed] == [(d.dx, d.dy, d.dyaw) for d in deltas]
    assert len(notes) == 1 and "given as body-frame" in notes[0] and "read as camera-frame" in notes[0]
    # the default (auto) tells the camera frame from the motion and says so
    notes = []
    auto = deltas_from_file(tmp_path / "poses.txt", np.arange(len(ft)), ft, OdometryConfig(), cam, notes=notes)
    assert [(d.dx, d.dy, d.dyaw) for d in auto] == [(d.dx, d.dy, d.dyaw) for d in deltas]
    assert len(notes) == 1 and "camera-frame" in notes[0] and "poses.txt" in notes[0]
    # a frame row beyond the file has no pose
    odo = ExternalOdometry(cfg, cam)
    odo.push(OdometryFrame(0, 0.0, index=len(ft) - 1))
    assert odo.push(OdometryFrame(1, 0.1, index=len(ft))).status == "no-pose"


def test_bad_files_name_the_line(tmp_path):
    p = tmp_path / "bad.txt"
    p.write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n")
    with pytest.raises(InputError, match=r"bad.txt:2: 7 numbers"):
        ExternalOdometry(OdometryConfig(), path=p)
    p.write_text("0 0 0 0 0 0 0 1\n0 1 0 0 0 0 0 1\n")
    with pytest.raises(InputError, match=r"bad.txt:2: .*increasing"):
        ExternalOdometry(OdometryConfig(), path=p)
    p.write_text("1 2 3\n")
    with pytest.raises(InputError, match="expected 8 .* or 12"):
        ExternalOdometry(OdometryConfig(), path=p)


def test_kitti_pose_file_read_in_the_wrong_frame_is_caught(tmp_path) -> None:
    """A KITTI pose file (camera frame) read as body frame (strictly: otherwise the motion's frame is
    used) gives planar motion near zero: the back end's integrity screen leaves that odometry out, names
    it, and the track stays GPS quality."""
    from backend import BatchSmoother
    from backend.synthetic import make_sequence
    from fusion.core.config import BackendConfig
    from fusion.sim import faults

    seq = make_sequence(np.random.default_rng(3), n_frames=150, gps_white_sigma_m=0.5, fix_fraction=0.0,
                        gps_burst_prob=0.0)
    path = faults.kitti_camera_poses(seq.frame_t, seq.truth_xy[:, 0], seq.truth_xy[:, 1], seq.truth_yaw,
                                     tmp_path / "poses.txt")
    right = deltas_from_file(path, seq.frame_ids, seq.frame_t, OdometryConfig(external_frame="camera"))
    wrong = deltas_from_file(path, seq.frame_ids, seq.frame_t,
                             OdometryConfig(external_frame="body", external_frame_strict=True))
    steps_right = np.median([np.hypot(d.dx, d.dy) for d in right])
    assert steps_right > 3.0 and np.median([np.hypot(d.dx, d.dy) for d in wrong]) < 0.1 * steps_right

    def solve(odo, integrity=True):
        s = BatchSmoother(BackendConfig(integrity=integrity))
        s.build(seq.frame_ids, seq.frame_t, seq.gps, [], odo)
        est = s.optimize()
        return np.median(seq.errors_m(np.array([[e.x, e.y] for e in est]))), s.integrity(est, seq.gps, [], odo)

    gps_only, _ = solve([])
    got, report = solve(wrong)
    assert got <= 1.1 * gps_only
    assert solve(wrong, integrity=False)[0] > 1.5 * gps_only  # what the screen prevents
    assert any(f.source == "odometry" and f.last_frame - f.first_frame > 100 for f in report.findings)
