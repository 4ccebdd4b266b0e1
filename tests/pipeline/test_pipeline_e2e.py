"""End to end on a small simulated sequence: every frame localised, outputs per the contract,
the online mode causal, interrupted runs lose nothing and resume."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fusion.io.csvtable import read_csv
from fusion.io.sequence import load_sequence
from fusion.pipeline import filter_sequence, localize_sequence, smooth_sequence

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def _truth_xy(seq_root: Path) -> np.ndarray:
    from fusion.sim import load_truth

    tr = load_truth(seq_root)
    return np.stack([tr.x, tr.y], axis=1)


def test_smooth_localises_every_frame_and_writes_the_contract(tiny_seq: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    s = smooth_sequence(tiny_seq, out, preset="demo", progress=False)
    seq = load_sequence(tiny_seq)
    traj = read_csv(out / "trajectory.csv", required=("frame", "t", "x", "y", "yaw", "sigma_x", "sigma_y",
                                                      "lat", "lon"))
    np.testing.assert_array_equal(traj.ints("frame"), seq.frames.frame)  # a row for every frame
    fixes = read_csv(out / "fixes.csv", required=("frame", "t", "status", "x", "y", "sigma_x", "sigma_y"))
    np.testing.assert_array_equal(fixes.ints("frame"), seq.frames.frame)
    for name in ("odometry.csv", "trajectory.tum", "trajectory.geojson", "config.yaml", "metrics.json"):
        assert (out / name).stat().st_size > 0, name
    tum = np.loadtxt(out / "trajectory.tum")
    assert tum.shape == (len(seq), 8)
    gj = json.loads((out / "trajectory.geojson").read_text())
    assert gj["type"] == "FeatureCollection"
    # the fused estimate beats the raw GPS at the frames (median, metres)
    xy = np.stack([traj.floats("x"), traj.floats("y")], axis=1)
    err = np.linalg.norm(xy - _truth_xy(tiny_seq), axis=1)
    gps_x = np.interp(seq.frames.t, seq.gps.t, seq.gps.x)
    gps_y = np.interp(seq.frames.t, seq.gps.t, seq.gps.y)
    gps_err = np.linalg.norm(np.stack([gps_x, gps_y], 1) - _truth_xy(tiny_seq), axis=1)
    assert np.median(err) < np.median(gps_err)
    assert len(s.estimates) == len(seq)


def test_front_end_threads_give_the_same_outputs(tiny_seq: Path, tmp_path: Path) -> None:
    """Pass 1's read-ahead thread and pass 3's localizer threads change when work is done, not what:
    fixes.csv, odometry.csv and trajectory.csv are byte-identical with one and with three threads."""
    outs = []
    for threads in (1, 3):
        out = tmp_path / f"run{threads}"
        smooth_sequence(tiny_seq, out, preset="demo", overrides={"localize_threads": threads}, progress=False)
        outs.append(out)
    for name in ("fixes.csv", "odometry.csv", "trajectory.csv"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    assert (outs[0] / "fixes.csv").read_text().count(",ok,") > 0  # there are fixes to compare


def _truncated_copy(src: Path, dst: Path, n: int) -> Path:
    shutil.copytree(src, dst)
    lines = (dst / "frames.csv").read_text().splitlines()
    (dst / "frames.csv").write_text("\n".join(lines[: n + 1]) + "\n")
    return dst


@pytest.mark.parametrize("estimator", ["isam2", "ekf"])
def test_online_is_causal(tiny_seq: Path, tmp_path: Path, estimator: str) -> None:
    """The online estimate of frame k must not change when the frames after k are removed."""
    ov = {"online": {"estimator": estimator}}
    full = filter_sequence(tiny_seq, tmp_path / "full", preset="demo", overrides=ov, progress=False)
    k = 9
    part = _truncated_copy(tiny_seq, tmp_path / "part", k)
    short = filter_sequence(part, tmp_path / "short", preset="demo", overrides=ov, progress=False)
    a = np.array([[e.x, e.y, e.yaw] for e in full.estimates[:k]])
    b = np.array([[e.x, e.y, e.yaw] for e in short.estimates])
    np.testing.assert_allclose(a, b, atol=1e-9)
    assert full.latency_s is not None and (full.latency_s > 0).all()
    assert (tmp_path / "full" / "latency.csv").exists()


def test_localize_interrupted_keeps_previous_outputs_and_resumes(longer_seq: Path, tmp_path: Path) -> None:
    # 48 frames: the 16 of tiny_seq could all be done before the interrupt arrived on a fast machine
    tiny_seq = longer_seq
    out = tmp_path / "run"
    first = localize_sequence(tiny_seq, out, preset="demo", progress=False)
    before = {p.name: p.read_bytes() for p in out.glob("*.csv")}
    assert first.resumed_steps == 0
    # a second run of the same config into the same folder, its cache gone so that it has work to do
    # (another config starts clean instead: tests/pipeline/test_resume.py); interrupt it
    cache_dir = out / ".cache"
    for p in cache_dir.glob("*.jsonl"):
        p.unlink()
    cmd = [sys.executable, "-m", "fusion", "localize", str(tiny_seq), "--out", str(out), "--config", "demo"]
    # SIG_DFL in the child: a shell's background job (``make test &``) starts with SIGINT ignored, and an
    # ignored SIGINT survives exec, so Python would never raise KeyboardInterrupt
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    n0 = {p: p.stat().st_size for p in cache_dir.glob("*.jsonl")}
    while time.time() < deadline and proc.poll() is None:
        grown = [p for p in cache_dir.glob("*.jsonl") if p.stat().st_size > n0.get(p, 0)]
        if grown:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert len([ln for ln in err.splitlines() if ln.strip()]) == 1
    after = {p.name: p.read_bytes() for p in out.glob("*.csv")}
    assert after == before  # nothing already written was lost or half-written
    assert not list(out.glob(".*.tmp"))
    assert json.loads((out / "run.json").read_text())["complete"] is False  # the folder says it is half-updated
    # the re-run resumes from the interrupted run's cache
    again = localize_sequence(tiny_seq, out, preset="demo", progress=False)
    assert again.resumed_steps > 0
    assert {p.name: p.read_bytes() for p in out.glob("*.csv")} == before
