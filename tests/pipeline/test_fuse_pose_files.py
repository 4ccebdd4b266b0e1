"""``skyfix fuse`` with another system's pose file as odometry, given without any frame flag: a KITTI file
(camera frame, as the KITTI benchmark and ORB-SLAM write it) and TUM files in either frame are read in
the frame their motion shows, and the fused track beats the GPS it was given."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from fusion.cli import main
from fusion.io.csvtable import read_csv
from fusion.io.sequence import load_sequence
from fusion.io.trajectory import Trajectory, quat_from_rotmat, write_tum
from fusion.sim import faults, load_truth

#: body (x forward, y left, z up) -> camera (x right, y down, z forward)
R_CB = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def _drifting(truth, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The true drive as another odometry would see it: 1 % scale error, a heading random walk of
    0.1 deg per frame and 3 cm of noise per step."""
    dx, dy = np.diff(truth.x), np.diff(truth.y)
    dyaw = np.diff(np.unwrap(truth.yaw)) + rng.normal(0, math.radians(0.1), len(dx))
    yaw = truth.yaw[0] + np.concatenate([[0.0], np.cumsum(dyaw)])
    # each true step in the frame of the true heading, replayed on the drifting heading
    c, s = np.cos(truth.yaw[:-1]), np.sin(truth.yaw[:-1])
    fwd, left = c * dx + s * dy, -s * dx + c * dy
    fwd = 1.01 * fwd + rng.normal(0, 0.03, len(fwd))
    left = left + rng.normal(0, 0.03, len(fwd))
    x = truth.x[0] + np.concatenate([[0.0], np.cumsum(np.cos(yaw[:-1]) * fwd - np.sin(yaw[:-1]) * left)])
    y = truth.y[0] + np.concatenate([[0.0], np.cumsum(np.sin(yaw[:-1]) * fwd + np.cos(yaw[:-1]) * left)])
    return x, y, yaw


def _tum(path: Path, t: np.ndarray, x: np.ndarray, y: np.ndarray, yaw: np.ndarray, frame: str) -> Path:
    """A TUM file of the drive: body poses in a local ENU world, or camera poses in the first camera's frame."""
    x0, y0 = x - x[0], y - y[0]
    R = np.zeros((len(t), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = np.cos(yaw), -np.sin(yaw), np.sin(yaw), np.cos(yaw), 1
    p = np.column_stack([x0, y0, np.zeros(len(t))])
    if frame == "camera":  # world = the first camera frame; pose = R_cb (R0^T R) R_cb^T
        p = (R_CB @ R[0].T @ p.T).T
        R = R_CB @ R[0].T @ R @ R_CB.T
    write_tum(path, Trajectory(t, p, quat_from_rotmat(R)))
    return path


@pytest.mark.parametrize("kind", ["kitti", "tum-camera", "tum-body"])
def test_fuse_reads_pose_files_in_their_own_frame(longer_seq: Path, tmp_path: Path, kind: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    truth = load_truth(longer_seq)
    seq = load_sequence(longer_seq)
    x, y, yaw = _drifting(truth, np.random.default_rng(5))
    if kind == "kitti":
        poses = faults.kitti_camera_poses(truth.t, x, y, yaw, tmp_path / "poses.txt")
    else:
        poses = _tum(tmp_path / "poses.tum", truth.t, x, y, yaw, kind.split("-")[1])
    out = tmp_path / "run"
    rc = main(["fuse", "--frames", str(longer_seq / "frames.csv"), "--gps", str(longer_seq / "gps.csv"),
               "--odometry", str(poses), "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0
    want = "body" if kind == "tum-body" else "camera"
    assert f"{want}-frame poses" in printed  # the decision is in the run's notes
    tab = read_csv(out / "trajectory.csv")
    err = np.hypot(tab.floats("x") - truth.x, tab.floats("y") - truth.y)
    gps_err = np.hypot(np.interp(truth.t, seq.gps.t, seq.gps.x) - truth.x,
                       np.interp(truth.t, seq.gps.t, seq.gps.y) - truth.y)
    assert err.mean() < gps_err.mean(), (err.mean(), gps_err.mean())
    # the track has the odometry's shape: its steps are the true steps to centimetres (read in the wrong
    # frame, the odometry is screened out and the steps are the GPS's, off by decimetres to metres)
    step_err = np.hypot(np.diff(tab.floats("x")) - np.diff(truth.x), np.diff(tab.floats("y")) - np.diff(truth.y))
    assert np.percentile(step_err, 90) < 0.2, np.percentile(step_err, 90)  # 0.10 m; in the wrong frame 0.32-2.1 m


def test_fuse_refuses_a_pose_file_whose_motion_says_nothing(longer_seq: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    """A TUM file that does not move (a stationary robot's log) cannot tell its frame: one line naming the
    file and the flag, exit 1; with --frame given it runs."""
    t = load_truth(longer_seq).t
    rng = np.random.default_rng(1)
    p = rng.normal(0, 0.01, (len(t), 3))
    q = quat_from_rotmat(np.tile(np.eye(3), (len(t), 1, 1)))
    write_tum(tmp_path / "still.tum", Trajectory(t, p, q))
    args = ["fuse", "--frames", str(longer_seq / "frames.csv"), "--gps", str(longer_seq / "gps.csv"),
            "--odometry", str(tmp_path / "still.tum"), "--out", str(tmp_path / "run")]
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "still.tum" in err[0] and "--frame" in err[0]
    assert main(args + ["--frame", "body"]) == 0
