"""Shared builders for the plot and run-report tests (not a test module)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion.report import FrameSeries


def make_series(name: str, n: int, seed: int, fix_every: int = 3) -> FrameSeries:
    rng = np.random.default_rng(seed)
    truth = np.column_stack([np.arange(n) * 1.0, np.zeros(n)])
    gps = truth + rng.normal(0, 3.0, (n, 2))
    fix = truth + rng.normal(0, 0.5, (n, 2))
    status = ["ok" if k % fix_every == 0 else ("roll-gate" if k % 2 else "few-inliers") for k in range(n)]
    fix[[s != "ok" for s in status]] = np.nan
    off = truth + rng.normal(0, 0.3, (n, 2))
    return FrameSeries(name, np.arange(n), 10.0 + np.arange(n) * 0.625, truth, gps, fix, status, off, None)


def check_png(path: Path) -> np.ndarray:
    import cv2

    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
    # not blank: many distinct colours and real contrast
    packed = (img[:, :, 0].astype(np.uint32) << 16) | (img[:, :, 1].astype(np.uint32) << 8) | img[:, :, 2]
    assert len(np.unique(packed)) > 20 and img.std() > 10
    return img


def quadrant_ortho(cx: float, cy: float):
    """An orthophoto (0.5 m/px) around (cx, cy): NW red, NE green, SW blue, SE grey (BGR)."""
    from fusion.core.raster import Orthophoto, RasterGeoref

    w = h = 400
    img = np.empty((h, w, 3), np.uint8)
    img[: h // 2, : w // 2] = (0, 0, 255)
    img[: h // 2, w // 2:] = (0, 255, 0)
    img[h // 2:, : w // 2] = (255, 0, 0)
    img[h // 2:, w // 2:] = (128, 128, 128)
    geo = RasterGeoref.north_up(cx - 100.0, cy + 100.0, 0.5, w, h, "EPSG:32632")
    return Orthophoto(img, geo, np.ones((h, w), bool), "quadrants")


def tiny_sequence(root: Path, n: int = 25):
    from fusion.core.camera import CameraMount, Intrinsics
    from fusion.core.geodesy import WorkingFrame
    from fusion.io.sequence import Frames, GpsTrack, Reference, SequenceMeta, write_sequence

    wf = WorkingFrame("EPSG:32632")
    t = 1.7e9 + np.arange(n) * 0.5
    x = 690000.0 + np.arange(n) * 1.5
    y = 5335000.0 + np.sin(np.arange(n) / 4) * 5
    rng = np.random.default_rng(5)
    gx, gy = x + rng.normal(0, 3, n), y + rng.normal(0, 3, n)
    lon, lat = wf.to_lonlat(gx, gy)
    meta = SequenceMeta("tiny", CameraMount(Intrinsics.from_hfov(64, 48, 90.0), 1.5), "EPSG:32632")
    frames = Frames(np.arange(n) * 2, t, [f"images/{k:06d}.png" for k in range(n)])
    ortho = quadrant_ortho(float(x.mean()), float(y.mean()))
    # reference at twice the frame rate, so the run's evaluation must interpolate
    tr = 1.7e9 + np.arange(2 * n - 1) * 0.25
    ref = Reference(tr, np.interp(tr, t, x), np.interp(tr, t, y))
    write_sequence(root, meta, frames, GpsTrack(t, lat, lon), aerial=ortho, aerial_format="png", reference=ref)
    return t, x, y
