"""GPS error statistics of the presets: the ranges the presets promise, bursts, time correlation,
and a receiver-like sigma_h. Uses plan_sequence (no rendering)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from fusion.sim import plan_sequence
from fusion.sim.gnss import simulate_gnss_error

SEEDS = range(6)


@functools.cache
def _errors(preset: str, seed: int):
    p = plan_sequence(preset, seed)
    e = p.gps_truth.error
    # the error as a user sees it: the written track minus the truth at the same times
    err = np.stack([p.gps.x - p.gps_truth.x, p.gps.y - p.gps_truth.y], 1)
    np.testing.assert_allclose(err, e.total, atol=1e-6)
    return p, e, err


@pytest.mark.parametrize("seed", SEEDS)
def test_set_like_mean_error_in_report_range(seed: int) -> None:
    _, _, err = _errors("set-like", seed)
    mean = float(np.hypot(*err.T).mean())
    assert 3.0 <= mean <= 7.0, f"set-like seed {seed}: mean GPS error {mean:.2f} m"


@pytest.mark.parametrize("preset", ["demo", "dense", "lidar"])
def test_other_presets_consumer_grade(preset: str) -> None:
    means = [float(np.hypot(*_errors(preset, s)[2].T).mean()) for s in range(4)]
    assert all(2.0 <= m <= 8.0 for m in means), means


def test_multipath_bursts_present_and_sized() -> None:
    for seed in SEEDS:
        _, e, err = _errors("set-like", seed)
        assert e.burst.any(), f"seed {seed}: no multipath burst"
        total = np.hypot(*err.T)
        peak = total[e.burst].max()
        # the report's spikes: the error jumps from its level to 5-9 m (a little more where the bias
        # itself is large, or two bursts overlap)
        assert 5.0 <= peak <= 12.0, f"seed {seed}: burst peak {peak:.1f} m"
        # ... above the bias where it happens (the sequence's mean level varies with the bias, and can sit
        # near a burst's height elsewhere in the run)
        assert (total - np.hypot(*e.bias.T))[e.burst].mean() > 1.5


def test_errors_correlated_in_time() -> None:
    """Consecutive errors are alike (a slowly varying bias): the fix-to-fix change is much smaller
    than the error. For white noise the ratio would be about 1.1."""
    for seed in SEEDS:
        _, e, err = _errors("set-like", seed)
        step = np.hypot(*np.diff(err, axis=0).T).mean()
        size = np.hypot(*err.T).mean()
        assert step / size < 0.45, f"seed {seed}: step {step:.2f} m vs error {size:.2f} m"


def test_bias_is_gauss_markov_with_its_time_constant() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(0.0, 20000.0, 1.0)
    e = simulate_gnss_error(t, np.full(len(t), 0.5), rng, bias_rms_m=4.0, tau_s=90.0, white_m=0.8, per_min=0.0,
                            burst_m=(5.0, 9.0))
    b = e.bias[:, 0] - e.bias[:, 0].mean()
    a = float((b[1:] * b[:-1]).sum() / (b[:-1] ** 2).sum())
    tau = -1.0 / np.log(a)
    assert 70.0 < tau < 115.0, f"fitted time constant {tau:.1f} s"
    assert float(np.sqrt((e.bias ** 2).sum(1).mean())) == pytest.approx(4.0, rel=1e-9)
    assert float(np.std(e.white)) == pytest.approx(0.8, rel=0.05)
    assert not e.burst.any() and not e.multipath.any()


def test_sigma_h_correlated_but_not_equal_and_optimistic_in_bursts() -> None:
    errs, sigs, in_burst = [], [], []
    for seed in SEEDS:
        p, e, err = _errors("set-like", seed)
        errs.append(np.hypot(*err.T))
        sigs.append(p.gps.sigma_h_m)
        in_burst.append(e.burst)
    err = np.concatenate(errs)
    sig = np.concatenate(sigs)
    burst = np.concatenate(in_burst)
    assert np.corrcoef(err, sig)[0, 1] > 0.3
    assert np.median(np.abs(err - sig)) > 0.3  # a hint, not the truth
    assert np.mean(sig[burst] < err[burst]) > 0.7  # optimistic during multipath


def test_gps_clock_one_hertz_and_covering_the_frames() -> None:
    p = _errors("set-like", 0)[0]
    t = p.gps.t
    np.testing.assert_allclose(np.diff(t), 1.0, atol=1e-6)
    assert t[0] <= p.truth.t[0] and t[-1] >= p.truth.t[-1] - 1.0
