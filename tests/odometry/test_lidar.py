"""KISS-ICP odometry: real scans against independent references, and the body-frame conversion."""

from __future__ import annotations

import numpy as np
import pytest

from frontend.odometry.common import OdometryFrame, T_from_planar
from frontend.odometry.lidar import KissIcpOdometry
from fusion.core.config import OdometryConfig
from fusion.io.pcd import read_pcd
from fusion.io.sequence import read_kitti_bin


def _rot_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))


def test_velodyne_pair_recovers_reference(shared_data):
    d = shared_data / "velodyne_pair_with_reference"
    target = read_pcd(d / "251370668.pcd").xyz()
    source = read_pcd(d / "251371071.pcd").xyz()
    T_ref = np.loadtxt(d / "relative.txt")  # T_target_source
    odo = KissIcpOdometry(OdometryConfig(max_range_m=100.0, min_range_m=0.0))
    assert odo.push(OdometryFrame(0, 0.0, scan=target)) is None
    res = odo.push(OdometryFrame(1, 0.1, scan=source))
    assert res is not None and res.ok
    T = odo.poses[1]  # pose of the source scan in the target's frame = T_target_source
    assert np.linalg.norm(T[:3, 3] - T_ref[:3, 3]) < 0.05
    assert _rot_deg(T[:3, :3].T @ T_ref[:3, :3]) < 1.0
    # the planar delta (identity extrinsic) is the same motion
    assert res.delta.dx == pytest.approx(T_ref[0, 3], abs=0.05)
    assert res.delta.dy == pytest.approx(T_ref[1, 3], abs=0.05)
    assert res.delta.dyaw == pytest.approx(np.arctan2(T_ref[1, 0], T_ref[0, 0]), abs=np.deg2rad(1.0))


def test_kitti_five_scans_match_kiss_icp_reference(shared_data):
    d = shared_data / "kitti_velodyne_5frames"
    ref = np.loadtxt(d / "kiss_icp_1.3.0_reference_poses_kitti.txt").reshape(-1, 3, 4)
    # KISS-ICP's own default configuration, as the reference was computed (no ground removal)
    cfg = OdometryConfig(max_range_m=100.0, min_range_m=0.0, voxel_size_m=1.0, lidar_ground_clearance_m=None)
    odo = KissIcpOdometry(cfg, None, ground_height_m=1.73)
    results = []
    for k, f in enumerate(sorted(d.glob("*.bin"))):
        r = odo.push(OdometryFrame(k, 0.1 * k, scan=read_kitti_bin(f)))
        if r is not None:
            results.append(r)
    assert len(odo.poses) == 5 and all(r.ok for r in results)
    for P, R in zip(odo.poses, ref, strict=True):
        assert np.abs(P[:3, :3] - R[:, :3]).max() < 1e-6
        assert np.abs(P[:3, 3] - R[:, 3]).max() < 1e-4  # metres
    # the chained planar deltas reproduce the last pose in the plane
    T = np.eye(3)
    for r in results:
        T = T @ T_from_planar(r.delta.dx, r.delta.dy, r.delta.dyaw)
    assert np.hypot(*(T[:2, 2] - ref[-1][:2, 3])) < 0.01


def _scene(rng: np.random.Generator) -> np.ndarray:
    """A static world: ground plane z=0 plus 40 box-like walls, (M, 3) metres."""
    g = rng.uniform([-40, -40], [80, 40], size=(40000, 2))
    pts = [np.column_stack([g, rng.normal(0, 0.01, len(g))])]
    for _ in range(40):
        cx, cy = rng.uniform([-30, -35], [75, 35])
        if abs(cy) < 4:
            cy += 8 * np.sign(cy + 1e-9)
        w, h = rng.uniform(1, 6), rng.uniform(1.5, 5)
        a = rng.uniform(0, np.pi)
        s = rng.uniform(-w / 2, w / 2, 800)
        z = rng.uniform(0, h, 800)
        pts.append(np.column_stack([cx + s * np.cos(a), cy + s * np.sin(a), z]))
    return np.concatenate(pts)


def test_extrinsic_turns_lidar_motion_into_body_motion():
    rng = np.random.default_rng(3)
    world = _scene(rng)
    # LiDAR 1.2 m behind and 1.7 m above the body origin, yawed by 30 deg (a deliberately odd mount)
    a = np.deg2rad(30.0)
    T_bl = np.eye(4)
    T_bl[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T_bl[:3, 3] = [-1.2, 0.3, 1.7]
    odo = KissIcpOdometry(OdometryConfig(max_range_m=60.0, min_range_m=1.0, voxel_size_m=0.5), T_bl)
    # body trajectory: 1.5 m/frame on an arc of 2 deg/frame
    T_wb = np.eye(4)
    T_wb[2, 3] = 0.0
    step = T_from_planar(1.5, 0.0, np.deg2rad(2.0))
    S = np.eye(4)
    S[:2, :2], S[:2, 3] = step[:2, :2], step[:2, 2]
    results = []
    for k in range(8):
        T_wl = T_wb @ T_bl
        local = (world - T_wl[:3, 3]) @ T_wl[:3, :3]
        keep = rng.random(len(local)) < 0.7
        scan = local[keep] + rng.normal(0, 0.01, (int(keep.sum()), 3))
        r = odo.push(OdometryFrame(k, 0.1 * k, scan=scan))
        if r is not None:
            results.append(r)
        T_wb = T_wb @ S
    assert all(r.ok for r in results)
    for r in results[1:]:  # the first pair starts from a zero-velocity guess; it converges too
        assert r.delta.dx == pytest.approx(1.5, abs=0.05)
        assert r.delta.dy == pytest.approx(0.0, abs=0.05)
        assert np.rad2deg(r.delta.dyaw) == pytest.approx(2.0, abs=0.2)


def test_missing_scan_is_a_status_not_a_crash():
    odo = KissIcpOdometry(OdometryConfig())
    assert odo.push(OdometryFrame(0, 0.0, scan=None)) is None
    rng = np.random.default_rng(0)
    odo.push(OdometryFrame(1, 0.1, scan=_scene(rng)[:20000] - [0, 0, 1.7]))
    r = odo.push(OdometryFrame(2, 0.2, scan=None))
    assert r is not None and not r.ok and r.status == "no-scan" and (r.frame_i, r.frame_j) == (1, 2)


def _pcd_header(n: int, data: str) -> str:
    return ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\n"
            f"TYPE F F F F\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")


def test_pcd_ascii_and_binary_agree(tmp_path):
    rng = np.random.default_rng(1)
    pts = rng.normal(0, 10, (50, 4)).astype(np.float32)
    (tmp_path / "b.pcd").write_bytes(_pcd_header(50, "binary").encode() + pts.tobytes())
    rows = "\n".join(" ".join(repr(float(v)) for v in p) for p in pts)
    (tmp_path / "a.pcd").write_text(_pcd_header(50, "ascii") + rows + "\n")
    a, b = read_pcd(tmp_path / "a.pcd"), read_pcd(tmp_path / "b.pcd")
    assert np.array_equal(a.xyz(), pts[:, :3].astype(np.float64))
    assert np.array_equal(b.xyz(), a.xyz())
    assert np.array_equal(b.fields["intensity"], pts[:, 3])


def test_pcd_truncated_and_compressed_are_refused(tmp_path):
    from fusion.core.errors import InputError

    (tmp_path / "t.pcd").write_bytes(_pcd_header(50, "binary").encode() + b"\0" * 100)
    with pytest.raises(InputError, match="t.pcd.*800"):
        read_pcd(tmp_path / "t.pcd")
    (tmp_path / "c.pcd").write_bytes(_pcd_header(1, "binary_compressed").encode() + b"\0" * 16)
    with pytest.raises(InputError, match="binary_compressed"):
        read_pcd(tmp_path / "c.pcd")


def test_auto_picks_kiss_icp_with_the_sequence_extrinsic():
    from types import SimpleNamespace

    from frontend.odometry import make_odometry

    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 1.2]
    odo = make_odometry(OdometryConfig(source="auto"), None, lidar=SimpleNamespace(T_body_from_lidar=T),
                        has_lidar=True)
    assert isinstance(odo, KissIcpOdometry) and np.array_equal(odo.T_bl, T)


def test_ground_removal_stops_sensor_fixed_rings_from_holding_the_motion_back():
    """On flat ground the rings of a spinning LiDAR move with the sensor: ICP sticks to them."""
    rng = np.random.default_rng(8)
    walls = _scene(rng)
    walls = walls[walls[:, 2] > 0.5]
    el = np.deg2rad(np.linspace(-25, -2, 16))
    az = np.linspace(-np.pi, np.pi, 900, endpoint=False)
    A, E = np.meshgrid(az, el)
    r = 1.7 / np.tan(-E)
    keep_r = r < 50
    rings = np.column_stack([(r * np.cos(A))[keep_r], (r * np.sin(A))[keep_r], np.full(keep_r.sum(), -1.7)])
    errs = {}
    for clearance in (None, 0.3):
        odo = KissIcpOdometry(OdometryConfig(max_range_m=60.0, lidar_ground_clearance_m=clearance), None,
                              ground_height_m=1.7)
        e = []
        for k in range(10):
            local = walls - [0.8 * k, 0.0, 1.7]
            scan = np.concatenate([local, rings]) + rng.normal(0, 0.01, (len(local) + len(rings), 3))
            res = odo.push(OdometryFrame(k, 0.1 * k, scan=scan))
            if res is not None:
                e.append(res.delta.dx - 0.8)
        errs[clearance] = np.abs(e)
    assert errs[0.3].max() < 0.03
    assert errs[None].mean() > 2 * errs[0.3].mean()
