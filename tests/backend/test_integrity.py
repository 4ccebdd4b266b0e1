"""The integrity checks (backend.screen, backend.integrity, the batch solve's odometry test) on synthetic
sequences with honest noise and with injected faults (fusion.sim.faults): what they find, and what the
fused track costs."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from backend import BatchSmoother
from backend import screen as screening
from backend.batch import split_odometry
from backend.synthetic import SyntheticSequence, make_sequence
from fusion.core.config import BackendConfig
from fusion.sim import faults
from tests.backend.backend_synth import errors_m

SEEDS = range(4)


def _seq(seed: int, **kw: object) -> SyntheticSequence:
    """150 frames at 1.6 Hz, 8 m/s; GPS: 3 m Gauss-Markov bias (60 s), 0.5 m white noise, no bursts."""
    opts: dict[str, object] = dict(n_frames=150, gps_white_sigma_m=0.5, fix_fraction=0.0, gps_burst_prob=0.0)
    opts.update(kw)
    return make_sequence(np.random.default_rng(seed), **opts)


def _screen(seq: SyntheticSequence, odo: list | None = None, gps: list | None = None) -> screening.Screen:
    chain, _ = split_odometry(seq.frame_ids, seq.odometry if odo is None else odo)
    return screening.screen(seq.frame_ids, seq.frame_t, chain, sorted(seq.gps if gps is None else gps, key=lambda g: g.t))


def _solve(seq: SyntheticSequence, odo: list | None = None, gps: list | None = None, fixes: list | None = None):
    s = BatchSmoother(BackendConfig())
    g = seq.gps if gps is None else gps
    o = seq.odometry if odo is None else odo
    fx = seq.fixes if fixes is None else fixes
    s.build(seq.frame_ids, seq.frame_t, g, fx, o)
    est = s.optimize()
    return est, s.integrity(est, g, fx, o), s


@pytest.mark.parametrize("seed", SEEDS)
def test_clean_odometry_is_kept_and_the_gps_noise_measured(seed: int) -> None:
    seq = _seq(seed)
    s = _screen(seq)
    assert not s.odometry_dropped
    assert len(s.gps_rejected) <= 2
    assert s.gps_noise is not None
    assert 0.3 <= s.gps_noise.white_m <= 0.8  # the truth: 0.5 m


def test_gps_500_m_off_is_rejected_and_costs_nothing() -> None:
    seq = _seq(1)
    gps = sorted(seq.gps, key=lambda g: g.t)
    bad = faults.gps_jump(gps, len(gps) // 2, 500.0)
    clean = np.median(errors_m(seq, _solve(seq)[0]))
    est, report, _ = _solve(seq, gps=bad)
    assert len(gps) // 2 in _screen(seq, gps=bad).gps_rejected
    assert np.median(errors_m(seq, est)) <= 1.02 * clean
    assert any(f.source == "gps" and f.action == "rejected" for f in report.findings)


def test_gps_burst_is_rejected() -> None:
    seq = _seq(2)
    bad, hit = faults.gps_burst(seq.gps, float(seq.frame_t[60]), 10.0, 15.0)
    s = _screen(seq, gps=bad)
    assert len(s.gps_rejected & set(hit)) >= 0.8 * len(hit)
    clean = np.median(errors_m(seq, _solve(seq)[0]))
    assert np.median(errors_m(seq, _solve(seq, gps=bad)[0])) <= 1.1 * clean


@pytest.mark.parametrize("seed", SEEDS)
def test_a_burst_that_ramps_in_and_out_is_rejected_to_its_edges(seed: int) -> None:
    """Multipath let in and out by the receiver's filter: 12 s, 14 m at its height, 3 s ramps. The steep
    middle is found first; the fixes on the ramps that are still metres off must go with it (kept, they
    dragged the rigid odometry chain after them: car-open seed 2 of the simulator, 3 m for 40 s)."""
    seq = _seq(seed)
    gps = sorted(seq.gps, key=lambda g: g.t)
    t0 = float(seq.frame_t[60])
    bad, hit = faults.gps_burst(gps, t0, 12.0, 14.0, ramp_s=3.0)
    off = [k for k in hit if min(bad[k].t - t0, t0 + 12.0 - bad[k].t) >= 3.0 * 4.0 / 14.0]  # >= 4 m off
    s = _screen(seq, gps=bad)
    assert set(off) <= s.gps_rejected
    assert len(s.gps_rejected - set(hit)) <= 2  # and hardly any good fix with them
    clean = np.median(errors_m(seq, _solve(seq)[0]))
    assert np.median(errors_m(seq, _solve(seq, gps=bad)[0])) <= 1.1 * clean


@pytest.mark.parametrize("seed", SEEDS)
def test_a_wrong_speed_carried_over_pairs_is_blamed_on_the_odometry(seed: int) -> None:
    """Five consecutive pairs half their length with their small sigmas (a wrong VO scale that the
    constant-speed guess carries on): a one-way shift of 10 m. Leaving 10 s of GPS out also makes the
    window consistent, but a run of wrong pairs explains it with fewer fixes untested; blamed on the GPS,
    the track followed the short odometry 25 m off (simulator car-canyon seed 5)."""
    seq = _seq(seed)
    f0 = int(seq.frame_ids[60])
    odo, hit = faults.odometry_scale(seq.odometry, f0, 10, scale=0.5)  # 5 pairs (ids step by 2)
    s = _screen(seq, odo=odo)
    ids = {int(seq.frame_ids[j]) for j in s.odometry_dropped | set(s.odometry_scaled)}
    assert ids & set(hit)
    t0, t1 = float(seq.frame_t[55]), float(seq.frame_t[70])
    gps = sorted(seq.gps, key=lambda g: g.t)
    assert not [k for k in s.gps_rejected if t0 <= gps[k].t <= t1]
    est, report, _ = _solve(seq, odo=odo)
    e = errors_m(seq, est)
    assert np.percentile(e, 95) <= 1.1 * np.percentile(seq.gps_error_m(), 95)
    assert any(f.source == "odometry" and f.first_frame <= f0 + 8 and f.last_frame >= f0 for f in report.findings)


@pytest.mark.parametrize("seed", SEEDS)
def test_frozen_odometry_is_dropped_and_named(seed: int) -> None:
    seq = _seq(seed)
    f0 = int(seq.frame_ids[50])
    odo, hit = faults.odometry_frozen(seq.odometry, f0, 40)  # 20 pairs (ids step by 2)
    s = _screen(seq, odo=odo)
    ids = {int(seq.frame_ids[j]) for j in s.odometry_dropped}
    # the shortest run of pairs that explains the misfit: a few frozen pairs at its edges may stay
    assert len(ids & set(hit)) >= 0.6 * len(hit)
    est, report, _ = _solve(seq, odo=odo)
    # the frozen stretch is GPS quality, the rest as clean: no worse than the worse of the two
    e, e_clean, e_gps = errors_m(seq, est), errors_m(seq, _solve(seq)[0]), seq.gps_error_m()
    assert np.median(e) <= 1.2 * max(np.median(e_clean), np.median(e_gps))
    assert np.percentile(e, 95) <= 1.1 * max(np.percentile(e_clean, 95), np.percentile(e_gps, 95))
    line = next(v for v in report.verdict if v.startswith("odometry inconsistent with GPS"))
    assert str(f0 + 2) in line or any(f.first_frame <= f0 + 10 <= f.last_frame for f in report.findings)


def test_scale_error_is_found() -> None:
    seq = _seq(0)
    odo, hit = faults.odometry_scale(seq.odometry, int(seq.frame_ids[50]), 60, 1.2)
    s = _screen(seq, odo=odo)
    assert {int(seq.frame_ids[j]) for j in s.odometry_dropped} & set(hit)


@pytest.mark.parametrize("seed", SEEDS)
def test_odometry_outliers_against_the_fixes(seed: int) -> None:
    """10 % of the pairs 2-6 m off with their small sigmas: their neighbours' motion finds nearly all of
    them (backend.kinematics), the fixes any left, and the track stays near the clean one."""
    seq = _seq(seed, fix_fraction=0.6)
    clean = float(np.median(errors_m(seq, _solve(seq)[0])))
    odo, hit = faults.odometry_outliers(seq.odometry, np.random.default_rng(seed + 50))
    est, report, s = _solve(seq, odo=odo)
    assert s.screen is not None
    found = {int(seq.frame_ids[i]) for i in (*s.odometry_downweighted, *s.screen.odometry_replaced)}
    assert len(found & set(hit)) >= 0.75 * len(hit)
    # measured 1.04-1.19x on seeds 0-3 (1.34-1.76x with the fixes' test alone)
    assert np.median(errors_m(seq, est)) <= 1.25 * clean
    assert any(v.startswith("odometry inconsistent with its neighbours") for v in report.verdict)


def test_clean_run_with_fixes_has_honest_sigmas() -> None:
    within, worst = [], []
    for seed in SEEDS:
        seq = _seq(seed, fix_fraction=0.6, wrong_fraction=0.0)
        est, report, _ = _solve(seq)
        from tests.backend.backend_synth import mahalanobis_2d

        m = mahalanobis_2d(seq, est)
        within.append(np.mean(m <= 1.5))
        worst.append(m.max())
        assert report.checks["odometry"].mean_nees < 1.5
    assert 0.55 <= np.mean(within) <= 0.9
    assert max(worst) <= 5.0


def test_report_verdict_without_faults_and_without_fixes() -> None:
    seq = _seq(3)
    _est, report, _ = _solve(seq)
    assert any(v.startswith("too few visual fixes") for v in report.verdict)
    js = report.to_json()
    assert js["verdict"] == report.verdict and set(js["sources"]) == {"gps", "odometry", "fixes"}
    assert "## Integrity" in report.markdown()


def _fixture_solve(name: str) -> tuple[np.ndarray, np.ndarray, BatchSmoother]:
    """The GPS + odometry solve of a simulator fixture (tests/data/screen/NAME: ``skyfix simulate --preset
    PRESET --seed N``, the odometry as ``skyfix smooth`` wrote it, positions shifted to the first GPS fix):
    the fused and the GPS's errors per frame (m) and the smoother."""
    from fusion.core.types import GpsFix
    from fusion.io.csvtable import read_csv
    from fusion.io.run import read_odometry_csv

    root = Path(__file__).resolve().parents[1] / "data" / "screen" / name
    g = read_csv(root / "gps.csv")
    gps = [GpsFix(float(t), float(x), float(y), float(s))
           for t, x, y, s in zip(g.floats("t"), g.floats("x"), g.floats("y"), g.floats("sigma_m"), strict=True)]
    tr = read_csv(root / "truth.csv")
    ids, t = tr.ints("frame"), tr.floats("t")
    truth = np.column_stack([tr.floats("x"), tr.floats("y")])
    odo = read_odometry_csv(root / "odometry.csv")
    s = BatchSmoother(BackendConfig())
    s.build(ids, t, gps, [], odo)
    est = s.optimize()
    e = np.hypot(*(np.array([[q.x, q.y] for q in est]) - truth).T)
    gx, gy = (np.interp(t, g.floats("t"), g.floats(c)) for c in ("x", "y"))
    e_gps = np.hypot(gx - truth[:, 0], gy - truth[:, 1])
    return e, e_gps, s


@pytest.mark.parametrize("name", ["car-canyon-5", "car-open-5"])
def test_a_wrong_speed_on_the_simulator_is_not_taken_for_a_gps_burst(name: str) -> None:
    """A VO pair with a wrong scale that the constant-speed guess carried over the next pairs, 19-25 m short
    in all. Leaving 10-12 s of GPS out made the windows consistent too; taken for a GPS burst, the fused
    track followed the short odometry 16-25 m off (p95 16-27 m against the GPS's 5-9 m)."""
    e, e_gps, s = _fixture_solve(name)
    assert np.median(e) <= np.median(e_gps)
    assert np.percentile(e, 95) <= 1.1 * np.percentile(e_gps, 95)
    assert s.screen is not None and any(f.source == "odometry" for f in s.screen.findings)


def test_a_metre_of_gps_wander_is_not_a_burst() -> None:
    """car-open seed 6: at a stop the GPS is 1 m off, the constant-speed VO before and after it 1 m a pair
    too long; the steps of 1.2-1.4 m passed the gate of a GPS that the run measured at 0.25 m white noise
    and were rejected as two bursts, and the odometry carried the track 7 m off where the GPS was 1.3 m
    (GPS + odometry p95 7.35 m, the GPS's 6.66 m)."""
    from fusion.io.csvtable import read_csv

    e, e_gps, s = _fixture_solve("car-open-6")
    assert np.median(e) <= np.median(e_gps)
    assert np.percentile(e, 95) <= 1.1 * np.percentile(e_gps, 95)
    root = Path(__file__).resolve().parents[1] / "data" / "screen" / "car-open-6"
    g, tr = read_csv(root / "gps.csv"), read_csv(root / "truth.csv")
    tg = g.floats("t")
    off = np.hypot(*(g.floats(c) - np.interp(tg, tr.floats("t"), tr.floats(c)) for c in ("x", "y")))
    assert s.screen is not None and s.screen.gps_rejected
    assert all(off[k] > 2.5 for k in s.screen.gps_rejected)  # only the burst that follows the stop


def test_a_scale_error_under_the_fixes_is_found_by_its_scale() -> None:
    """car-open seed 1 with its visual fixes (tests/data/screen/car-open-1) and bench_integrity's fault: the
    steps of 30 pairs stretched by 20 %. Within the stretch no fix agrees with another through the
    odometry, so the brackets' test condemns none; the fixes then fit the odometry only with a free scale
    (backend.odometry_check.scaled_stretches), and those pairs are down-weighted."""
    from backend import odometry_check
    from fusion.core.types import GpsFix
    from fusion.io.csvtable import read_csv
    from fusion.io.run import read_fixes_csv, read_odometry_csv

    root = Path(__file__).resolve().parents[1] / "data" / "screen" / "car-open-1"
    g, tr = read_csv(root / "gps.csv"), read_csv(root / "truth.csv")
    gps = [GpsFix(float(t), float(x), float(y), float(s))
           for t, x, y, s in zip(g.floats("t"), g.floats("x"), g.floats("y"), g.floats("sigma_m"), strict=True)]
    ids, t = tr.ints("frame"), tr.floats("t")
    truth = np.column_stack([tr.floats("x"), tr.floats("y")])
    fixes = [r.fix for r in read_fixes_csv(root / "fixes.csv") if r.fix is not None]
    odo = read_odometry_csv(root / "odometry.csv")
    scaled, hit = faults.odometry_scale(odo, int(ids[len(ids) // 3]), 30)

    def median(o: list) -> tuple[float, BatchSmoother]:
        s = BatchSmoother(BackendConfig())
        s.build(ids, t, gps, fixes, o)
        est = s.optimize(covariances=False)
        return float(np.median(np.hypot(*(np.array([[q.x, q.y] for q in est]) - truth).T))), s

    clean, _ = median(odo)
    got, s = median(scaled)
    found = {int(ids[j]) for j in s.odometry_downweighted}
    assert len(found & set(hit)) >= 8
    assert got <= 1.7 * clean  # measured 1.55 x (0.31 against 0.20 m)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(odometry_check, "SCALE_MIN", math.inf)
        assert median(scaled)[0] >= 2.0 * clean  # 2.36 x without the scale test


@pytest.mark.parametrize("seed", range(3))
def test_a_run_of_aliased_fixes_is_left_out_not_the_odometry(seed: int) -> None:
    """Five consecutive fixes 8 m along the road (the dense matcher locked onto a repeat of the markings,
    as on sim set-like seed 11): they agree with each other, so both the brackets' test and the scale test
    would blame the pairs into and out of them; the fixes either side agree across them through the
    odometry, which clears the pairs, and the five fixes are left out instead."""
    from backend import odometry_check
    from fusion.core.types import AbsoluteFix

    seq = _seq(seed, fix_fraction=1.0, wrong_fraction=0.0)
    k0 = 60
    alias = {int(f) for f in seq.frame_ids[k0:k0 + 5]}
    at = {int(f): k for k, f in enumerate(seq.frame_ids)}
    fixes = []
    for f in seq.fixes:
        if f.frame in alias:
            yaw = seq.truth_yaw[at[f.frame]]
            f = AbsoluteFix(f.frame, f.t, f.x + 8 * np.cos(yaw), f.y + 8 * np.sin(yaw), f.cov, f.quality)
        fixes.append(f)
    clean = np.median(errors_m(seq, _solve(seq)[0]))
    est, report, s = _solve(seq, fixes=fixes)
    e = errors_m(seq, est)
    assert e[k0:k0 + 5].max() < 1.0 and np.median(e) <= 1.2 * clean
    assert not {int(seq.frame_ids[j]) for j in s.odometry_downweighted} & alias
    assert any("visual fix(es) disagreed" in v for v in report.verdict)
    with pytest.MonkeyPatch.context() as mp:  # without the clearing, the pairs take the blame
        mp.setattr(odometry_check, "ODOMETRY_SPAN", 0)
        assert errors_m(seq, _solve(seq, fixes=fixes)[0])[k0:k0 + 5].max() > 3.0


def test_a_scale_error_at_10_hz_is_found_over_windows_of_metres_not_pairs() -> None:
    """At 10 Hz six pairs are 5 m, over which a 20 % scale moves the fixes by 1 m, inside their noise: the
    scale test's windows span 15 m of median steps instead (backend.odometry_check.SCALE_MIN_LENGTH_M)."""
    from backend import odometry_check

    seq = _seq(3, n_frames=400, rate_hz=10.0, fix_fraction=0.6, wrong_fraction=0.0)
    clean = float(np.median(errors_m(seq, _solve(seq)[0])))
    odo, hit = faults.odometry_scale(seq.odometry, int(seq.frame_ids[150]), 60, 1.2)
    est, report, s = _solve(seq, odo=odo)
    found = {int(seq.frame_ids[j]) for j in s.odometry_downweighted}
    assert len(found & set(hit)) >= 20
    assert np.median(errors_m(seq, est)) <= 1.2 * clean  # measured 1.05 x (1.41 x with windows of six pairs)
    assert any(v.startswith("odometry inconsistent with the visual fixes") for v in report.verdict)
    with pytest.MonkeyPatch.context() as mp:  # windows of six pairs: the fault is not seen
        mp.setattr(odometry_check, "SCALE_MIN_LENGTH_M", 0.0)
        s6 = _solve(seq, odo=odo)[2]
        assert len({int(seq.frame_ids[j]) for j in s6.odometry_downweighted} & set(hit)) < len(found & set(hit))
