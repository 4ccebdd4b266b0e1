"""Odometry alone, integrated, on the simulator: drift against the distance travelled.

The bounds are the issue's: at most 2 % of the distance on ``set-like`` (camera odometry, the
``auto`` chain; pooled over three short sequences, each under 3 %) and at most 1 % on ``lidar`` (KISS-ICP). Sequences are shortened to keep the run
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
    for seed in CAMERA_SEEDS:
        simulate(root / f"set-like-{seed}", "set-like-sharp", seed, n_frames=50)
    simulate(root / "lidar", "lidar", 3, n_frames=60)
    return root


#: three short camera sequences: one end-point error over ~100 m is a noisy figure (errors of single
#: pairs can cancel or add), so the bound is on the pooled drift, with a looser one per sequence
CAMERA_SEEDS = (3, 4, 5)


@pytest.mark.slow
def test_camera_odometry_drift_on_set_like(sims):
    from bench_odometry import evaluate_source

    end_err = dist = 0.0
    for seed in CAMERA_SEEDS:
        m = evaluate_source(sims / f"set-like-{seed}", "auto")
        assert m["ok"] == m["pairs"]  # every pair registered: nothing bridged with the truth
        assert m["dist_m"] > 50.0
        assert m["drift_pct"] < 3.0
        end_err += m["drift_pct"] / 100.0 * m["dist_m"]
        dist += m["dist_m"]
    assert 100.0 * end_err / dist < 2.0


@pytest.mark.slow
def test_kiss_icp_drift_on_lidar(sims):
    from bench_odometry import evaluate_source

    m = evaluate_source(sims / "lidar", "kiss-icp")
    assert m["ok"] == m["pairs"]
    assert m["dist_m"] > 30.0
    assert m["drift_pct"] < 1.0
