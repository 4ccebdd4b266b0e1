"""Odometry benchmark: speed (ms per frame) and accuracy (drift, ATE) of each odometry source.

For each simulated sequence (fusion.sim presets ``set-like`` for the camera sources, ``lidar`` for
KISS-ICP), every source runs alone on the frames with the true pitch/roll from truth.csv; its deltas
are chained from the first true pose (x, y, yaw). Figures per sequence:

- ``drift``: final position error / distance travelled (%), with the first pose anchored;
- ``ATE``: RMS position error of the integrated track, SE(2)-aligned (Umeyama, no scale) to truth, as
  the report's table 5.1 (m), over the N frames chained;
- ``ok``: pairs registered / pairs; pairs that fail are bridged with the true motion only for the
  purpose of measuring (counted and reported; the graph would use GPS there);
- ``ms/frame``: wall-clock per pushed frame (this machine, 2 shared cores).

Also the real KITTI Velodyne scans in ../shared/data (ms per scan). Run:
``.venv/bin/python benchmarks/bench_odometry.py [--quick] [--seeds 0 1] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._common import quick_sequence, true_step  # noqa: E402
from frontend.odometry import make_odometry  # noqa: E402
from frontend.odometry.common import OdometryFrame  # noqa: E402
from fusion.core.config import IpmConfig, OdometryConfig  # noqa: E402


def _se2_align_rmse(est: np.ndarray, ref: np.ndarray) -> float:
    """RMS error (m) after the best rotation + translation of est (N, 2) onto ref (N, 2)."""
    me, mr = est.mean(axis=0), ref.mean(axis=0)
    H = (est - me).T @ (ref - mr)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    e = (est - me) @ R.T + mr - ref
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def evaluate_source(seq_root: Path, source: str, cfg: OdometryConfig | None = None,
                    ipm: IpmConfig | None = None, max_frames: int | None = None) -> dict[str, float]:
    """Run one odometry source over a simulated sequence; the figures of the module docstring."""
    from fusion.io.sequence import load_sequence
    from fusion.sim import load_truth

    seq = load_sequence(seq_root)
    tr = load_truth(seq_root)
    cfg = (cfg or OdometryConfig()).model_copy(update={"source": source})
    odo = make_odometry(cfg, seq.camera, ipm_cfg=ipm or IpmConfig(), lidar=seq.meta.lidar,
                        has_lidar=seq.frames.lidar is not None)
    n = len(seq) if max_frames is None else min(len(seq), max_frames)
    row = {int(f): k for k, f in enumerate(tr.frame)}
    x, y, yaw = float(tr.x[0]), float(tr.y[0]), float(tr.yaw[0])
    est = [(x, y)]
    ok = 0
    t_push = 0.0
    statuses: dict[str, int] = {}
    pair_err: list[tuple[float, float, float]] = []
    for i in range(n):
        f = int(seq.frames.frame[i])
        k = row[f]
        img = seq.read_image(i) if source in ("ground", "bev", "vo", "auto") else None
        scan = seq.read_lidar(i) if source == "kiss-icp" else None
        fr = OdometryFrame(f, float(seq.frames.t[i]), index=i, image=img, scan=scan,
                           pitch_rad=float(tr.pitch_rad[k]), roll_rad=float(tr.roll_rad[k]))
        t0 = time.perf_counter()
        r = odo.push(fr)
        t_push += time.perf_counter() - t0
        if r is None:
            continue
        statuses[r.status] = statuses.get(r.status, 0) + 1
        if r.ok:
            ok += 1
            dx, dy, dyaw = r.delta.dx, r.delta.dy, r.delta.dyaw
            tx, ty, tyaw = true_step(tr, row[r.frame_i], k)
            pair_err.append((dx - tx, dy - ty, (dyaw - tyaw + np.pi) % (2 * np.pi) - np.pi))
        else:
            dx, dy, dyaw = true_step(tr, row[r.frame_i], k)
        c, s = np.cos(yaw), np.sin(yaw)
        x, y, yaw = x + c * dx - s * dy, y + s * dx + c * dy, yaw + dyaw
        est.append((x, y))
    ref = np.column_stack([tr.x[[row[int(f)] for f in seq.frames.frame[:n]]],
                           tr.y[[row[int(f)] for f in seq.frames.frame[:n]]]])
    e = np.array(est)
    dist = float(np.sum(np.hypot(*np.diff(ref, axis=0).T)))
    return {"frames": n, "pairs": n - 1, "ok": ok, "dist_m": dist,
            "drift_pct": 100.0 * float(np.hypot(*(e[-1] - ref[-1]))) / max(dist, 1e-9),
            "ate_se2_m": _se2_align_rmse(e, ref), "ate_none_m": float(np.sqrt(np.mean(np.sum((e - ref) ** 2, 1)))),
            "ms_per_frame": 1000.0 * t_push / n, "statuses": statuses,  # type: ignore[dict-item]
            # per registered pair: the position error's p95 (m) and the yaw error's RMS (deg)
            "pair_p95_m": float(np.percentile(np.hypot(*np.array(pair_err)[:, :2].T), 95)) if pair_err else float("nan"),
            "pair_yaw_rms_deg": float(np.rad2deg(np.sqrt(np.mean(np.array(pair_err)[:, 2] ** 2)))) if pair_err else float("nan")}


def bench_kitti_scans() -> float | None:
    """ms per scan of KISS-ICP on the five real KITTI scans (default config: max_range 100, voxel 1)."""
    d = ROOT.parent / "shared" / "data" / "kitti_velodyne_5frames"
    if not d.is_dir():
        return None
    from fusion.io.sequence import read_kitti_bin

    odo = make_odometry(OdometryConfig(source="kiss-icp", max_range_m=100.0, min_range_m=0.0),
                        None)  # type: ignore[arg-type]
    scans = [read_kitti_bin(f) for f in sorted(d.glob("*.bin"))]
    t0 = time.perf_counter()
    for k, s in enumerate(scans):
        odo.push(OdometryFrame(k, 0.1 * k, scan=s))
    return 1000.0 * (time.perf_counter() - t0) / len(scans)


def bench_external(seq_root: Path) -> float:
    """ms per frame of the external source on the sequence's own truth written as a TUM file."""
    from fusion.io.sequence import load_sequence
    from fusion.sim import load_truth

    seq, tr = load_sequence(seq_root), load_truth(seq_root)
    path = seq_root.parent / f"{seq_root.name}-truth.tum"
    with open(path, "w") as f:
        for t, x, y, yaw in zip(tr.t, tr.x, tr.y, tr.yaw, strict=True):
            f.write(f"{float(t)!r} {float(x)!r} {float(y)!r} 0.0 0.0 0.0 {float(np.sin(yaw / 2))!r} {float(np.cos(yaw / 2))!r}\n")
    odo = make_odometry(OdometryConfig(source="external", external_path=path), seq.camera)
    t0 = time.perf_counter()
    for i in range(len(seq)):
        odo.push(OdometryFrame(int(seq.frames.frame[i]), float(seq.frames.t[i]), index=i))
    return 1000.0 * (time.perf_counter() - t0) / len(seq)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one seed, at most 30 frames per sequence")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--out", type=Path, default=None, help="keep the simulated sequences here")
    ap.add_argument("--sources", nargs="+", default=["auto", "ground", "bev", "vo", "kiss-icp"])
    args = ap.parse_args(argv)
    from fusion.sim import simulate

    seeds = args.seeds[:1] if args.quick else args.seeds
    max_frames = 30 if args.quick else None
    work = args.out or Path(tempfile.mkdtemp(prefix="bench_odometry_"))
    print(f"{'preset':9} {'seed':>4} {'source':9} {'frames':>6} {'ok':>7} {'dist m':>8} {'drift %':>8} "
          f"{'ATE se2 m':>10} {'ATE none m':>11} {'ms/frame':>9} {'pair p95 m':>10} {'yaw rms':>8}")
    first: Path | None = None  # the first set-like sequence, for the external-file benchmark
    for preset, sources in (("set-like", [s for s in args.sources if s in ("ground", "bev", "vo", "auto")]),
                            ("lidar", [s for s in args.sources if s == "kiss-icp"])):
        if not sources:
            continue
        for seed in seeds:
            root = work / f"{preset}-{seed}"
            if args.quick and preset == "set-like" and args.out is None:
                root = quick_sequence()  # the short sequence the other quick benchmarks share
            if preset == "set-like" and first is None:
                first = root
            if not (root / "frames.csv").exists():
                over = {"n_frames": max_frames} if max_frames else {}
                simulate(root, preset, seed, **over)
            for src in sources:
                m = evaluate_source(root, src, max_frames=max_frames)
                print(f"{preset:9} {seed:>4} {src:9} {m['frames']:>6} {m['ok']:>3}/{m['pairs']:<3} "
                      f"{m['dist_m']:>8.1f} {m['drift_pct']:>8.2f} {m['ate_se2_m']:>10.2f} {m['ate_none_m']:>11.2f} "
                      f"{m['ms_per_frame']:>9.1f} {m['pair_p95_m']:>10.3f} {m['pair_yaw_rms_deg']:>8.3f}   {m['statuses']}")
    if first is not None and (first / "truth.csv").exists():
        print(f"external (TUM file, interpolated at the frame times) on {first.name}: "
              f"{bench_external(first):.3f} ms/frame")
    ms = bench_kitti_scans()
    if ms is not None:
        print(f"kiss-icp on real KITTI scans (~120k points, max_range 100 m, voxel 1 m): {ms:.1f} ms/scan")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
