"""``skyfix evaluate`` with its default options against evo's own figures, kept as constants.

The files in tests/data/evo/ come from make_evo_data.py (one car-like drive and a drifting, scale-wrong,
noisy estimate, in TUM, EuRoC and KITTI camera-frame form); each constant below is (rmse, mean, max)
in metres or radians from the evo 1.38.1 command line above it, run in tests/data/evo/ with
``--save_results`` (``make_evo_data.py --evo`` prints them again). evo is not needed to run this file.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fusion.cli import main
from fusion.core.camera import rot_y
from fusion.evaluate import evaluate_files
from fusion.io.trajectory import Trajectory, quat_from_rotmat, read_kitti, read_tum, write_kitti, write_tum

DATA = Path(__file__).resolve().parents[1] / "data" / "evo"

EVO = {
    # evo_ape kitti gt_kitti.txt est_kitti.txt --project_to_plane xz
    "kitti_ape_xz": (4.546010212456039, 3.2869733419735763, 12.284063365775905),
    # evo_ape kitti gt_kitti.txt est_kitti.txt --project_to_plane xy
    "kitti_ape_xy": (4.225879732691468, 2.782348205475857, 12.070409749844785),
    # evo_ape kitti gt_kitti.txt est_kitti.txt
    "kitti_ape_3d": (4.657710288262914, 3.402810448825585, 12.564438216737141),
    # evo_ape kitti gt_kitti.txt est_kitti.txt -a --project_to_plane xz
    "kitti_ape_se3_xz": (1.8946558999192347, 1.6075115280631804, 3.990811054417466),
    # evo_ape kitti gt_kitti.txt est_kitti.txt -a --project_to_plane xy
    "kitti_ape_se3_xy": (1.4373875161148808, 1.1294601632671548, 3.657353733325257),
    # evo_ape kitti gt_kitti.txt est_kitti.txt -a
    "kitti_ape_se3_3d": (1.9295280704627025, 1.645330646217887, 4.048423638929767),
    # evo_ape kitti gt_kitti.txt est_kitti.txt -as --project_to_plane xz
    "kitti_ape_sim3_xz": (1.30851050692758, 1.0707458591609829, 3.607483153413413),
    # evo_rpe kitti gt_kitti.txt est_kitti.txt
    "kitti_rpe_3d": (0.08433842724757756, 0.07863816057717748, 0.16667966270497492),
    # evo_rpe kitti gt_kitti.txt est_kitti.txt --pose_relation angle_rad
    "kitti_rpe_angle_3d": (0.0019402715089217525, 0.0017950243042826007, 0.0037854792673515684),
    # evo_rpe kitti gt_kitti.txt est_kitti.txt --project_to_plane xz
    "kitti_rpe_xz": (0.18404693225745725, 0.15143315963902315, 0.4075249183720948),
    # evo_rpe kitti gt_kitti.txt est_kitti.txt --project_to_plane xz --pose_relation angle_rad
    "kitti_rpe_angle_xz": (0.010380273565341063, 0.0022212993888994725, 0.11854441204367197),
    # the same KITTI pair as body-frame poses (make_evo_data.body_copies: M T M^T, M = R_BODY_FROM_CAM_LEVEL):
    # evo_rpe kitti gt_body.txt est_body.txt --project_to_plane xy
    "kitti_body_rpe_xy": (0.0740854521501084, 0.066201872793672, 0.16263403035939805),
    # evo_rpe kitti gt_body.txt est_body.txt --project_to_plane xy --pose_relation angle_rad
    "kitti_body_rpe_angle_xy": (0.0012229273038912387, 0.0009710282105965743, 0.003669249353008515),
    # evo_ape tum ref.tum est.tum --project_to_plane xy
    "tum_ape_xy": (72.54811832235221, 71.17609403458302, 87.19863694406983),
    # evo_ape tum ref.tum est.tum -a --project_to_plane xy
    "tum_ape_se3_xy": (1.8071470810396568, 1.5339393039965532, 3.8891742557151465),
    # evo_ape tum ref.tum est.tum -a
    "tum_ape_se3_3d": (1.8371246541848412, 1.5684342338602861, 3.933740098550947),
    # evo_rpe tum ref.tum est.tum --project_to_plane xy
    "tum_rpe_xy": (0.0738142399176217, 0.06604496372711458, 0.1626340309705267),
    # evo_rpe tum ref.tum est.tum --project_to_plane xy --pose_relation angle_rad
    "tum_rpe_angle_xy": (0.001225945289566351, 0.0009745582306993521, 0.0036692496790419133),
    # evo_rpe tum ref.tum est.tum
    "tum_rpe_3d": (0.08428283356136677, 0.07871499615240685, 0.16667966343968108),
    # evo_ape euroc gt_euroc.csv est.tum -a --project_to_plane xy
    "euroc_ape_se3_xy": (1.8494346891407945, 1.570595760240411, 3.9217675051538325),
    # evo_ape euroc gt_euroc.csv est.tum -a
    "euroc_ape_se3_3d": (1.8798445148008716, 1.6061209620113983, 3.9735096567869888),
}

REL = 1e-6


def _same(stats: object, key: str) -> None:
    """rmse, mean and max of an ErrorStats equal evo's constant ``key`` to REL."""
    want = EVO[key]
    got = (stats.rmse, stats.mean, stats.max)  # type: ignore[attr-defined]
    assert got == pytest.approx(want, rel=REL), key


def _ev(est: str, ref: str, **kw: object):
    return evaluate_files(DATA / est, DATA / ref, **kw)  # type: ignore[arg-type]


def test_kitti_default_is_the_ground_plane_xz_not_xy() -> None:
    res = _ev("est_kitti.txt", "gt_kitti.txt")
    assert res.frame is not None and res.frame.frame == "camera" and res.ate.plane == "xz"
    _same(res.ate.stats, "kitti_ape_xz")
    # the old default (x-y: across and up) is a different figure on this drive
    assert abs(res.ate.rmse - EVO["kitti_ape_xy"][0]) > 0.05 * res.ate.rmse
    assert res.ate.n_poses == 240 and res.ate.association.by_index
    text = res.to_text()
    assert text.startswith("ATE (ground plane xz), alignment none, 240 associated poses (by index)")
    assert f"rmse {EVO['kitti_ape_xz'][0]:.3f} m" in text
    js = res.to_json()
    assert js["ate"]["plane"] == "xz" and js["measured_on"] == "ground plane xz"
    assert js["frame"]["frame"] == "camera" and js["frame"]["ground_plane"] == "xz"


@pytest.mark.parametrize("align,dims,key", [("se3", 2, "kitti_ape_se3_xz"), ("se3", 3, "kitti_ape_se3_3d"),
                                            ("none", 3, "kitti_ape_3d"), ("sim3", 2, "kitti_ape_sim3_xz")])
def test_kitti_ate_matches_evo(align: str, dims: int, key: str) -> None:
    _same(_ev("est_kitti.txt", "gt_kitti.txt", align=align, dims=dims).ate.stats, key)


def test_kitti_frame_body_gives_the_xy_figure() -> None:
    """--frame body on camera poses is a deliberate choice: then x-y, as evo's --project_to_plane xy."""
    res = _ev("est_kitti.txt", "gt_kitti.txt", align="se3", frame="body")
    assert res.ate.plane == "xy" and res.frame is not None and res.frame.by == "given"
    _same(res.ate.stats, "kitti_ape_se3_xy")


def test_kitti_rpe_on_the_ground_plane_and_evo_beside_it() -> None:
    """2-D RPE on x-z equals evo's x-y RPE of the same drive in body frame; evo's own x-z projection
    (which folds headings beyond 90 deg) is reported beside it, and equals evo's figure."""
    r = _ev("est_kitti.txt", "gt_kitti.txt").rpe
    assert r is not None and r.plane == "xz" and r.mode == "pose" and len(r.pairs) == 239
    _same(r.translation, "kitti_body_rpe_xy")
    _same(r.rotation, "kitti_body_rpe_angle_xy")
    assert r.evo_projected is not None
    _same(r.evo_projected[0], "kitti_rpe_xz")
    _same(r.evo_projected[1], "kitti_rpe_angle_xz")
    text = _ev("est_kitti.txt", "gt_kitti.txt").to_text()
    assert f"evo_rpe --project_to_plane xz gives translation rmse {EVO['kitti_rpe_xz'][0]:.3f} m" in text
    r3 = _ev("est_kitti.txt", "gt_kitti.txt", dims=3).rpe
    assert r3 is not None and r3.evo_projected is None
    _same(r3.translation, "kitti_rpe_3d")
    _same(r3.rotation, "kitti_rpe_angle_3d")


def test_ground_plane_rpe_ignores_a_rigid_turn_of_the_whole_estimate(tmp_path: Path) -> None:
    """The reference turned 100 deg about the ground normal and shifted: its relative motion is unchanged,
    so the 2-D RPE is zero; evo's x-z projection is not (the headings fold past 90 deg)."""
    gt = read_kitti(DATA / "gt_kitti.txt")
    T = gt.poses_se3()
    G = np.eye(4)
    G[:3, :3] = rot_y(np.deg2rad(100.0))
    G[:3, 3] = (5.0, 0.0, -3.0)
    T = G @ T
    write_kitti(tmp_path / "turned.txt", Trajectory(gt.t, T[:, :3, 3], quat_from_rotmat(T[:, :3, :3])))
    r = evaluate_files(tmp_path / "turned.txt", DATA / "gt_kitti.txt").rpe
    assert r is not None and r.translation.rmse < 1e-6 and r.rotation.rmse < 1e-6
    assert r.evo_projected is not None and r.evo_projected[0].rmse > 0.1


@pytest.mark.parametrize("align,dims,key", [("none", 2, "tum_ape_xy"), ("se3", 2, "tum_ape_se3_xy"),
                                            ("se3", 3, "tum_ape_se3_3d")])
def test_tum_ate_matches_evo(align: str, dims: int, key: str) -> None:
    res = _ev("est.tum", "ref.tum", align=align, dims=dims)
    assert res.frame is not None and res.frame.frame == "body" and res.frame.confident
    assert res.ate.n_poses == 233 and res.ate.association.method == "time"
    _same(res.ate.stats, key)


def test_tum_rpe_matches_evo() -> None:
    res = _ev("est.tum", "ref.tum")
    r = res.rpe
    assert r is not None and r.plane == "xy" and r.evo_projected is None
    _same(r.translation, "tum_rpe_xy")
    _same(r.rotation, "tum_rpe_angle_xy")
    r3 = _ev("est.tum", "ref.tum", dims=3).rpe
    assert r3 is not None
    _same(r3.translation, "tum_rpe_3d")
    # the 3 ms clock offset is within evo's 0.01 s too: no association note
    assert not any("t_max_diff" in n for n in res.notes)


@pytest.mark.parametrize("dims,key", [(2, "euroc_ape_se3_xy"), (3, "euroc_ape_se3_3d")])
def test_euroc_ate_matches_evo(dims: int, key: str) -> None:
    res = _ev("est.tum", "gt_euroc.csv", align="se3", dims=dims)
    assert res.ate.n_poses == 236
    _same(res.ate.stats, key)


def test_cli_prints_the_plane_and_evo_figures(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", str(DATA / "est_kitti.txt"), str(DATA / "gt_kitti.txt"), "--align", "se3"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("ATE (ground plane xz), alignment se3")
    assert "camera-frame poses, ground plane xz" in out
    assert main(["evaluate", str(DATA / "est_kitti.txt"), str(DATA / "gt_kitti.txt"), "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert js["ate"]["rmse"]["value"] == pytest.approx(EVO["kitti_ape_xz"][0], rel=REL)
    assert js["rpe"]["evo_project_to_plane"]["translation_rmse"]["value"] == pytest.approx(
        EVO["kitti_rpe_xz"][0], rel=REL)


def test_association_beyond_evos_default_is_noted(tmp_path: Path) -> None:
    """Poses 0.02 s apart pair within skyfix's 0.05 s but not within evo's 0.01 s: the note says how many evo pairs."""
    ref = read_tum(DATA / "ref.tum")
    t = ref.t + np.where(np.arange(len(ref)) % 4 == 0, 0.02, 0.003)
    write_tum(tmp_path / "late.tum", Trajectory(t, ref.xyz, ref.quat_wxyz))
    res = evaluate_files(tmp_path / "late.tum", DATA / "ref.tum")
    n_evo = int(np.count_nonzero(np.arange(len(ref)) % 4 != 0))
    assert res.ate.n_poses == len(ref)
    assert any(f"evo's default (--t_max_diff 0.01) pairs {n_evo}" in n for n in res.notes), res.notes
    assert not any("t_max_diff" in n for n in evaluate_files(tmp_path / "late.tum", DATA / "ref.tum",
                                                              max_dt_s=0.01).notes)


def test_kitti_files_of_different_lengths_are_noted(tmp_path: Path) -> None:
    lines = (DATA / "est_kitti.txt").read_text().splitlines()[:200]
    (tmp_path / "short.txt").write_text("\n".join(lines) + "\n")
    res = evaluate_files(tmp_path / "short.txt", DATA / "gt_kitti.txt")
    assert res.ate.n_poses == 200
    assert any("evo_ape kitti refuses files of different lengths" in n for n in res.notes)
