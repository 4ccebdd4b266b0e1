"""The online estimators held to the GPS (backend.guard): no placeholder positions at the start, no
lock-in the GPS contradicts."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from backend import filter_online
from backend.guard import CONFIRM_S, GATE_CHI2, PERSIST_S, GpsGuard
from backend.synthetic import make_sequence
from fusion.core.config import BackendConfig
from tests.backend.backend_synth import errors_m


def _gps_error_at_frames(seq) -> np.ndarray:
    gt = np.array([g.t for g in seq.gps])
    gx = np.interp(seq.frame_t, gt, [g.x for g in seq.gps])
    gy = np.interp(seq.frame_t, gt, [g.y for g in seq.gps])
    return np.hypot(gx - seq.truth_xy[:, 0], gy - seq.truth_xy[:, 1])


@pytest.mark.parametrize("estimator", ["isam2", "ekf"])
@pytest.mark.parametrize("seed", range(3))
def test_first_frames_are_gps_quality(estimator: str, seed: int) -> None:
    seq = make_sequence(np.random.default_rng(seed), n_frames=80, rate_hz=10.0, fix_fraction=0.0,
                        gps_burst_prob=0.0)
    est, _ = filter_online(seq.frame_ids, seq.frame_t, seq.gps, [], seq.odometry, BackendConfig(),
                           estimator=estimator)
    first_gps = min(g.t for g in seq.gps)
    started = seq.frame_t >= first_gps
    sig = np.array([math.sqrt(max(e.cov[0, 0], e.cov[1, 1])) for e in est])
    assert sig[started].max() < 50.0  # never the 100-m placeholder once a fix has arrived
    e = errors_m(seq, est)
    # the first second, before a velocity is known, within the GPS error plus the distance driven (<= 10 m/s)
    head = started & (seq.frame_t < first_gps + 1.0)
    assert np.all(e[head] <= _gps_error_at_frames(seq)[head] + 10.0 * (seq.frame_t[head] - first_gps) + 2.0)
    # no jump beyond the gate between consecutive frames' estimates, in their own sigmas
    for a, b in zip(est[:-1], est[1:], strict=True):
        if a.t < first_gps:
            continue
        moved = np.hypot(b.x - a.x, b.y - a.y)
        assert moved <= 8.0 * (b.t - a.t) + 3.0 * math.sqrt(GATE_CHI2 / 2) * max(sig.min(), 1.0) + 1.0


def test_lock_in_on_wrong_fixes_falls_back_to_gps() -> None:
    """Eight consecutive fixes 25 m off that agree with each other: the causal estimate follows them; once
    the GPS has contradicted it for longer than a burst (PERSIST_S), the guard hands out the GPS estimate
    and the history is solved again."""
    seq = make_sequence(np.random.default_rng(4), n_frames=120, fix_fraction=0.0, gps_burst_prob=0.0)
    fixes = []
    truth = {int(f): xy for f, xy in zip(seq.frame_ids, seq.truth_xy, strict=True)}
    for k in range(40, 48):
        f = int(seq.frame_ids[k])
        xy = truth[f] + np.array([25.0, 0.0])
        fixes.append(replace(_fix(seq, k), x=float(xy[0]), y=float(xy[1])))
    est, _ = filter_online(seq.frame_ids, seq.frame_t, seq.gps, fixes, seq.odometry, BackendConfig())
    e = errors_m(seq, est)
    g = _gps_error_at_frames(seq)
    late = seq.frame_t >= seq.frame_t[40] + PERSIST_S + 1.0
    assert np.all(e[late] <= np.maximum(2.0 * g[late], 3.0) + 6.0)
    assert np.median(e[late]) <= np.median(g[late]) + 1.0


def _fix(seq, k: int):
    from fusion.core.types import AbsoluteFix

    f = int(seq.frame_ids[k])
    return AbsoluteFix(frame=f, t=float(seq.frame_t[k]), x=float(seq.truth_xy[k, 0]), y=float(seq.truth_xy[k, 1]),
                       cov=np.diag([0.04, 0.04]))


def test_guard_passes_a_good_estimate_through() -> None:
    seq = make_sequence(np.random.default_rng(5), n_frames=100)
    cfg = BackendConfig()
    est_plain, _ = filter_online(seq.frame_ids, seq.frame_t, seq.gps, seq.fixes, seq.odometry, cfg)
    assert np.median(errors_m(seq, est_plain)) < 0.5  # the fixes carry it: the guard does not interfere

    class Fixed:
        def __init__(self) -> None:
            self.calls = 0

        def add_gps(self, g) -> None: ...

        def add_fix(self, f) -> None: ...

        def add_frame(self, frame, t, odo):
            from fusion.core.types import Estimate

            self.calls += 1
            return Estimate(frame, t, 0.0, 0.0, 0.0, np.eye(3) * 1e4)

    guard = GpsGuard(Fixed(), cfg)
    for g in seq.gps[:3]:
        guard.add_gps(g)
    e = guard.add_frame(int(seq.frame_ids[0]), float(seq.gps[2].t), None)
    assert (e.x, e.y) == (seq.gps[2].x, seq.gps[2].y)  # the placeholder replaced by the GPS
    assert guard.n_gps_frames == 1


@pytest.mark.parametrize("estimator", ["isam2", "ekf"])
def test_a_first_lock_on_aliased_fixes_is_not_trusted_until_confirmed(estimator: str) -> None:
    """The first three fixes of a run, 1.2 s apart and 9 m off in one direction (an aliased view stays
    aliased): they agree with each other and with the GPS's 3-m bias model, so the estimator locks on
    them. No later fix confirms them through the odometry (backend.guard: CONFIRM_S), so the output stays
    the GPS estimate until two right fixes further apart confirm each other (simulator car-open seed 3:
    40 frames 6-9 m off, where the GPS was 2-3 m off)."""
    seq = make_sequence(np.random.default_rng(7), n_frames=120, fix_fraction=0.0, gps_burst_prob=0.0,
                        gps_white_sigma_m=0.5)  # a receiver's filtered output (the causal GPS estimate's own error)
    wrong = [replace(_fix(seq, k), x=float(seq.truth_xy[k, 0] + 9.0 * math.cos(0.7)),
                     y=float(seq.truth_xy[k, 1] + 9.0 * math.sin(0.7))) for k in (10, 11, 12)]
    right = [_fix(seq, k) for k in range(60, 120, 4)]
    est, _ = filter_online(seq.frame_ids, seq.frame_t, seq.gps, wrong + right, seq.odometry, BackendConfig(),
                           estimator=estimator)
    e = errors_m(seq, est)
    g = _gps_error_at_frames(seq)
    started = seq.frame_t >= min(x.t for x in seq.gps)
    assert np.all(e[started] <= np.maximum(2.0 * g[started], 3.0))
    # the right fixes confirm each other and are then used
    late = seq.frame_t >= seq.frame_t[60] + 2 * CONFIRM_S
    assert np.median(e[late]) < 0.5


@pytest.mark.parametrize("burst", [False, True])
def test_an_estimate_that_leaves_a_smooth_gps_is_dropped_sooner_than_for_a_burst(burst: bool) -> None:
    """A trusted estimate runs off at 3 m/s (a wrong scale carried on by the odometry) from a GPS driving
    straight at 10 m/s. Where the GPS itself does not jump, that is no multipath burst: the guard hands
    out the GPS once the estimate has been outside the gate for PERSIST_SMOOTH_S; where the GPS jumps 15 m
    at the same time (a burst), it waits PERSIST_S (simulator car-canyon seed 5: 25 m off for 10 s)."""
    from backend.guard import PERSIST_SMOOTH_S
    from fusion.core.types import Estimate, GpsFix

    class RunsOff:
        def add_gps(self, g) -> None: ...

        def add_fix(self, f) -> None: ...

        def add_frame(self, frame, t, odo):
            off = max(0.0, t - 10.0) * 3.0  # leaves the truth at t = 10 s
            return Estimate(frame, t, 10.0 * t - off, 0.0, 0.0, np.diag([0.25, 0.25, 1e-4]))

    guard = GpsGuard(RunsOff(), BackendConfig())
    left = None
    for k in range(0, 400):
        t = 0.1 * k
        if k % 10 == 0:
            jump = 15.0 if burst and 12.0 <= t < 20.0 else 0.0
            guard.add_gps(GpsFix(t, 10.0 * t, jump, 3.0))
        e = guard.add_frame(k, t, None)
        if left is None and abs(e.x - 10.0 * t) < 1e-6 and e.y in (0.0, 15.0) and t > 10.0:
            left = t  # the GPS estimate handed out: on the GPS's track
    assert left is not None
    # the estimate leaves the gate (GPS sigma 3 m, the estimate's 0.5 m, up to 1 s of the GPS's
    # extrapolation at 1.5 m/s) at 3 m/s
    outside_from = 10.0 + math.sqrt(GATE_CHI2 * (9.0 + 0.25 + 1.5**2)) / 3.0
    if burst:
        assert left >= 10.0 + PERSIST_S
    else:
        assert left <= outside_from + PERSIST_SMOOTH_S + 1.5
        assert left < outside_from + PERSIST_S - 5.0


def test_a_wrong_speed_between_fixes_gives_way_to_the_gps_at_once() -> None:
    """car-canyon seed 5 online (tests/data/screen/car-canyon-5, with the visual fixes of ``skyfix filter``):
    a VO pair 5 m short with a sigma of 0.4 m, its speed carried on by the constant-speed guess. The
    estimator, locked on the fixes, refused the next fix and ran up to 29 m off where the GPS was 5-7 m
    off, for 4 s, until the absolute gate's persistence gave way. Its displacement over 3 s is not the
    GPS's (whose bias cancels in a difference): no frame beyond max(2 x the GPS's error, 3 m)."""
    from pathlib import Path

    from backend import guard
    from fusion.core.types import GpsFix
    from fusion.io.csvtable import read_csv
    from fusion.io.run import read_fixes_csv, read_odometry_csv

    root = Path(__file__).resolve().parents[1] / "data" / "screen" / "car-canyon-5"
    g, tr = read_csv(root / "gps.csv"), read_csv(root / "truth.csv")
    gps = [GpsFix(float(t), float(x), float(y), float(s))
           for t, x, y, s in zip(g.floats("t"), g.floats("x"), g.floats("y"), g.floats("sigma_m"), strict=True)]
    ids, t = tr.ints("frame"), tr.floats("t")
    fixes = [r.fix for r in read_fixes_csv(root / "fixes.csv") if r.fix is not None]
    odo = read_odometry_csv(root / "odometry.csv")
    gx, gy = (np.interp(t, g.floats("t"), g.floats(c)) for c in ("x", "y"))
    e_gps = np.hypot(gx - tr.floats("x"), gy - tr.floats("y"))

    def beyond() -> int:
        est, _ = filter_online(ids, t, gps, fixes, odo, BackendConfig())
        e = np.hypot(np.array([q.x for q in est]) - tr.floats("x"), np.array([q.y for q in est]) - tr.floats("y"))
        return int(np.sum(e > np.maximum(2.0 * e_gps, 3.0)))

    assert beyond() == 0
    with pytest.MonkeyPatch.context() as mp:  # without the displacement test: the frames that ran off
        mp.setattr(guard, "MOVE_CHI2", math.inf)
        assert beyond() >= 5
