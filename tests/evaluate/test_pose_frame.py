"""fusion.core.pose_frame: body- vs camera-frame poses told from their motion."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fusion.core.camera import R_BODY_FROM_CAM_LEVEL, R_body_from_cam
from fusion.core.errors import InputError
from fusion.core.pose_frame import detect_frame, detect_frame_poses
from fusion.evaluate import evaluate_files
from fusion.io.trajectory import Trajectory, quat_from_rotmat, read_kitti, read_tum, write_kitti, write_tum

DATA = Path(__file__).resolve().parents[1] / "data" / "evo"


def _traj(T: np.ndarray, t: np.ndarray | None = None, source: str = "") -> Trajectory:
    t = np.arange(len(T), dtype=float) if t is None else t
    return Trajectory(t, T[:, :3, 3], quat_from_rotmat(T[:, :3, :3]), source=source)


def _to_camera(T_body: np.ndarray, R_bc: np.ndarray = R_BODY_FROM_CAM_LEVEL) -> np.ndarray:
    """Body poses -> camera poses (mount rotation R_bc) in the first camera's frame, as KITTI writes them."""
    T_bc = np.eye(4)
    T_bc[:3, :3] = R_bc
    C = T_body @ T_bc
    return np.linalg.inv(C[0]) @ C


def test_the_same_drive_in_both_conventions() -> None:
    body = read_tum(DATA / "ref.tum")
    cam = read_kitti(DATA / "gt_kitti.txt")
    b = detect_frame(body, fmt="tum")
    c = detect_frame(cam, fmt="kitti")
    assert (b.frame, b.confident, b.ground_plane) == ("body", True, "xy")
    assert (c.frame, c.confident, c.ground_plane, c.by) == ("camera", True, "xz", "motion")
    assert b.votes == {"forward": "body", "turn": "body", "normal": "body"}
    assert c.votes == {"forward": "camera", "turn": "camera", "normal": "camera"}
    assert (b.forward_axis, b.turn_axis, b.normal_axis) == ("+x", "z", "z")
    assert (c.forward_axis, c.turn_axis, c.normal_axis) == ("+z", "y", "y")
    assert c.forward_share is not None and c.forward_share[2] > 0.99
    assert str(DATA / "gt_kitti.txt") in c.note() and "ground plane xz" in c.note()


def test_the_format_does_not_override_clear_motion(tmp_path: Path) -> None:
    """A body-frame drive in a KITTI file is body (the motion clearly says so); camera poses in TUM are camera."""
    body = read_tum(DATA / "ref.tum")
    write_kitti(tmp_path / "body.txt", body)
    d = detect_frame(read_kitti(tmp_path / "body.txt"), fmt="kitti")
    assert (d.frame, d.confident, d.by) == ("body", True, "motion")
    cam = read_kitti(DATA / "gt_kitti.txt")
    write_tum(tmp_path / "cam.tum", Trajectory(1.7e9 + 0.1 * cam.t, cam.xyz, cam.quat_wxyz))
    assert detect_frame(read_tum(tmp_path / "cam.tum"), fmt="tum").frame == "camera"


def test_a_pitched_and_rolled_camera_is_still_camera() -> None:
    """ORB-SLAM with a camera looking 8 deg down and rolled 2 deg: the votes still hold."""
    cam = read_kitti(DATA / "gt_kitti.txt")
    M = np.eye(4)
    M[:3, :3] = R_BODY_FROM_CAM_LEVEL
    T_body = M @ cam.poses_se3() @ M.T
    T = _to_camera(T_body, R_body_from_cam(np.deg2rad(8.0), np.deg2rad(2.0)))
    d = detect_frame_poses(T, fmt="tum")
    assert (d.frame, d.confident) == ("camera", True)
    assert all(v == "camera" for v in d.votes.values())


@pytest.mark.parametrize("frame", ["body", "camera"])
def test_a_straight_line_is_decided_by_its_forward_axis(frame: str) -> None:
    n = 80
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = 1.5 * np.arange(n)
    if frame == "camera":
        T = _to_camera(T)
    d = detect_frame_poses(T, fmt="tum")
    assert (d.frame, d.confident) == (frame, True)
    # no turns and no plane in a line: only the forward axis speaks
    assert d.turn_axis is None and d.normal_axis is None
    assert d.votes == {"forward": frame, "turn": None, "normal": None}


def _random_walk(seed: int, n: int = 200) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = np.cumsum(rng.normal(0, 1.0, (n, 3)), axis=0)
    return T


@pytest.mark.parametrize("seed", range(8))
def test_a_random_walk_is_ambiguous(seed: int) -> None:
    d = detect_frame_poses(_random_walk(seed), fmt="tum", path="walk.tum")
    assert not d.confident
    assert d.votes == {"forward": None, "turn": None, "normal": None}
    with pytest.raises(InputError, match=r"walk\.tum: cannot tell body-frame poses .* camera-frame"):
        d.require_confident()
    # a KITTI file falls back to its convention, and says so
    k = detect_frame_poses(_random_walk(seed), fmt="kitti")
    assert (k.frame, k.by) == ("camera", "default") and "by convention" in k.reason


def test_evaluate_refuses_an_ambiguous_reference_for_2d_errors(tmp_path: Path) -> None:
    T = _random_walk(1)
    tr = _traj(T, 1.7e9 + 0.1 * np.arange(len(T)))
    write_tum(tmp_path / "walk.tum", tr)
    with pytest.raises(InputError, match=r"walk\.tum: cannot tell .*--frame body or --frame camera, or --dims 3"):
        evaluate_files(tmp_path / "walk.tum", tmp_path / "walk.tum")
    assert evaluate_files(tmp_path / "walk.tum", tmp_path / "walk.tum", dims=3).ate.rmse == 0.0
    assert evaluate_files(tmp_path / "walk.tum", tmp_path / "walk.tum", frame="camera").ate.plane == "xz"


def test_enu_formats_and_planar_positions_are_body() -> None:
    assert detect_frame_poses(np.tile(np.eye(4), (3, 1, 1)), fmt="reference").frame == "body"
    # positions only, flat in x-y (a track without headings): the ground normal alone decides
    rng = np.random.default_rng(4)
    xy = np.cumsum(rng.normal(0, 1, (100, 2)), axis=0)
    d = detect_frame(Trajectory(np.arange(100.0), xy), fmt="tum")
    assert (d.frame, d.confident, d.normal_axis, d.forward_axis) == ("body", True, "z", None)


def test_an_estimate_in_the_other_convention_is_noted() -> None:
    """ORB-SLAM camera poses against body-frame ground truth: the note says only an aligned ATE compares them."""
    res = evaluate_files(DATA / "est_kitti.txt", DATA / "ref.tum", align="se3")
    assert res.frame is not None and res.frame.frame == "body" and res.ate.plane == "xy"
    assert any("estimate's poses look camera-frame" in n for n in res.notes), res.notes
    same = evaluate_files(DATA / "est.tum", DATA / "ref.tum", align="se3")
    assert not any("estimate's poses look" in n for n in same.notes)
