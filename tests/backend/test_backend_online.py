"""Causal estimation (iSAM2, fixed-lag, EKF) on synthetic set-like data."""

from __future__ import annotations

import numpy as np
import pytest
from backend_synth import errors_m, mahalanobis_2d

from backend import EkfFilter, OnlineSmoother, filter_online
from backend.synthetic import make_sequence
from fusion.core.config import BackendConfig, OnlineConfig
from fusion.core.errors import InputError, SkyfixError

ESTIMATORS = ["isam2", "ekf"]


def _setlike(seed: int, n: int = 150):
    for k in range(20):
        s = make_sequence(np.random.default_rng([seed, k]), n_frames=n)
        if 3.0 <= s.gps_error_m().mean() <= 7.0:
            return s
    raise AssertionError("no set-like draw")


def _run(s, estimator, online=None, **kw):
    args = dict(gps=s.gps, fixes=s.fixes, odometry=s.odometry)
    args.update(kw)
    return filter_online(
        s.frame_ids,
        s.frame_t,
        args["gps"],
        args["fixes"],
        args["odometry"],
        BackendConfig(),
        estimator,
        online,
    )


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("seed", [0, 1, 2, 7])  # 7: the EKF once diverged there (early wrong fix)
def test_online_accuracy_and_latency_record(estimator, seed):
    s = _setlike(seed)
    est, lat = _run(s, estimator)
    err = errors_m(s, est)
    assert np.median(err) <= 0.6
    assert lat.shape == (len(s.frame_ids),) and np.all(lat > 0)


def test_fixed_lag_matches_isam2_accuracy():
    s = _setlike(3, 150)
    full = np.median(errors_m(s, _run(s, "isam2")[0]))
    lag = np.median(errors_m(s, _run(s, "isam2", OnlineConfig(lag_s=15.0))[0]))
    assert lag <= 0.6 and lag <= full + 0.1


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_causal_future_measurements_do_not_change_the_past(estimator):
    s = _setlike(4, 80)
    est_a, _ = _run(s, estimator)
    k = 40
    t_k = s.frame_t[k]
    later_gps = [g if g.t <= t_k else type(g)(t=g.t, x=g.x + 50.0, y=g.y, sigma_m=g.sigma_m) for g in s.gps]
    later_fixes = [f for f in s.fixes if f.t <= t_k]
    est_b, _ = _run(s, estimator, gps=later_gps, fixes=later_fixes)
    np.testing.assert_allclose([e.x for e in est_a[: k + 1]], [e.x for e in est_b[: k + 1]], atol=1e-9)
    assert np.linalg.norm(est_a[-1].xy - est_b[-1].xy) > 0.1  # and the future ones did change


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_online_sigmas_are_roughly_honest(estimator):
    inside = np.concatenate(
        [mahalanobis_2d(s, _run(s, estimator)[0]) <= 1.5 for s in (_setlike(10 + i) for i in range(4))]
    )
    assert 0.5 <= inside.mean() <= 0.9


@pytest.mark.parametrize("cls", [OnlineSmoother, EkfFilter])
def test_no_jump_when_a_fix_enters_after_a_gap(cls):
    # fixes only before frame 60 and from frame 100: the estimate at 100 with and without its fix
    moves = []
    for seed in range(3):
        s = _setlike(20 + seed, 130)
        keep = [
            f for f in s.fixes if not (60 <= (f.frame - 100) // 2 < 100) and f.frame not in s.wrong_fix_frames
        ]
        gap_end = next(f for f in keep if (f.frame - 100) // 2 >= 100)
        i_end = int(np.flatnonzero(s.frame_ids == gap_end.frame)[0])
        chain = {o.frame_j: o for o in s.odometry}
        pair = []
        for with_fix in (False, True):
            m = cls(BackendConfig())
            gi = 0
            for i in range(i_end + 1):
                while gi < len(s.gps) and s.gps[gi].t <= s.frame_t[i]:
                    m.add_gps(s.gps[gi])
                    gi += 1
                for f in keep:
                    if f.frame == s.frame_ids[i] and (with_fix or i != i_end):
                        m.add_fix(f)
                e = m.add_frame(int(s.frame_ids[i]), float(s.frame_t[i]), chain.get(int(s.frame_ids[i])))
            pair.append(e)
        before, after = pair
        r = after.xy - before.xy
        moves.append(float(np.sqrt(r @ np.linalg.solve(before.cov[:2, :2], r))))
        assert np.linalg.norm(after.xy - s.truth_xy[i_end]) < 0.6  # the fix was used
    assert max(moves) <= 3.0, moves


def test_unknown_estimator_lists_the_supported():
    s = make_sequence(np.random.default_rng(0), n_frames=3)
    with pytest.raises(SkyfixError, match="isam2"):
        filter_online(s.frame_ids, s.frame_t, s.gps, s.fixes, s.odometry, None, "ukf")


@pytest.mark.parametrize("cls", [OnlineSmoother, EkfFilter])
def test_odometry_of_another_frame_pair_is_not_applied(cls):
    s = make_sequence(np.random.default_rng(40), n_frames=20)
    m = cls(BackendConfig())
    chain = {o.frame_j: o for o in s.odometry}
    for i in range(len(s.frame_ids)):
        for g in s.gps:
            if s.frame_t[i - 1 if i else 0] < g.t <= s.frame_t[i] or (i == 0 and g.t <= s.frame_t[0]):
                m.add_gps(g)
        odo = chain.get(int(s.frame_ids[i]))
        if i == 10:  # a delta from two frames back (the front end skipped one)
            odo = type(odo)(
                frame_i=int(s.frame_ids[8]),
                frame_j=int(s.frame_ids[10]),
                dx=1.0,
                dy=0.0,
                dyaw=0.0,
                cov=np.eye(3) * 0.01,
            )
        m.add_frame(int(s.frame_ids[i]), float(s.frame_t[i]), odo)
    assert m.n_odometry_unmatched == 1
    with pytest.raises(InputError, match="'t'"):
        m.add_frame(99999, float(s.frame_t[-1]), None)


def test_smoothed_estimate_of_a_past_frame_and_the_lag_window():
    s = _setlike(41, 60)
    chain = {o.frame_j: o for o in s.odometry}
    full, lagged = OnlineSmoother(BackendConfig()), OnlineSmoother(BackendConfig(), OnlineConfig(lag_s=5.0))
    filtered = []
    for m in (full, lagged):
        gi = 0
        for i in range(len(s.frame_ids)):
            while gi < len(s.gps) and s.gps[gi].t <= s.frame_t[i]:
                m.add_gps(s.gps[gi])
                gi += 1
            for f in s.fixes:
                if f.frame == s.frame_ids[i]:
                    m.add_fix(f)
            e = m.add_frame(int(s.frame_ids[i]), float(s.frame_t[i]), chain.get(int(s.frame_ids[i])))
            if m is full and i == 10:
                filtered.append(e)
    smoothed = full.estimate(int(s.frame_ids[10]))  # later measurements shrink a past frame's sigma
    assert np.trace(smoothed.cov[:2, :2]) < np.trace(filtered[0].cov[:2, :2])
    with pytest.raises(SkyfixError, match="lag"):
        lagged.estimate(int(s.frame_ids[10]))


def test_relocalize_recovers_from_an_early_wrong_lock():
    """Two early fixes agree on a wrong position (2 m off, small sigmas): the estimate locks onto them
    and the gate then rejects the right fixes that follow. Handing those to ``relocalize`` solves the
    history again: the batch keeps the three that agree with each other and the odometry, and the
    estimate returns to the truth."""
    from fusion.core.types import AbsoluteFix

    s = _setlike(3, 50)
    chain = {o.frame_j: o for o in s.odometry}
    m = OnlineSmoother(BackendConfig())
    gi, held = 0, []
    off = np.array([2.0, 0.0])
    for i in range(37):
        while gi < len(s.gps) and s.gps[gi].t <= s.frame_t[i]:
            m.add_gps(s.gps[gi])
            gi += 1
        f, t = int(s.frame_ids[i]), float(s.frame_t[i])
        cov = np.diag([0.15**2, 0.15**2])
        if i in (30, 31):
            m.add_fix(AbsoluteFix(f, t, *(s.truth_xy[i] + off), cov))
        right = AbsoluteFix(f, t, *s.truth_xy[i], cov) if i in (33, 34, 35) else None
        if right is not None:
            m.add_fix(right)
            held.append(right)
        e = m.add_frame(f, t, chain.get(f))
        assert i < 30 or not m._bootstrapping  # the lock-in is the incremental solver's, after its bootstrap
    assert np.linalg.norm(e.xy - s.truth_xy[36]) > 1.2  # locked onto the wrong pair
    assert m.n_fixes_rejected >= 3  # ... and the gate refused the right ones
    assert m.relocalize(held) == 3
    assert np.linalg.norm(m.estimate(int(s.frame_ids[36])).xy - s.truth_xy[36]) < 0.5
