"""Writes tests/data/evo/ (the files test_evo_constants.py reads) and prints evo's figures on them.

One car-like drive at 10 Hz (straight stretches, a left turn, a U-turn and a right turn, so the
heading leaves +-90 deg; the road rises and falls by about 1 m) and an estimate of it integrated from
drifting, scale-wrong, noisy odometry, written as:

- ref.tum / est.tum: body-frame poses (x forward, y left, z up) in an ENU-like world; the estimate
  in another world frame (25 deg about z, shifted), on a clock 3 ms late, without the reference's
  first 4 poses (the reference lacks the estimate's last 3);
- gt_euroc.csv: the reference as EuRoC ground truth (ns timestamps), for ``evo_ape euroc`` with est.tum;
- gt_kitti.txt / est_kitti.txt: the same drive as KITTI camera-frame poses (x right, y down,
  z forward), each in its first camera's frame (the first pose is the identity), as ORB-SLAM writes.

Run ``.venv/bin/python tests/evaluate/make_evo_data.py`` to rewrite the files, with ``--evo`` to
print the constants from the evo command line (the commands are in EVO_COMMANDS).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from fusion.core.camera import R_BODY_FROM_CAM_LEVEL, rot_x, rot_y, rot_z  # noqa: E402
from fusion.io.trajectory import quat_from_rotmat  # noqa: E402

DATA = ROOT / "tests" / "data" / "evo"
N = 240
T0 = 1_700_000_000.0

#: (name, evo command line in DATA); each result is the stats of --save_results
EVO_COMMANDS = {
    "kitti_ape_xz": "evo_ape kitti gt_kitti.txt est_kitti.txt --project_to_plane xz",
    "kitti_ape_xy": "evo_ape kitti gt_kitti.txt est_kitti.txt --project_to_plane xy",
    "kitti_ape_3d": "evo_ape kitti gt_kitti.txt est_kitti.txt",
    "kitti_ape_se3_xz": "evo_ape kitti gt_kitti.txt est_kitti.txt -a --project_to_plane xz",
    "kitti_ape_se3_xy": "evo_ape kitti gt_kitti.txt est_kitti.txt -a --project_to_plane xy",
    "kitti_ape_se3_3d": "evo_ape kitti gt_kitti.txt est_kitti.txt -a",
    "kitti_ape_sim3_xz": "evo_ape kitti gt_kitti.txt est_kitti.txt -as --project_to_plane xz",
    "kitti_rpe_3d": "evo_rpe kitti gt_kitti.txt est_kitti.txt",
    "kitti_rpe_angle_3d": "evo_rpe kitti gt_kitti.txt est_kitti.txt --pose_relation angle_rad",
    "kitti_rpe_xz": "evo_rpe kitti gt_kitti.txt est_kitti.txt --project_to_plane xz",
    "kitti_rpe_angle_xz": "evo_rpe kitti gt_kitti.txt est_kitti.txt --project_to_plane xz --pose_relation angle_rad",
    # the KITTI pair turned into body-frame poses (body_copies: gt_body.txt, est_body.txt in a temporary folder)
    "kitti_body_rpe_xy": "evo_rpe kitti gt_body.txt est_body.txt --project_to_plane xy",
    "kitti_body_rpe_angle_xy": "evo_rpe kitti gt_body.txt est_body.txt --project_to_plane xy --pose_relation angle_rad",
    "tum_ape_xy": "evo_ape tum ref.tum est.tum --project_to_plane xy",
    "tum_ape_se3_xy": "evo_ape tum ref.tum est.tum -a --project_to_plane xy",
    "tum_ape_se3_3d": "evo_ape tum ref.tum est.tum -a",
    "tum_rpe_xy": "evo_rpe tum ref.tum est.tum --project_to_plane xy",
    "tum_rpe_angle_xy": "evo_rpe tum ref.tum est.tum --project_to_plane xy --pose_relation angle_rad",
    "tum_rpe_3d": "evo_rpe tum ref.tum est.tum",
    "euroc_ape_se3_xy": "evo_ape euroc gt_euroc.csv est.tum -a --project_to_plane xy",
    "euroc_ape_se3_3d": "evo_ape euroc gt_euroc.csv est.tum -a",
}


def drive() -> np.ndarray:
    """(N, 4, 4) world-from-body poses of the reference drive (body x forward, z up)."""
    k = np.arange(N)
    rate = np.zeros(N)  # yaw change per step (rad)
    for start, n, total in ((30, 20, np.pi / 2), (80, 30, np.pi), (150, 25, -np.pi / 2), (200, 15, 0.4)):
        rate[start:start + n] = total / n
    yaw = 0.3 + np.concatenate([[0.0], np.cumsum(rate[:-1])])
    step = 1.2 + 0.2 * np.sin(k / 13.0)
    pitch = 0.03 * np.sin(2 * np.pi * k / 150)  # nose up: the road rises and falls by about 1 m
    roll = 0.01 * np.sin(k / 7.0)
    T = np.tile(np.eye(4), (N, 1, 1))
    T[0, :3, 3] = (100.0, -50.0, 20.0)
    for i in range(N):
        T[i, :3, :3] = rot_z(yaw[i]) @ rot_y(-pitch[i]) @ rot_x(roll[i])
        if i + 1 < N:
            T[i + 1, :3, 3] = T[i, :3, 3] + T[i, :3, :3] @ np.array([step[i], 0.0, 0.0])
    return T


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector w (rad), Rodrigues' formula."""
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / a
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def estimate(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The drive re-integrated from its own relative motions with a 3 % scale error, a yaw and a pitch
    bias (the estimate turns and climbs too much), per-step noise, then per-pose position noise."""
    E = np.array(T)
    for i in range(N - 1):
        rel = np.linalg.inv(T[i]) @ T[i + 1]
        rel[:3, 3] = 1.03 * rel[:3, 3] + rng.normal(0, 0.01, 3)
        rel[:3, :3] = rel[:3, :3] @ _exp_so3(np.array([0.0, -4e-4, 6e-4]) + rng.normal(0, 1e-3, 3))
        E[i + 1] = E[i] @ rel
    out = np.array(E)
    out[:, :3, 3] += rng.normal(0, 0.03, (N, 3))
    return out


def to_camera(T: np.ndarray) -> np.ndarray:
    """Body poses -> camera poses (camera level, forward along body x) in the first camera's frame."""
    T_bc = np.eye(4)
    T_bc[:3, :3] = R_BODY_FROM_CAM_LEVEL
    C = T @ T_bc
    return np.linalg.inv(C[0]) @ C


def body_copies(folder: Path) -> None:
    """gt_kitti.txt / est_kitti.txt as body-frame poses in a body-convention world, ``M T M^T`` with M =
    R_BODY_FROM_CAM_LEVEL (world and pose axes both turned), written as KITTI files into ``folder``."""
    M = np.eye(4)
    M[:3, :3] = R_BODY_FROM_CAM_LEVEL
    for src, dst in (("gt_kitti.txt", "gt_body.txt"), ("est_kitti.txt", "est_body.txt")):
        a = np.loadtxt(DATA / src).reshape(-1, 3, 4)
        T = np.tile(np.eye(4), (len(a), 1, 1))
        T[:, :3, :] = a
        B = M @ T @ M.T
        (folder / dst).write_text("\n".join(" ".join(f"{v:.9f}" for v in p[:3, :].ravel()) for p in B) + "\n")


def _tum_lines(t: np.ndarray, T: np.ndarray) -> str:
    q = quat_from_rotmat(T[:, :3, :3])
    rows = [f"{tt:.6f} " + " ".join(f"{v:.9f}" for v in (*p[:3, 3], qq[1], qq[2], qq[3], qq[0]))
            for tt, p, qq in zip(t, T, q, strict=True)]
    return "# t x y z qx qy qz qw\n" + "\n".join(rows) + "\n"


def write_all(out: Path = DATA) -> None:
    rng = np.random.default_rng(2024)
    T = drive()
    E = estimate(T, rng)
    t = T0 + 0.1 * np.arange(N)
    out.mkdir(parents=True, exist_ok=True)
    # the estimate in another world: 25 deg about z and shifted
    G = np.eye(4)
    G[:3, :3] = rot_z(np.deg2rad(25.0))
    G[:3, 3] = (-30.0, 12.0, 1.5)
    (out / "ref.tum").write_text(_tum_lines(t[:-3], T[:-3]))
    (out / "est.tum").write_text(_tum_lines(t[4:] + 0.003, (G @ E)[4:]))
    q = quat_from_rotmat(T[:, :3, :3])
    header = "#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"
    rows = [f"{int(round(tt * 1e9))}," + ",".join(f"{v:.9f}" for v in (*p[:3, 3], *qq))
            for tt, p, qq in zip(t, T, q, strict=True)]
    (out / "gt_euroc.csv").write_text(header + "\n" + "\n".join(rows) + "\n")
    for name, P in (("gt_kitti.txt", to_camera(T)), ("est_kitti.txt", to_camera(E))):
        (out / name).write_text("\n".join(" ".join(f"{v:.9f}" for v in p[:3, :].ravel()) for p in P) + "\n")


def evo_stats(command: str, folder: Path = DATA) -> dict[str, float]:
    """Run one evo command line in ``folder`` and return the statistics it saves (full precision)."""
    evo_bin = Path(sys.executable).parent
    with tempfile.TemporaryDirectory() as tmp:
        res = Path(tmp) / "res.zip"
        argv = command.split()
        argv[0] = str(evo_bin / argv[0])
        subprocess.run([*argv, "--save_results", str(res), "--no_warnings"], cwd=folder, check=True,
                       capture_output=True)
        with zipfile.ZipFile(res) as z:
            return json.loads(z.read("stats.json"))


def print_constants() -> None:
    """Every EVO_COMMANDS figure as a line of the test's EVO table: (rmse, mean, max)."""
    with tempfile.TemporaryDirectory() as tmp:
        body_copies(Path(tmp))
        for key, cmd in EVO_COMMANDS.items():
            s = evo_stats(cmd, Path(tmp) if "_body.txt" in cmd else DATA)
            print(f"    # {cmd}\n    {key!r}: ({s['rmse']!r}, {s['mean']!r}, {s['max']!r}),")


if __name__ == "__main__":
    write_all()
    if "--evo" in sys.argv:
        print_constants()
