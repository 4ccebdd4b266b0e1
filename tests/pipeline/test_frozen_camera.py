"""A camera that repeats its image: frozen while the GPS moves (no odometry, no fixes, named in the
integrity verdict), or at a standstill (zero-motion odometry)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from frontend.repeat import RepeatDetector
from fusion.io.csvtable import read_csv, write_csv
from fusion.pipeline import filter_sequence, smooth_sequence
from fusion.sim import faults

pytestmark = pytest.mark.slow


def test_repeat_detector_tells_a_repeated_frame_from_a_still_noisy_one() -> None:
    rng = np.random.default_rng(0)
    scene = rng.integers(0, 255, (180, 320, 3)).astype(np.uint8)
    d = RepeatDetector()
    assert not d.repeats(scene)
    assert d.repeats(scene.copy())  # the same picture again
    noisy = np.clip(scene + rng.normal(0, 2.5, scene.shape), 0, 255).astype(np.uint8)  # a still scene, sensor noise
    assert not d.repeats(noisy)


def test_frozen_feed_gets_no_odometry_or_fixes_and_is_named(tiny_seq: Path, tmp_path: Path) -> None:
    ids = read_csv(tiny_seq / "frames.csv").ints("frame")
    f0 = int(ids[5])
    frozen = faults.frozen_sequence(tiny_seq, tmp_path / "seq", f0, 6)
    run = smooth_sequence(tmp_path / "seq", tmp_path / "run", preset="demo", progress=False)
    st = {s.frame: s.status for s in run.statuses}
    assert all(st[f] == "repeated" for f in frozen)
    odo_j = {d.frame_j for d in run.odometry}
    assert not odo_j & set(frozen)  # no pair ends at a frozen frame
    assert len(run.estimates) == len(ids)  # every frame is still localised
    line = next(v for v in run.integrity.verdict if v.startswith("camera frozen"))
    assert f"frames {frozen[0]}-{frozen[-1]}" in line
    js = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert any(f["source"] == "camera" for f in js["integrity"]["findings"])
    on = filter_sequence(tmp_path / "seq", tmp_path / "on", preset="demo", progress=False)
    assert not {d.frame_j for d in on.odometry} & set(frozen)
    assert any(v.startswith("camera frozen") for v in on.integrity.verdict)


def test_standstill_gets_zero_motion(tiny_seq: Path, tmp_path: Path) -> None:
    """The same repeated images, but the GPS says the vehicle stood still: zero-motion pairs."""
    ids = read_csv(tiny_seq / "frames.csv").ints("frame")
    t = read_csv(tiny_seq / "frames.csv").floats("t")
    frozen = faults.frozen_sequence(tiny_seq, tmp_path / "seq", int(ids[5]), 6)
    gps = read_csv(tmp_path / "seq" / "gps.csv")
    gt = gps.floats("t")
    lat, lon = gps.floats("lat"), gps.floats("lon")
    t0, t1 = float(t[5]), float(t[5 + len(frozen)])
    k0 = int(np.searchsorted(gt, t0))
    hold = (gt >= t0) & (gt <= t1 + 1.0)
    lat[hold], lon[hold] = lat[k0], lon[k0]  # the receiver sees the vehicle at one place
    cols = [c for c in gps.header if c in ("t", "lat", "lon", "alt", "sigma_h")]
    data = {c: gps.floats(c) for c in cols}
    data["lat"], data["lon"] = lat, lon
    (tmp_path / "seq" / "gps.csv").unlink()
    write_csv(tmp_path / "seq" / "gps.csv", cols, [[repr(float(data[c][k])) for c in cols] for k in range(len(gt))])
    run = smooth_sequence(tmp_path / "seq", tmp_path / "run", preset="demo", progress=False)
    still = [d for d in run.odometry if d.source == "standstill"]
    assert {d.frame_j for d in still} == set(frozen)
    assert all(d.dx == 0.0 and d.dy == 0.0 and d.dyaw == 0.0 for d in still)
    assert not any(v.startswith("camera frozen") for v in run.integrity.verdict)
