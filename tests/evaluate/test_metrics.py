"""Properties of association, alignment, ATE, RPE and recall, and their degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fusion.core.errors import SkyfixError
from fusion.evaluate import align, associate, ate, evaluate, recall, rpe
from fusion.io.trajectory import Trajectory


def _drive(n: int = 50, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(rng.normal(0, 0.1, n))
    x = np.cumsum(np.cos(yaw))
    y = np.cumsum(np.sin(yaw))
    return Trajectory.from_xy_yaw(100.0 + np.arange(n) * 0.5, x, y, yaw)


@pytest.mark.parametrize("kind", ["none", "se2", "se3", "sim3"])
def test_identical_trajectories_give_exactly_zero(kind: str) -> None:
    tr = _drive()
    res = ate(tr, tr, align=kind, dims=2)
    assert res.rmse == 0.0 and res.stats.max == 0.0
    r = rpe(tr, tr, delta=1, align=kind)
    assert r.translation.max == 0.0 and r.rotation is not None and r.rotation.max == 0.0


def test_known_offset_and_rotation_are_recovered() -> None:
    tr = _drive()
    a = 0.3
    R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    xy = tr.xy @ R.T + np.array([5.0, -2.0])
    moved = Trajectory.from_xy_yaw(tr.t, xy[:, 0], xy[:, 1], tr.yaw + a)
    none = ate(moved, tr, align="none")
    assert none.stats.min > 1.0  # a rigid motion of 5 m moves every pose
    for kind in ("se2", "se3", "sim3"):
        res = ate(moved, tr, align=kind)
        assert res.stats.max < 1e-9, kind
        assert abs(res.alignment.yaw_rad + a) < 1e-9, kind
    assert abs(ate(moved, tr, align="sim3").alignment.scale - 1.0) < 1e-9
    # a rigid motion leaves the RPE at zero
    r = rpe(moved, tr, delta=3)
    assert r.translation.max < 1e-9


def test_sim3_recovers_scale() -> None:
    tr = _drive()
    big = Trajectory(tr.t, tr.xyz * 2.5, tr.quat_wxyz)
    res = ate(big, tr, align="sim3")
    assert abs(res.alignment.scale - 0.4) < 1e-12 and res.stats.max < 1e-9
    assert ate(big, tr, align="se3").rmse > 1.0


def test_ate_errors_are_distances_in_metres() -> None:
    tr = _drive()
    shifted = Trajectory(tr.t, tr.xyz + np.array([3.0, 4.0, 12.0]), tr.quat_wxyz)
    assert np.allclose(ate(shifted, tr, dims=2).errors_m, 5.0, atol=1e-12)
    assert np.allclose(ate(shifted, tr, dims=3).errors_m, 13.0, atol=1e-12)


def test_too_few_poses_raise() -> None:
    tr = _drive(2)
    with pytest.raises(SkyfixError, match="at least 3"):
        ate(tr, tr, align="se3")
    with pytest.raises(SkyfixError, match="at least 3"):
        ate(tr, tr, align="sim3")
    assert ate(tr, tr, align="se2").stats.max < 1e-12
    one = _drive(1)
    with pytest.raises(SkyfixError, match="at least 2"):
        ate(one, one, align="se2")
    assert ate(one, one, align="none").rmse == 0.0
    with pytest.raises(SkyfixError, match="at least 2"):
        rpe(one, one)


def test_collinear_poses_are_degenerate_for_se3() -> None:
    t = np.arange(10.0)
    line = Trajectory.from_xy_yaw(t, t, 2 * t, np.zeros(10))
    with pytest.raises(SkyfixError, match="collinear"):
        ate(line, line, align="se3")
    # in the plane a line fixes the rotation: se2 is fine
    assert ate(line, line, align="se2").stats.max < 1e-9
    same = Trajectory.from_xy_yaw(t, np.ones(10), np.ones(10), np.zeros(10))
    with pytest.raises(SkyfixError, match="coincident"):
        ate(same, same, align="se2")


def test_no_overlap_in_time_raises() -> None:
    tr = _drive()
    later = Trajectory(tr.t + 1000.0, tr.xyz, tr.quat_wxyz)
    with pytest.raises(SkyfixError, match="no poses associate"):
        ate(later, tr)


def test_association_nearest_within_max_dt() -> None:
    ref = Trajectory.from_xy_yaw(np.array([0.0, 1.0, 2.0, 3.0]), np.zeros(4), np.zeros(4))
    est = Trajectory.from_xy_yaw(np.array([0.02, 0.5, 0.98, 2.2, 2.96, 3.04, 7.0]), np.zeros(7), np.zeros(7))
    a = associate(est, ref, max_dt_s=0.05)
    # the shorter (ref) is iterated: each reference pose takes its nearest estimate within 0.05 s
    assert list(a.ref_idx) == [0, 1, 3] and list(a.est_idx) == [0, 2, 4]
    assert np.allclose(a.dt_s, [0.02, -0.02, -0.04])


def test_kitti_style_index_association() -> None:
    tr = _drive(10)
    idx = Trajectory(np.arange(8.0), tr.xyz[:8], tr.quat_wxyz[:8], t_is_index=True)
    a = associate(idx, tr, max_dt_s=0.0)
    assert a.by_index and len(a) == 8 and list(a.ref_idx) == list(range(8))


def test_rpe_without_orientation_uses_displacements() -> None:
    tr = _drive()
    pos = Trajectory(tr.t, tr.xyz)
    bent = Trajectory(tr.t, tr.xyz + np.column_stack([np.arange(len(tr)) * 0.1, np.zeros(len(tr)), np.zeros(len(tr))]))
    r = rpe(bent, pos, delta=1)
    assert r.mode == "displacement" and r.rotation is None
    assert np.allclose(r.translation_errors_m, 0.1, atol=1e-12)


def test_rpe_in_metres_pairs_span_the_distance() -> None:
    tr = _drive(80)
    r = rpe(tr, tr, delta=5.0, unit="m", pairs_from="reference")
    steps = np.linalg.norm(np.diff(tr.xyz, axis=0), axis=1)
    cum = np.concatenate([[0], np.cumsum(steps)])
    spans = cum[r.pairs[:, 1]] - cum[r.pairs[:, 0]]
    assert np.all(spans >= 5.0) and np.all(spans < 5.0 + steps.max() + 1e-9)


def test_recall_counts_missing_as_not_recalled() -> None:
    e = np.array([0.1, 0.6, 1.5, 3.0, 10.0, np.nan, np.nan, np.nan])
    r = recall(e)
    assert r == {0.5: 1 / 8, 1.0: 2 / 8, 2.0: 3 / 8, 5.0: 4 / 8}
    assert recall(np.array([1.0]), thresholds=(1.0,)) == {1.0: 1.0}  # at the threshold counts


def test_json_carries_units_alignment_and_count() -> None:
    tr = _drive()
    res = evaluate(Trajectory(tr.t, tr.xyz + 1.0, tr.quat_wxyz), tr, align="none")
    js = res.to_json()
    assert js["ate"]["rmse"] == {"value": pytest.approx(math.sqrt(2)), "unit": "m"}
    assert js["ate"]["alignment"] == "none" and js["ate"]["n_poses"] == len(tr)
    assert js["recall"]["2m"] == {"value": 100.0, "unit": "%"} and js["recall"]["1m"]["value"] == 0.0
    text = res.to_text()
    assert "alignment none" in text and f"{len(tr)} associated poses" in text


def test_align_rejects_unknown_kind() -> None:
    with pytest.raises(SkyfixError, match="se2"):
        align(np.zeros((3, 3)), np.zeros((3, 3)), "affine")


def test_interpolated_reference_on_another_clock() -> None:
    """A 1 Hz reference on a straight, constant-speed line; a 10 Hz estimate exactly on it."""
    tr = np.arange(0.0, 11.0)
    ref = Trajectory.from_xy_yaw(tr, 3.0 * tr, -1.0 * tr, np.linspace(0.0, 1.0, len(tr)))
    te = np.arange(0.0, 10.001, 0.1)
    est = Trajectory.from_xy_yaw(te, 3.0 * te, -1.0 * te, np.linspace(0.0, 1.0, len(te)))
    res = ate(est, ref, interpolate=True)
    assert res.n_poses == len(te) and res.stats.max < 1e-9
    assert res.to_json()["associated_by"] == "interpolated"
    # nearest-time association (evo's rule) keeps one estimate pose per reference pose: 11, not 101
    near = ate(est, ref, max_dt_s=0.05)
    assert near.n_poses == len(tr)
    r = rpe(est, ref, interpolate=True)
    assert r.translation.max < 1e-9 and r.rotation is not None and r.rotation.max < 1e-9  # slerp of a linear yaw


def test_interpolation_skips_gaps_and_the_outside() -> None:
    tr = np.array([0.0, 1.0, 2.0, 7.0, 8.0])
    ref = Trajectory.from_xy_yaw(tr, tr, np.zeros(5))
    est = Trajectory.from_xy_yaw(np.array([-0.5, 0.5, 1.5, 3.0, 7.0, 7.5, 9.0]), np.zeros(7), np.zeros(7))
    res = ate(est, ref, interpolate=True, max_gap_s=1.5)
    assert list(res.association.est_idx) == [1, 2, 4, 5]  # not before/after the span, not inside the 5 s gap
    assert np.allclose(res.errors_m, [0.5, 1.5, 7.0, 7.5])
    kitti = Trajectory(np.arange(3.0), np.zeros((3, 3)), t_is_index=True)
    with pytest.raises(SkyfixError, match="KITTI"):
        ate(kitti, ref, interpolate=True)


def test_index_pairing_of_unequal_lengths_is_noted() -> None:
    tr = _drive(10)
    idx = Trajectory(np.arange(8.0), tr.xyz[:8], tr.quat_wxyz[:8], t_is_index=True)
    res = evaluate(idx, tr)
    assert res.ate.n_poses == 8 and res.ate.rmse == 0.0
    assert any("first 8 poses" in n for n in res.notes) and "note: paired by index" in res.to_text()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(0.2, 5.0), kind=st.sampled_from(["se3", "sim3"]))
def test_alignment_recovers_any_similarity(seed: int, scale: float, kind: str) -> None:
    rng = np.random.default_rng(seed)
    p = rng.normal(0, 20, (12, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))  # a proper rotation
    t = rng.normal(0, 1000, 3)
    s = scale if kind == "sim3" else 1.0
    ref = s * p @ R.T + t
    al = align(p, ref, kind)
    assert np.max(np.abs(al.apply(p) - ref)) < 1e-6
    # the estimate maps onto the reference: the recovered R, t, s are the ones applied
    assert np.allclose(al.R, R, atol=1e-9) and abs(al.scale - s) < 1e-9


def test_sigma_errors_are_the_mahalanobis_distance_of_each_pose() -> None:
    from fusion.evaluate import sigma_errors

    cov = np.array([[[9.0, 0.0], [0.0, 1.0]]] * 3)
    e = np.array([[3.0, 0.0], [0.0, 2.0], [3.0, 1.0]])
    np.testing.assert_allclose(sigma_errors(e, cov), [1.0, 2.0, np.sqrt(2.0)], rtol=1e-12)
    # invariant under a rotation of both the error and its covariance
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    np.testing.assert_allclose(sigma_errors(e @ R.T, R @ cov @ R.T), sigma_errors(e, cov), rtol=1e-12)
