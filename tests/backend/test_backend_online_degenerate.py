"""Causal estimation in the degenerate cases: one frame, no GPS, no fixes, no odometry, a GPS gap, a
stationary vehicle, a U-turn (iSAM2 and the EKF)."""

from __future__ import annotations

import numpy as np
import pytest
from backend_synth import errors_m

from backend import filter_online
from backend.synthetic import make_sequence
from fusion.core.config import BackendConfig

ESTIMATORS = ["isam2", "ekf"]


def _run(s, estimator):
    return filter_online(s.frame_ids, s.frame_t, s.gps, s.fixes, s.odometry, BackendConfig(), estimator)


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize(
    "case", ["one-frame", "no-gps", "no-fixes", "no-odometry", "gps-gap", "stationary", "uturn"]
)
def test_online_degenerate_cases(estimator, case):
    kw = {
        "one-frame": dict(n_frames=1, fix_fraction=1.0, wrong_fraction=0.0),
        "no-gps": dict(with_gps=False),
        "no-fixes": dict(fix_fraction=0.0),
        "no-odometry": dict(with_odometry=False),
        "gps-gap": dict(gps_gap_s=(30.0, 60.0), n_frames=160),
        "stationary": dict(kind="stationary", n_frames=80),
        "uturn": dict(kind="uturn", n_frames=120),
    }[case]
    s = make_sequence(np.random.default_rng(30), **kw)
    est, lat = _run(s, estimator)
    err = errors_m(s, est)
    assert len(est) == len(s.frame_ids) and np.all(np.isfinite(err))
    if case == "no-odometry":  # fix frames: the fix; the others: GPS with its bias learnt
        on_fix = np.isin(s.frame_ids, [f.frame for f in s.fixes if f.frame not in s.wrong_fix_frames])
        assert np.median(err[on_fix]) <= 0.35
        # the others: causal and without odometry, a zero-motion prior cannot predict a moving vehicle, so
        # they stay at GPS level (measured 0.87-1.12 x the GPS median on three draws; the batch gets 1.2 m)
        assert np.median(err[~on_fix]) < 1.25 * np.median(s.gps_error_m())
    elif case == "no-fixes":
        assert np.median(err) < np.median(s.gps_error_m())
    elif case == "stationary":
        # fixes of one view cannot confirm each other (backend.guard: CONFIRM_M): a vehicle that has not
        # moved keeps the GPS estimate, never worse than it
        assert np.median(err) <= 1.05 * np.median(s.gps_error_m())
    else:
        assert np.median(err) <= 0.6
    for e in est:
        assert np.linalg.eigvalsh(e.cov).min() > 0
