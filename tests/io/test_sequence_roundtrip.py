"""Write a sequence with the writer, load it back, compare: exact for numbers that the format keeps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.geodesy import WorkingFrame
from fusion.core.raster import Orthophoto, RasterGeoref
from fusion.io.run import FrameStatus, read_fixes_csv, read_odometry_csv, write_fixes_csv, write_odometry_csv
from fusion.io.sequence import (
    Frames,
    GpsTrack,
    LidarMeta,
    Reference,
    SequenceMeta,
    load_sequence,
    write_sequence,
)


@pytest.mark.parametrize("aerial_format", ["tif", "png"])
def test_write_load_round_trip(tmp_path: Path, aerial_format: str) -> None:
    rng = np.random.default_rng(0)
    intr = Intrinsics(64, 48, 40.5, 41.25, 31.7, 23.1, (-0.1, 0.01, 0.001, 0.0, 0.0))
    T = np.eye(4)
    T[:3, 3] = [0.3, 0.0, 0.8]
    meta = SequenceMeta("rt", CameraMount(intr, 2.0, 11.5, None), "EPSG:32632", LidarMeta(T_body_from_lidar=T))
    t = 1.7e9 + np.cumsum(rng.uniform(0.5, 0.7, 5))
    frames = Frames(np.array([0, 1, 3, 4, 9]), t, [f"images/{i:06d}.png" for i in (0, 1, 3, 4, 9)],
                    [f"lidar/{i:06d}.bin" for i in (0, 1, 3, 4, 9)])
    lat = 48.15 + rng.normal(0, 1e-4, 4)
    lon = 11.45 + rng.normal(0, 1e-4, 4)
    gps = GpsTrack(1.7e9 + np.arange(4.0), lat, lon, None, rng.uniform(2, 6, 4))
    ref = Reference(t, 682000 + rng.uniform(0, 10, 5), 5336000 + rng.uniform(0, 10, 5))
    img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    aer = Orthophoto(rng.integers(0, 255, (30, 40, 3), dtype=np.uint8),
                     RasterGeoref.north_up(681990.0, 5336020.0, 0.5, 40, 30, "EPSG:32632"),
                     np.ones((30, 40), bool))
    pts = rng.normal(0, 5, (100, 4)).astype(np.float32)
    root = tmp_path / "seq"
    write_sequence(root, meta, frames, gps, images={p: img for p in frames.image}, aerial=aer,
                   aerial_format=aerial_format, reference=ref, lidar={p: pts for p in frames.lidar or []})
    seq = load_sequence(root)
    assert seq.meta.camera == meta.camera
    np.testing.assert_array_equal(seq.meta.lidar.T_body_from_lidar, T)
    np.testing.assert_array_equal(seq.frames.frame, frames.frame)
    np.testing.assert_array_equal(seq.frames.t, frames.t)  # exact: repr floats
    np.testing.assert_array_equal(seq.gps.lat_deg, lat)
    np.testing.assert_array_equal(seq.gps.sigma_h_m, gps.sigma_h_m)
    np.testing.assert_array_equal(seq.reference.x, ref.x)
    w = WorkingFrame("EPSG:32632")
    x, y = w.to_xy(lon, lat)
    np.testing.assert_allclose(seq.gps.x, x, atol=1e-9)
    np.testing.assert_array_equal(seq.read_image(2), img)  # PNG is lossless
    np.testing.assert_array_equal(seq.read_lidar(4), pts)
    o = seq.read_aerial()
    assert o.georef.transform == aer.georef.transform
    np.testing.assert_array_equal(o.image, aer.image)


def test_failed_write_leaves_previous_folder(tmp_path: Path) -> None:
    root = tmp_path / "seq"
    meta = SequenceMeta("x", CameraMount(Intrinsics.from_hfov(8, 8, 90), 2.0))
    frames = Frames(np.array([0]), np.array([1.0]), ["images/000000.png"])
    gps = GpsTrack(np.array([1.0]), np.array([48.0]), np.array([11.0]))
    write_sequence(root, meta, frames, gps)  # a previous skyfix output, which force may replace
    before = {p.name: p.read_bytes() for p in root.iterdir()}
    with pytest.raises(ValueError):
        write_sequence(root, meta, frames, gps, lidar={"lidar/0.bin": np.zeros((3, 3))},  # wrong shape: fails
                       force=True)                                                      # midway
    assert {p.name: p.read_bytes() for p in root.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]


def test_fixes_and_odometry_csv_round_trip(tmp_path: Path) -> None:
    from fusion.core.types import AbsoluteFix, FixQuality, OdometryDelta

    fx = AbsoluteFix(3, 12.5, 682001.25, 5336002.5, np.array([[0.04, 0.01], [0.01, 0.09]]),
                     FixQuality(matches=80, inliers=40, residual_px=1.25, score=0.5))
    rows = [FrameStatus(2, 12.0, "few-inliers"), FrameStatus(3, 12.5, "ok", fx)]
    write_fixes_csv(tmp_path / "fixes.csv", rows)
    back = read_fixes_csv(tmp_path / "fixes.csv")
    assert back[0] == rows[0]
    assert back[1].fix is not None
    np.testing.assert_allclose(back[1].fix.cov, fx.cov, rtol=1e-12)
    assert (back[1].fix.x, back[1].fix.quality.inliers) == (fx.x, 40)
    cov = np.array([[0.01, 0.001, 0.0], [0.001, 0.004, 0.0002], [0.0, 0.0002, 1e-4]])
    d = [OdometryDelta(2, 3, 1.5, -0.1, 0.02, cov, "bev")]
    write_odometry_csv(tmp_path / "odometry.csv", d)
    o = read_odometry_csv(tmp_path / "odometry.csv")[0]
    assert (o.frame_i, o.frame_j, o.dx, o.dy, o.dyaw, o.source) == (2, 3, 1.5, -0.1, 0.02, "bev")
    np.testing.assert_allclose(o.cov, cov, rtol=1e-12)
