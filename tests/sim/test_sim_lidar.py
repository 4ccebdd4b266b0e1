"""LiDAR scans of the 'lidar' preset: KITTI .bin in lidar/, named in frames.csv, declared in
sequence.yaml; ground points at z = -height, object points on the world's surfaces."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.io.sequence import load_sequence
from fusion.sim import simulate
from fusion.sim.world import Box


@pytest.fixture(scope="module")
def lidar_seq(tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("simlidar") / "seq"
    res = simulate(out, "lidar", seed=2, n_frames=3, width=160, height=90, aerial_gsd_m=0.2)
    return res, load_sequence(out)


def _box_distance(b: Box, p: np.ndarray) -> np.ndarray:
    """Distance (m) from world-local points (N, 3) to the surface of box ``b``."""
    c, s = np.cos(b.yaw), np.sin(b.yaw)
    x, y = p[:, 0] - b.cx, p[:, 1] - b.cy
    q = np.abs(np.stack([c * x + s * y, -s * x + c * y, p[:, 2] - (b.z0 + b.z1) / 2], 1))
    h = np.array([b.length / 2, b.width / 2, (b.z1 - b.z0) / 2])
    d = q - h
    outside = np.linalg.norm(np.maximum(d, 0), axis=1)
    inside = np.minimum(d.max(1), 0)
    return np.abs(outside + inside)


def test_scans_declared_and_readable(lidar_seq) -> None:
    res, seq = lidar_seq
    assert seq.meta.lidar is not None and seq.meta.lidar.format == "kitti-bin"
    np.testing.assert_array_equal(seq.meta.lidar.T_body_from_lidar, np.eye(4))
    assert seq.frames.lidar == [f"lidar/{int(f):06d}.bin" for f in res.truth.frame]
    for i in range(len(seq)):
        pts = seq.read_lidar(i)
        assert pts is not None and pts.dtype == np.float32 and pts.shape[1] == 4
        assert 15_000 < len(pts) < 60_000  # a 32-beam scan: a few tens of thousands of points
        assert np.all((pts[:, 3] >= 0) & (pts[:, 3] <= 1))
        r = np.linalg.norm(pts[:, :3], axis=1)
        assert r.min() >= 0.9 and r.max() <= 100.2


def test_ground_points_at_minus_height(lidar_seq) -> None:
    res, seq = lidar_seq
    for i in range(len(seq)):
        pts = seq.read_lidar(i)
        h = res.truth.height_m[i]
        z = pts[:, 2].astype(np.float64)
        ground = np.abs(z + h) < 0.15
        assert ground.mean() > 0.3
        # range noise of 2 cm along rays that slope down: the ground is flat at -h within noise
        assert abs(float(np.median(z[ground] + h))) < 0.005
        assert float(np.std(z[ground] + h)) < 0.03


def test_object_points_on_world_surfaces(lidar_seq) -> None:
    res, seq = lidar_seq
    w = res.world
    boxes = list(w.buildings) + list(w.cars) + [
        Box(t.cx, t.cy, 0.0, 2 * t.trunk_r, 2 * t.trunk_r, 0.0, t.crown_z - t.crown_r * 0.5, "trunk", (0, 0, 0))
        for t in w.trees]
    for i in range(len(seq)):
        pts = seq.read_lidar(i)[:, :3].astype(np.float64)
        h = res.truth.height_m[i]
        yaw = res.truth.yaw[i]
        o = w.to_local(np.array([res.truth.x[i]]), np.array([res.truth.y[i]]))[0]
        c, s = np.cos(yaw), np.sin(yaw)
        pw = np.stack([o[0] + c * pts[:, 0] - s * pts[:, 1], o[1] + s * pts[:, 0] + c * pts[:, 1], pts[:, 2] + h], 1)
        above = pw[pw[:, 2] > 0.3]
        assert len(above) > 1000
        d = np.full(len(above), np.inf)
        for b in boxes:
            if np.hypot(b.cx - o[0], b.cy - o[1]) < 130:
                d = np.minimum(d, _box_distance(b, above))
        for t in w.trees:
            d = np.minimum(d, np.abs(np.linalg.norm(above - [t.cx, t.cy, t.crown_z], axis=1) - t.crown_r))
        # every raised point lies on a facade, car, trunk or crown, within the range noise
        assert np.quantile(d, 0.99) < 0.08, np.quantile(d, [0.5, 0.99, 1.0])
