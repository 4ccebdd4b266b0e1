"""Offline smoothing on synthetic set-like data (1.6 Hz frames, GPS 1 Hz with a Gauss-Markov bias)."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest
from backend_synth import errors_m, mahalanobis_2d

from backend import BatchSmoother, smooth
from backend import factors as fx
from backend.synthetic import make_sequence, replace_fixes_with_wrong
from fusion.core.config import BackendConfig
from fusion.core.errors import InputError
from fusion.core.types import AbsoluteFix, GpsFix

SEEDS = [0, 1, 2]


def _run(seq, gps=True, fixes=True, odometry=True, cfg=None):
    return smooth(
        seq.frame_ids,
        seq.frame_t,
        seq.gps if gps else [],
        seq.fixes if fixes else [],
        seq.odometry if odometry else [],
        cfg or BackendConfig(),
    )


# (seed, frames, frame rate Hz, true GPS bias time constant s: the model keeps its default 60 s)
CASES = [
    (0, 150, 1.6, 60.0),
    (1, 220, 1.6, 120.0),
    (2, 60, 1.6, 30.0),
    (3, 150, 1.6, 60.0),
    (4, 400, 10.0, 60.0),
]


@pytest.fixture(scope="module", params=CASES, ids=lambda p: f"seed{p[0]}-n{p[1]}-{p[2]:g}Hz-tau{p[3]:g}")
def seq(request):
    return _case(*request.param)


def _case(seed: int, n: int, rate: float, tau: float):
    for k in range(20):  # the first draw of this seed whose GPS is in the set-like range (mean error 3-7 m)
        s = make_sequence(np.random.default_rng([seed, k]), n_frames=n, rate_hz=rate, gps_bias_tau_s=tau)
        if 3.0 <= s.gps_error_m().mean() <= 7.0:
            return s
    raise AssertionError("generator: no draw with a GPS mean error of 3-7 m")


def test_accuracy_every_frame(seq):
    err = errors_m(seq, _run(seq))
    assert np.all(np.isfinite(err))
    assert np.median(err) <= 0.3
    assert np.percentile(err, 95) <= 1.0


def test_each_source_lowers_the_error(seq):
    rmse = [
        np.sqrt(np.mean(errors_m(seq, _run(seq, **kw)) ** 2))
        for kw in (dict(fixes=False, odometry=False), dict(fixes=False), {})
    ]
    gps_only, gps_odo, full = rmse
    assert full < 0.2 * min(gps_odo, gps_only)
    # GPS + odometry against GPS alone: over one short sequence the GPS bias (3 m, tau 60 s) is a slowly
    # wandering offset that neither can see, and it dominates both; odometry removes the white noise and the
    # multipath bursts. Per sequence it may lose by a few % (measured: 2 of 15 set-like draws), so here only
    # "not worse by more than 10 %"; the pooled test below checks that it wins on average.
    assert gps_odo < 1.1 * gps_only


def test_odometry_beats_gps_alone_on_average():
    pairs = []
    for seed in range(8):
        s = make_sequence(np.random.default_rng([300 + seed, 0]), n_frames=150)
        pairs.append(
            [np.sqrt(np.mean(errors_m(s, _run(s, fixes=False, odometry=o)) ** 2)) for o in (False, True)]
        )
    gps_only, gps_odo = np.mean(pairs, axis=0)
    assert gps_odo < 0.85 * gps_only, pairs


def test_twenty_percent_wrong_fixes_cost_little_more_than_losing_them(seq):
    # most of what wrong fixes cost is the loss of those fixes: against the same fixes simply left out, the
    # wrong ones may cost at most 8 % (measured 0.96-1.06 on 10 other draws)
    bad = replace_fixes_with_wrong(seq, np.random.default_rng(99), 0.2)
    wrong = np.median(errors_m(bad, _run(bad)))
    newly = bad.wrong_fix_frames - seq.wrong_fix_frames
    dropped = replace(seq, fixes=[f for f in seq.fixes if f.frame not in newly])
    assert wrong <= 1.08 * np.median(errors_m(dropped, _run(dropped)))


def test_twenty_percent_wrong_fixes_cost_at_most_twenty_percent():
    # the median error over all the cases' frames, with 20 % of the fixes wrong, against the clean run. Per
    # case the ratio scatters with the draw (60-frame draws of case 2's kind: 0.83-1.12 over 12 seeds,
    # case 2's own 1.21), so the bound is on the pooled frames; measured 1.00
    clean, wrong = [], []
    for seed, n, rate, tau in CASES:
        s = _case(seed, n, rate, tau)
        bad = replace_fixes_with_wrong(s, np.random.default_rng(99), 0.2)
        clean.append(errors_m(s, _run(s)))
        wrong.append(errors_m(bad, _run(bad)))
    ratio = np.median(np.concatenate(wrong)) / np.median(np.concatenate(clean))
    assert ratio <= 1.2, ratio


def test_sigmas_are_honest():
    inside = []
    for seed, tau in zip(range(6), [30.0, 60.0, 120.0] * 2, strict=True):  # the model assumes 60 s
        s = make_sequence(np.random.default_rng(100 + seed), n_frames=150, gps_bias_tau_s=tau)
        inside.append(mahalanobis_2d(s, _run(s)) <= 1.5)
    frac = float(np.mean(np.concatenate(inside)))
    # the synthetic fixes' errors are correlated in time as the pipeline's are; measured 0.70, and 0.52
    # with the back end's correlation model off (fix_error_corr 0), 0.81 with white synthetic fixes
    assert 0.60 <= frac <= 0.78, f"{frac:.2f} of frames within 1.5 sigma (2-D Gaussian: 0.675)"


@pytest.mark.parametrize("rate_hz", [1.6, 10.0])
def test_sigmas_are_honest_at_the_camera_rate(rate_hz):
    """Fix errors correlated over seconds (corr 0.5 e^(-lag/2.5 s), as measured on the pipeline) are worth
    fewer independent fixes the denser they come: at 10 Hz the batch's covariance must count every
    neighbour within a few seconds, not only the nearest. Measured (6 draws, 90 s each): within 1.5 sigma
    0.71 at 1.6 Hz and 0.63 at 10 Hz, no frame beyond 5 sigma; with the correlation ignored 0.52 and 0.21,
    683 frames beyond 5 sigma at 10 Hz."""
    inside, beyond = [], 0
    for seed in range(6):
        s = make_sequence(np.random.default_rng(300 + seed), n_frames=int(90 * rate_hz), rate_hz=rate_hz)
        m = mahalanobis_2d(s, _run(s))
        inside.append(m <= 1.5)
        beyond += int((m > 5).sum())
    frac = float(np.mean(np.concatenate(inside)))
    assert 0.55 <= frac <= 0.80, f"{frac:.2f} of frames within 1.5 sigma"
    assert beyond == 0


def test_gps_bias_states_let_a_few_fixes_correct_the_gps_around_them():
    # no odometry, a burst of good fixes in the middle: only the bias model carries them to other frames
    errs = {True: [], False: []}
    for seed in range(3):
        s = make_sequence(
            np.random.default_rng(200 + seed),
            n_frames=120,
            fix_fraction=0.0,
            with_odometry=False,
            gps_burst_prob=0.0,
        )
        mid = slice(55, 65)
        fixes = []
        for i in range(mid.start, mid.stop, 2):
            fixes.append(
                AbsoluteFix(
                    frame=int(s.frame_ids[i]),
                    t=float(s.frame_t[i]),
                    x=float(s.truth_xy[i, 0]),
                    y=float(s.truth_xy[i, 1]),
                    cov=np.eye(2) * 0.2**2,
                )
            )
        near = np.r_[35:55, 65:85]  # frames without fixes, up to ~20 s from them
        for bias in (True, False):
            est = smooth(s.frame_ids, s.frame_t, s.gps, fixes, [], BackendConfig(gps_bias=bias))
            errs[bias].append(np.median(errors_m(s, est)[near]))
    assert np.mean(errs[True]) < 0.7 * np.mean(errs[False]), errs


def test_converges_from_a_wrong_initial_heading(seq):
    bs = BatchSmoother(BackendConfig())
    bs.build(seq.frame_ids, seq.frame_t, seq.gps, seq.fixes, seq.odometry)
    ref = errors_m(seq, bs.optimize(covariances=False))
    init = bs.initial_values()
    wrong = gtsam.Values()
    for k in init.keys():
        p = init.atPose2(k)
        is_bias = chr(gtsam.Symbol(k).chr()) == "c"
        wrong.insert(k, p if is_bias else gtsam.Pose2(p.x(), p.y(), p.theta() + np.radians(100)))
    err = errors_m(seq, bs.optimize(wrong, covariances=False))
    assert np.median(err) <= np.median(ref) + 0.02
    assert np.percentile(err, 95) <= 1.0


# -- degenerate cases ---------------------------------------------------------------------------------


def test_single_frame():
    s = make_sequence(np.random.default_rng(5), n_frames=1, fix_fraction=1.0, wrong_fraction=0.0)
    gps = [GpsFix(t=float(s.frame_t[0]), x=s.truth_xy[0, 0] + 2.0, y=s.truth_xy[0, 1], sigma_m=3.0)]
    est = smooth(s.frame_ids, s.frame_t, gps, s.fixes, [], BackendConfig())
    assert len(est) == 1
    assert errors_m(s, est)[0] < 0.6
    assert np.sqrt(est[0].cov[2, 2]) > 1.0  # heading: unknown, and it says so
    est = smooth(s.frame_ids, s.frame_t, gps, [], [], BackendConfig())
    assert errors_m(s, est)[0] < 2.5  # GPS only: the fix is 2 m off, the bias prior shrinks it a little


def test_no_gps_but_fixes():
    s = make_sequence(np.random.default_rng(6), n_frames=150)
    err = errors_m(s, _run(s, gps=False))
    assert np.median(err) <= 0.3 and np.percentile(err, 95) <= 1.0


def test_no_fixes_is_gps_plus_odometry():
    s = make_sequence(np.random.default_rng(7), n_frames=150)
    err = errors_m(s, _run(s, fixes=False))
    assert np.median(err) < np.median(s.gps_error_m())


def test_no_odometry_still_uses_fixes_and_gps():
    s = make_sequence(np.random.default_rng(8), n_frames=150)
    est = _run(s, odometry=False)
    err = errors_m(s, est)
    fix_frames = {f.frame for f in s.fixes} - s.wrong_fix_frames
    on_fix = np.array([int(f) in fix_frames for f in s.frame_ids])
    assert np.median(err[on_fix]) <= 0.35  # the fix itself
    assert np.median(err[~on_fix]) < np.median(s.gps_error_m())  # the rest: GPS with its bias learnt
    assert np.all([np.linalg.eigvalsh(e.cov).min() > 0 for e in est])


def test_sixty_second_gps_gap_without_fixes_in_it():
    s = make_sequence(np.random.default_rng(9), n_frames=200, gps_gap_s=(40.0, 60.0))
    in_gap = (s.frame_t - s.frame_t[0] >= 40.0) & (s.frame_t - s.frame_t[0] < 100.0)
    fixes = [f for f in s.fixes if not (40.0 <= f.t - s.frame_t[0] < 100.0)]
    est = smooth(s.frame_ids, s.frame_t, s.gps, fixes, s.odometry, BackendConfig())
    err = errors_m(s, est)
    sig = np.array([np.sqrt(np.trace(e.cov[:2, :2])) for e in est])
    assert np.median(err[~in_gap]) <= 0.3
    assert np.percentile(err[in_gap], 95) < 3.0  # 60 s of odometry bridged from both ends
    assert sig[in_gap].max() > 2 * np.median(sig[~in_gap])  # and the sigmas grow in the gap


def test_stationary_vehicle():
    s = make_sequence(np.random.default_rng(10), n_frames=80, kind="stationary")
    est = _run(s)
    err = errors_m(s, est)
    assert np.median(err) <= 0.3
    assert np.all(np.isfinite([e.yaw for e in est]))


def test_u_turn():
    s = make_sequence(np.random.default_rng(11), n_frames=120, kind="uturn")
    err = errors_m(s, _run(s))
    assert np.median(err) <= 0.3 and np.percentile(err, 95) <= 1.0
    yaw_err = np.abs((np.array([e.yaw for e in _run(s)]) - s.truth_yaw + np.pi) % (2 * np.pi) - np.pi)
    assert np.median(yaw_err) < np.radians(3)


def test_all_fixes_wrong_stays_near_gps_plus_odometry():
    s = make_sequence(np.random.default_rng(12), n_frames=150)
    bad = replace_fixes_with_wrong(s, np.random.default_rng(1), 1.0)
    ref = np.median(errors_m(s, _run(s, fixes=False)))
    got = np.median(errors_m(bad, _run(bad)))
    assert got <= 1.25 * ref + 0.2, (got, ref)


# -- bad input ----------------------------------------------------------------------------------------


def test_bad_input_names_the_field():
    s = make_sequence(np.random.default_rng(13), n_frames=10)
    t = s.frame_t.copy()
    t[4] = t[3]
    with pytest.raises(InputError, match="frame_t"):
        smooth(s.frame_ids, t, s.gps, s.fixes, s.odometry)
    with pytest.raises(InputError, match="frame_i"):
        o = s.odometry[0]
        smooth(s.frame_ids[1:], s.frame_t[1:], s.gps, [], [o])
    with pytest.raises(InputError, match="'frame'"):
        f = AbsoluteFix(frame=999999, t=float(s.frame_t[0]), x=0.0, y=0.0, cov=np.eye(2))
        smooth(s.frame_ids, s.frame_t, s.gps, [f], s.odometry)


def test_keys_do_not_collide():
    assert len({fx.frame_key(0), fx.gps_key(0), fx.bias_key(0)}) == 3


def test_gps_between_frames_is_related_by_the_odometry_not_snapped():
    # near noise-free GPS at 1 Hz on its own clock, frames at 1.6 Hz, 8 m/s: snapping a fix to the nearest
    # frame would be up to ~2.5 m wrong; the node at the fix's time tied by the odometry is exact
    s = make_sequence(
        np.random.default_rng(14),
        n_frames=100,
        gps_bias_sigma_m=1e-3,
        gps_white_sigma_m=0.01,
        gps_burst_prob=0.0,
        fix_fraction=0.0,
        odo_frac=1e-4,
        odo_floor_m=1e-4,
        odo_yaw_sigma_rad=1e-5,
    )
    cfg = BackendConfig(gps_bias=False)
    err = errors_m(s, smooth(s.frame_ids, s.frame_t, s.gps, [], s.odometry, cfg))
    assert np.max(err) < 0.05
    offsets = np.array([np.min(np.abs(s.frame_t - g.t)) for g in s.gps])
    assert np.median(offsets) > 0.1  # the fixes really are off the frame times


def test_estimate_covariances_are_the_world_rotated_marginals():
    s = make_sequence(np.random.default_rng(15), n_frames=40, kind="uturn")
    bs = BatchSmoother(BackendConfig())
    bs.build(s.frame_ids, s.frame_t, s.gps, s.fixes, s.odometry)
    est = bs.optimize()
    marg = gtsam.Marginals(bs.cov_graph, bs.result)
    for i, e in enumerate(est):
        pose = bs.result.atPose2(fx.frame_key(i))
        ref = fx.world_covariance(pose, marg.marginalCovariance(fx.frame_key(i)))
        np.testing.assert_allclose(
            e.cov, ref, rtol=1e-9, atol=1e-12
        )  # (the helper is checked in test_factors)


def test_fix_correlation_widens_the_covariance_but_not_the_solution():
    s = make_sequence(np.random.default_rng(16), n_frames=60)
    runs = {}
    for corr in (0.0, 0.5):
        bs = BatchSmoother(BackendConfig(fix_error_corr=corr))
        bs.build(s.frame_ids, s.frame_t, s.gps, s.fixes, s.odometry)
        runs[corr] = bs.optimize()
    xy0 = np.array([[e.x, e.y] for e in runs[0.0]])
    xy1 = np.array([[e.x, e.y] for e in runs[0.5]])
    np.testing.assert_allclose(xy1, xy0, atol=1e-9)  # the mean weighs each fix by its own covariance
    tr0 = np.array([np.trace(e.cov[:2, :2]) for e in runs[0.0]])
    tr1 = np.array([np.trace(e.cov[:2, :2]) for e in runs[0.5]])
    assert np.all(tr1 >= tr0 * (1 - 1e-9))
    # frames 0.62 s apart, fixes on 34 of 60: a fix next to another has rho = 0.5 exp(-0.62 / 2.5) = 0.39,
    # its variance x 2.3; the fused variance on the fix frames grows by most of that (measured 1.63)
    fixed = {f.frame for f in s.fixes}
    on_fix = np.array([e.frame in fixed for e in runs[0.0]])
    assert np.median(tr1[on_fix] / tr0[on_fix]) > 1.5


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_acceleration_prior_spreads_a_wrong_step_between_two_fixes(seed: int) -> None:
    """A car between two fixes: the pair into the middle frame is weak (sigma 2 m), the pair out of it is
    3 m short with a sigma of 0.5 m (car-suburban seed 32's VO fallbacks). Without a motion model the
    smoother puts the whole 3 m on the weak pair and the middle frame jumps about 3 m ahead; a car cannot
    speed up and brake like that in 1.2 s, and the acceleration prior halves the jump."""
    s = make_sequence(np.random.default_rng([700, seed]), n_frames=80, fix_fraction=1.0, wrong_fraction=0.0)
    odo = {o.frame_j: o for o in s.odometry}
    worst = {False: 0.0, True: 0.0}
    for k in (20, 40, 60):
        mid, nxt = int(s.frame_ids[k]), int(s.frame_ids[k + 1])
        bad = dict(odo)
        bad[mid] = replace(odo[mid], cov=np.diag([4.0, 4.0, np.deg2rad(3.0) ** 2]))
        bad[nxt] = replace(odo[nxt], dx=odo[nxt].dx - 3.0, cov=np.diag([0.25, 0.25, np.deg2rad(1.0) ** 2]))
        fixes = [f for f in s.fixes if f.frame != mid]
        for on in (False, True):
            cfg = BackendConfig(accel_sigma_mps2=2.0 if on else None)
            est = smooth(s.frame_ids, s.frame_t, s.gps, fixes, list(bad.values()), cfg)
            worst[on] = max(worst[on], float(errors_m(s, est)[k]))
    assert worst[False] > 2.5  # the failure is real without the prior (about 3 m)
    assert worst[True] < min(2.0, 0.6 * worst[False])  # 1.4-1.6 m with it


def test_the_acceleration_prior_acts_only_between_close_fixes() -> None:
    """Where only the GPS holds the track the prior would carry a wrong pair's speed on (docs/tuning.md):
    no fixes, no prior; fixes 10 s apart (beyond the 5-s window), none between them; fixes every frame,
    one on every three consecutive frames."""
    s = make_sequence(np.random.default_rng(7), n_frames=40, fix_fraction=1.0, wrong_fraction=0.0)

    def n_priors(fixes: list[AbsoluteFix]) -> int:
        sm = BatchSmoother(BackendConfig(accel_sigma_mps2=2.0))
        b = sm.build(s.frame_ids, s.frame_t, s.gps, fixes, s.odometry)
        return sum(type(spec).__name__ == "AccelSpec" for spec in b.specs)

    t = np.asarray(s.frame_t)
    assert n_priors([]) == 0
    far = [f for f in s.fixes if abs(f.t - t[5]) < 1e-6 or abs(f.t - (t[5] + 10.0)) < 0.4]
    assert len(far) == 2 and n_priors(far) == 0
    assert n_priors(s.fixes) == len(s.frame_ids) - 2
