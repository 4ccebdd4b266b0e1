"""The odometry's kinematic check (backend.kinematics): a pair far from the motion of the pairs either side
is found and replaced by it; real motion (turns, stops, a car's speed changes) is not flagged."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from backend.batch import split_odometry
from backend.kinematics import kinematic_outliers
from fusion.core.types import OdometryDelta
from fusion.sim import faults


def _drive(rate_hz: float, n: int = 160) -> tuple[np.ndarray, list[OdometryDelta | None]]:
    """A car: 10 m/s, braking at 3 m/s^2 to a stop, 3 s still, away at 2 m/s^2, a 90-deg turn at 8 m/s;
    the exact pairs with a 5-cm sigma (chain[i]: frame i-1 -> i)."""
    t = np.arange(n) / rate_hz
    v = np.interp(t, [0, 20, 23.3, 26.3, 30.3, 60], [10, 10, 0, 0, 8, 8])
    w = np.where((t > 34) & (t < 40), np.pi / 12, 0.0)
    dense = np.linspace(0, t[-1], 20 * n)
    vd, wd = np.interp(dense, t, v), np.interp(dense, t, w)
    yaw = np.concatenate([[0.0], np.cumsum(wd[1:] * np.diff(dense))])
    xy = np.column_stack([np.cumsum(vd * np.cos(yaw)), np.cumsum(vd * np.sin(yaw))]) * (dense[1] - dense[0])
    X, Y, YAW = (np.interp(t, dense, c) for c in (xy[:, 0], xy[:, 1], yaw))
    chain: list[OdometryDelta | None] = [None]
    for i in range(1, n):
        c, s = np.cos(YAW[i - 1]), np.sin(YAW[i - 1])
        dx, dy = X[i] - X[i - 1], Y[i] - Y[i - 1]
        chain.append(OdometryDelta(i - 1, i, c * dx + s * dy, -s * dx + c * dy, YAW[i] - YAW[i - 1],
                                   np.diag([0.05**2, 0.05**2, 1e-5]), "ground"))
    return t, chain


@pytest.mark.parametrize("rate_hz", [1.6, 10.0])
def test_wrong_pairs_are_found_and_replaced_near_the_truth(rate_hz: float) -> None:
    t, clean = _drive(rate_hz)
    assert kinematic_outliers(t, clean) == {}  # braking, a stop, starting and a turn are motion
    chain = list(clean)
    wrong = {20: (2.0, 0.5), 21: (-3.0, 1.0), 60: (0.0, 2.5), 90: (4.0, -3.0), 130: (-2.0, -2.0)}
    for k, (ex, ey) in wrong.items():
        d = chain[k]
        assert d is not None
        chain[k] = replace(d, dx=d.dx + ex, dy=d.dy + ey)
    found = kinematic_outliers(t, chain)
    assert set(found) == set(wrong)
    for k, (d, c2) in found.items():
        true = clean[k]
        assert true is not None and c2 > 20.0
        # the neighbours' velocity over this pair's interval, within its new sigma
        err = np.hypot(d.dx - true.dx, d.dy - true.dy)
        assert err < 0.3 and err < 3.0 * float(np.sqrt(np.asarray(d.cov)[:2, :2].trace() / 2))


def test_a_car_that_stops_and_starts_on_real_odometry_is_not_flagged_but_outliers_are() -> None:
    """car-open seed 6 (tests/data/screen): a stop, speeds of 0-10 m/s and the front end's odometry at
    1.6 Hz (ground, VO and their fallbacks): nothing is flagged; with 10 % of the pairs moved 2-6 m
    (bench_integrity's fault), most of those and no others."""
    from fusion.io.csvtable import read_csv
    from fusion.io.run import read_odometry_csv

    root = Path(__file__).resolve().parents[1] / "data" / "screen" / "car-open-6"
    tr = read_csv(root / "truth.csv")
    ids, t = tr.ints("frame"), tr.floats("t")
    odo = read_odometry_csv(root / "odometry.csv")
    chain, _ = split_odometry(ids, odo)
    assert kinematic_outliers(t, chain) == {}
    bad, hit = faults.odometry_outliers(odo, np.random.default_rng(6))
    chain, _ = split_odometry(ids, bad)
    found = {int(ids[k]) for k in kinematic_outliers(t, chain)}
    # the wrong ground pairs (sigma 5-15 cm) with ground pairs either side are found; next to a fallback
    # pair (a sigma of metres) or another wrong pair one can hide, as a wrong VO pair can within its sigma
    ground = {d.frame_j for d in odo if d.source == "ground"} & set(hit)
    assert len(found & ground) >= 0.6 * len(ground)
    assert found <= set(hit)
