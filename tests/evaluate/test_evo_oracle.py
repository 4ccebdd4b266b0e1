"""fusion.evaluate against evo (the field's reference implementation) on the same TUM files."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from fusion.evaluate import align, ate, evaluate_files, rpe
from fusion.io.trajectory import Trajectory, quat_from_yaw, read_tum, write_tum

evo_traj = pytest.importorskip("evo.core.trajectory")
from evo.core import metrics, sync  # noqa: E402
from evo.core.metrics import PoseRelation  # noqa: E402


def _truth(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A curvy 3-D drive at 10 Hz: t (n,), xyz (n, 3) m, yaw (n,) rad."""
    t = 1.7e9 + np.arange(n) * 0.1
    yaw = np.cumsum(rng.normal(0, 0.03, n)) + 0.4
    step = 1.0 + 0.2 * np.sin(np.arange(n) / 17)
    x = 690000 + np.cumsum(step * np.cos(yaw))
    y = 5335000 + np.cumsum(step * np.sin(yaw))
    z = 0.5 * np.sin(np.arange(n) / 23)
    return t, np.column_stack([x, y, z]), yaw


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    rng = np.random.default_rng(7)
    t, xyz, yaw = _truth(300, rng)
    ref = Trajectory(t, xyz, quat_from_yaw(yaw))
    # the estimate: rotated by 20 deg, shifted, scaled by 1.05, noisy, on a clock 3 ms off, noisy heading
    a = np.deg2rad(20.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    c = xyz.mean(axis=0)
    p = 1.05 * (xyz - c) @ R.T + c + np.array([12.0, -7.0, 0.3]) + rng.normal(0, 0.3, xyz.shape)
    est = Trajectory(t + 0.003, p, quat_from_yaw(yaw + a + rng.normal(0, 0.02, len(t))))
    d = tmp_path_factory.mktemp("evo")
    write_tum(d / "ref.tum", ref)
    write_tum(d / "est.tum", est)
    return d / "est.tum", d / "ref.tum"


def _evo_pair(est_path: Path, ref_path: Path, max_dt: float):
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(ref_path))
    est = file_interface.read_tum_trajectory_file(str(est_path))
    return sync.associate_trajectories(ref, est, max_diff=max_dt)


@pytest.mark.parametrize("kind", ["none", "se3", "sim3"])
@pytest.mark.parametrize("dims", [2, 3])
def test_ape_matches_evo(files: tuple[Path, Path], kind: str, dims: int) -> None:
    est_path, ref_path = files
    ref_s, est_s = _evo_pair(est_path, ref_path, 0.01)
    est_a = copy.deepcopy(est_s)
    ref_c = copy.deepcopy(ref_s)
    if kind != "none":
        est_a.align(ref_c, correct_scale=(kind == "sim3"))
    if dims == 2:
        ref_c.project(evo_traj.Plane.XY)
        est_a.project(evo_traj.Plane.XY)
    ape = metrics.APE(PoseRelation.translation_part)
    ape.process_data((ref_c, est_a))
    want = ape.get_all_statistics()

    got = ate(read_tum(est_path), read_tum(ref_path), align=kind, max_dt_s=0.01, dims=dims)
    assert got.n_poses == ref_s.num_poses == 300
    for key in ("rmse", "mean", "median", "max", "min", "std"):
        assert abs(getattr(got.stats, key) - want[key]) < 1e-6, key
    np.testing.assert_allclose(got.errors_m, ape.error, atol=1e-6)
    if kind == "none":
        assert got.rmse > 10.0  # the offset is really there: alignment matters in this test


def test_se2_against_independent_fit(files: tuple[Path, Path]) -> None:
    """se2 = rotation about z + xy translation; check against a closed-form 2-D Procrustes via complex numbers."""
    est, ref = read_tum(files[0]), read_tum(files[1])
    got = ate(est, ref, align="se2", max_dt_s=0.01, dims=2)
    a = est.xy[:, 0] + 1j * est.xy[:, 1]
    b = ref.xy[:, 0] + 1j * ref.xy[:, 1]
    ac, bc = a - a.mean(), b - b.mean()
    rot = np.sum(np.conj(ac) * bc)
    rot /= abs(rot)  # the unit complex number minimising sum |bc - rot * ac|^2
    err = np.abs(bc - rot * ac)
    assert abs(got.rmse - np.sqrt(np.mean(err ** 2))) < 1e-6
    assert abs(got.alignment.yaw_rad - np.angle(rot)) < 1e-9
    # the z row and column of an se2 alignment are untouched
    assert got.alignment.R[2, 2] == 1.0 and got.alignment.t[2] == 0.0


@pytest.mark.parametrize("delta,unit,pairs_from", [(1, "frames", "estimate"), (10, "frames", "estimate"),
                                                   (5.0, "m", "estimate"), (5.0, "m", "reference")])
def test_rpe_matches_evo(files: tuple[Path, Path], delta: float, unit: str, pairs_from: str) -> None:
    est_path, ref_path = files
    ref_s, est_s = _evo_pair(est_path, ref_path, 0.01)
    evo_unit = metrics.Unit.frames if unit == "frames" else metrics.Unit.meters
    want = {}
    for rel in (PoseRelation.translation_part, PoseRelation.rotation_angle_rad):
        m = metrics.RPE(rel, delta=delta, delta_unit=evo_unit, all_pairs=False,
                        pairs_from_reference=(pairs_from == "reference"))
        m.process_data((copy.deepcopy(ref_s), copy.deepcopy(est_s)))
        want[rel] = (m.get_all_statistics(), np.asarray(m.error))
    got = rpe(read_tum(est_path), read_tum(ref_path), delta=delta, unit=unit, max_dt_s=0.01, dims=3,
              pairs_from=pairs_from)
    tr, rot = want[PoseRelation.translation_part], want[PoseRelation.rotation_angle_rad]
    assert len(got.pairs) == len(tr[1])
    for key in ("rmse", "mean", "median", "max"):
        assert abs(getattr(got.translation, key) - tr[0][key]) < 1e-6, key
        assert abs(getattr(got.rotation, key) - rot[0][key]) < 1e-6, key
    np.testing.assert_allclose(got.translation_errors_m, tr[1], atol=1e-6)


def test_association_matches_evo_with_different_rates(tmp_path: Path) -> None:
    """A 10 Hz estimate against a 3 Hz reference with jittered stamps: the same pairs as evo."""
    rng = np.random.default_rng(3)
    t, xyz, yaw = _truth(200, rng)
    tr = t[::3] + rng.uniform(-0.04, 0.04, len(t[::3]))
    ref = Trajectory(np.sort(tr), xyz[::3], quat_from_yaw(yaw[::3]))
    est = Trajectory(t, xyz + rng.normal(0, 0.2, xyz.shape), quat_from_yaw(yaw))
    write_tum(tmp_path / "r.tum", ref)
    write_tum(tmp_path / "e.tum", est)
    ref_s, est_s = _evo_pair(tmp_path / "e.tum", tmp_path / "r.tum", 0.03)
    got = ate(read_tum(tmp_path / "e.tum"), read_tum(tmp_path / "r.tum"), max_dt_s=0.03, dims=3)
    assert got.n_poses == ref_s.num_poses
    assert 0 < got.n_poses < len(ref)
    np.testing.assert_allclose(read_tum(tmp_path / "e.tum").xyz[got.association.est_idx], est_s.positions_xyz,
                               atol=1e-9)


def test_umeyama_rotation_matches_evo_geometry(files: tuple[Path, Path]) -> None:
    from evo.core import geometry

    est, ref = read_tum(files[0]), read_tum(files[1])
    got = align(est.xyz, ref.xyz, "sim3")
    r, t, c = geometry.umeyama_alignment(est.xyz.T, ref.xyz.T, with_scale=True)
    np.testing.assert_allclose(got.R, r, atol=1e-9)
    np.testing.assert_allclose(got.t, t, atol=1e-6)
    assert abs(got.scale - c) < 1e-9
    assert abs(got.scale - 1 / 1.05) < 0.01


def test_evaluate_files_text_and_json(files: tuple[Path, Path]) -> None:
    res = evaluate_files(files[0], files[1], align="se3", max_dt_s=0.01)
    text = res.to_text()
    assert "alignment se3" in text and "300 associated poses" in text
    js = res.to_json()
    assert js["alignment"] == "se3" and js["n_poses"] == 300
    assert js["ate"]["rmse"]["unit"] == "m"
    assert js["rpe"]["rotation"]["rmse"]["unit"] == "deg"
    assert abs(js["ate"]["rmse"]["value"] - res.ate.rmse) == 0.0
