"""Odometry alone, integrated, on the simulator: drift against the distance travelled.

The bounds are the issue's: at most 2 % of the distance on ``set-like`` (camera odometry, the
``auto`` chain) and at most 1 % on ``lidar`` (KISS-ICP). Sequences are shortened to keep the run
near a minute each (marked slow). benchmarks/bench_odometry.py measures full-length sequences.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

pytest.importorskip("fusion.sim")


@pytest.fixture(scope="module")
def sims(tmp_path_factory):
    from fusion.sim import simulate

    root = tmp_path_factory.mktemp("odo_sim")
    simulate(root / "set-like", "set-like", 3, n_frames=50)
    simulate(root / "lidar", "lidar", 3, n_frames=60)
    return root


@pytest.mark.slow
def test_camera_odometry_drift_on_set_like(sims):
    from bench_odometry import evaluate_source

    m = evaluate_source(sims / "set-like", "auto")
    assert m["ok"] == m["pairs"]  # every pair registered: nothing bridged with the truth
    assert m["dist_m"] > 50.0
    assert m["drift_pct"] < 2.0


@pytest.mark.slow
def test_kiss_icp_drift_on_lidar(sims):
    from bench_odometry import evaluate_source

    m = evaluate_source(sims / "lidar", "kiss-icp")
    assert m["ok"] == m["pairs"]
    assert m["dist_m"] > 30.0
    assert m["drift_pct"] < 1.0
