"""A pair without odometry moves as the GPS's velocity says (backend.motion_prior)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from backend_synth import errors_m

from backend.batch import smooth
from backend.motion_prior import FLOOR_M, REL, GpsVelocity, causal_prior
from backend.synthetic import make_sequence
from fusion.core.config import BackendConfig
from fusion.core.types import GpsFix


def _track(speed: float, n: int = 12, white: float = 0.5, seed: int = 0, bias=(3.0, -2.0)) -> list[GpsFix]:
    """GPS at 1 Hz along x at ``speed`` m/s, with a constant bias and white noise."""
    rng = np.random.default_rng(seed)
    return [GpsFix(float(k), speed * k + bias[0] + rng.normal(0, white), bias[1] + rng.normal(0, white), 3.0)
            for k in range(n)]


def test_the_step_is_the_gps_speed_times_the_interval():
    v = GpsVelocity(_track(10.0))
    step, cov = v.prior(4.2, 4.825, 0.5)
    assert abs(step.x() - 6.25) < 0.6  # 10 m/s over 0.625 s; 0.5 m of white noise over a 3-s fit
    assert step.y() == 0.0 and step.theta() == 0.0
    s = FLOOR_M + REL * step.x()
    assert np.allclose(np.diag(cov), [s * s, s * s, 0.25])


def test_no_step_from_too_few_fixes_or_a_jump():
    assert GpsVelocity(_track(10.0)[:1]).prior(0.2, 0.8, 0.5) is None  # one fix in the window
    g = _track(10.0, white=0.0)
    g[5] = GpsFix(5.0, g[5].x + 15.0, g[5].y, 3.0)  # a multipath jump inside the window
    assert GpsVelocity(g).prior(4.6, 5.2, 0.5) is None
    assert GpsVelocity(_track(90.0)).prior(4.2, 4.8, 0.5) is None  # no vehicle is that fast


def test_the_causal_step_uses_the_past_only():
    g = _track(8.0)
    past = [f for f in g if f.t <= 6.0]
    a = causal_prior(past, 5.4, 6.0, 0.5)
    changed = past + [GpsFix(7.0, 500.0, 500.0, 3.0)]  # a later fix, wild: not seen by the causal step
    b = causal_prior([f for f in changed if f.t <= 6.0], 5.4, 6.0, 0.5)
    assert a is not None and b is not None
    assert abs(a[0].x() - b[0].x()) < 1e-12
    assert abs(a[0].x() - 8.0 * 0.6) < 0.6


def test_a_start_without_odometry_or_fixes_is_not_pulled_off_the_gps():
    # a car at 10 m/s and 1.6 Hz on a featureless road: the first 12 frames have no odometry and no visual
    # fix. The zero-motion prior put the first frame, which has no GPS fix of its own, onto its neighbour
    # 6 m ahead (measured, same seeds: up to 3.1 m worse than the GPS there); the GPS's velocity keeps the
    # whole stretch within 1.5 m of the GPS's own error.
    worst = []
    for seed in range(12):
        s = make_sequence(np.random.default_rng([500 + seed, 0]), n_frames=100, rate_hz=1.6, speed_mps=10.0,
                          wrong_fraction=0.0, gps_burst_prob=0.0)
        first = {int(f) for f in s.frame_ids[:12]}
        s = replace(s, odometry=[o for o in s.odometry if o.frame_j not in first],
                    fixes=[f for f in s.fixes if f.frame not in first])
        gt = np.array([g.t for g in s.gps])
        gxy = np.column_stack([np.interp(s.frame_t, gt, [g.x for g in s.gps]),
                               np.interp(s.frame_t, gt, [g.y for g in s.gps])])
        e_gps = np.hypot(*(gxy - s.truth_xy).T)
        e = errors_m(s, smooth(s.frame_ids, s.frame_t, s.gps, s.fixes, s.odometry, BackendConfig()))
        worst.append(float(np.max(e[:12] - e_gps[:12])))
    assert max(worst) <= 2.0, np.round(worst, 2)


def test_gps_fixes_just_outside_the_frames_are_tied_to_the_end_frames():
    # frames at 0, 0.6, 1.2 s moving 6 m each along x; GPS only just before the first frame and just after
    # the last (within one interval): both are used, through the end intervals' motion, extrapolated
    from fusion.core.types import OdometryDelta

    ids, t = np.array([1, 2, 3]), np.array([0.0, 0.6, 1.2])
    odo = [OdometryDelta(i, i + 1, 6.0, 0.0, 0.0, np.diag([1e-4, 1e-4, 1e-6])) for i in (1, 2)]
    gps = [GpsFix(-0.3, 690_000.0 - 3.0, 5_336_000.0, 0.5), GpsFix(1.5, 690_000.0 + 15.0, 5_336_000.0, 0.5),
           GpsFix(-2.0, 690_000.0 + 40.0, 5_336_000.0, 0.5)]  # 2 s before: beyond one interval, not used
    cfg = BackendConfig(gps_bias=False, integrity=False)
    est = smooth(ids, t, gps, [], odo, cfg)
    x = np.array([e.x for e in est]) - 690_000.0
    assert np.allclose(x, [0.0, 6.0, 12.0], atol=1e-3), x
    assert all(np.sqrt(e.cov[0, 0]) < 1.0 for e in est)
