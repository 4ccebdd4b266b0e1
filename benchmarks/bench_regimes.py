"""Every simulator regime at once: is the fused track at least as good as the GPS, are its sigmas honest,
and does the online estimate stay near the GPS where it cannot do better?

For each preset (set-like-sharp, car-open, car-canyon, car-10hz) and seed: the sequence is simulated into
``--seqs`` (kept), ``skyfix smooth`` and ``skyfix filter`` run into ``--runs`` (kept; existing outputs are
read, not recomputed), and, pooled over the seeds per preset:

- GPS: the GPS interpolated at the frames, median / p95 error (m);
- GPS + odometry: the back end re-solved on the run's odometry without the visual fixes;
- smoothed: ``trajectory.csv`` of the smooth run; within 1.5 sigma (2-D, a Gaussian gives 67.5 %) and the
  frames beyond 5 sigma;
- online: ``trajectory.csv`` of the filter run, and its frames beyond max(2 x the GPS's error, 3 m).

    python benchmarks/bench_regimes.py [--seeds 1 2 3] [--presets ...] [--seqs DIR] [--runs DIR] [--replay]

``--replay`` judges a back-end change without running the front end again: the smoothed and online tracks
are solved anew from the runs' fixes.csv and odometry.csv (the smooth run's pass-3 re-registration is not
repeated).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import CACHE, simulated  # noqa: E402

#: the sharp worlds, as the replayed runs were made
PRESETS = ("set-like-sharp", "car-open", "car-canyon", "car-10hz")


def _stats(e: np.ndarray) -> str:
    return f"{np.median(e):.2f} / {np.percentile(e, 95):.2f} m"


def _run(seq: Path, runs: Path, name: str) -> tuple[Path, Path]:
    from fusion.pipeline import filter_sequence, smooth_sequence

    sm, fi = runs / name / "smooth", runs / name / "filter"
    if not (sm / "trajectory.csv").exists():
        smooth_sequence(seq, sm, progress=False)
    if not (fi / "trajectory.csv").exists():
        filter_sequence(seq, fi, progress=False)
    return sm, fi


def _replayed(s, run: Path, cfg, online: bool) -> tuple[np.ndarray, np.ndarray]:
    """The back end of now on a run's own fixes.csv and odometry.csv: positions (N, 2) and covariances."""
    from backend import filter_online, smooth
    from fusion.io.run import read_fixes_csv, read_odometry_csv

    fixes = [r.fix for r in read_fixes_csv(run / "fixes.csv") if r.fix is not None]
    odo = read_odometry_csv(run / "odometry.csv")
    gps = s.gps.fixes(cfg.gps)
    if online:
        est, _ = filter_online(s.frames.frame, s.frames.t, gps, fixes, odo, cfg.backend,
                               estimator=cfg.online.estimator, online=cfg.online)
    else:
        est = smooth(s.frames.frame, s.frames.t, gps, fixes, odo, cfg.backend)
    return np.array([[q.x, q.y] for q in est]), np.array([np.asarray(q.cov)[:2, :2] for q in est])


def evaluate(seq: Path, sm: Path, fi: Path, replay: bool = False) -> dict[str, np.ndarray]:
    """Per frame: the GPS's, GPS + odometry's, smoothed and online errors (m), the smoothed errors in
    sigmas, and whether the online error is beyond max(2 x GPS, 3 m). ``replay``: the smoothed and online
    tracks are the current back end's on the runs' fixes and odometry, not their trajectory.csv."""
    from backend import smooth
    from fusion.core.config import load_config
    from fusion.evaluate import sigma_errors
    from fusion.io.csvtable import read_csv
    from fusion.io.run import read_odometry_csv
    from fusion.io.sequence import load_sequence
    from fusion.sim import load_truth

    cfg = load_config("default")
    tr, s = load_truth(seq), load_sequence(seq)
    gx, gy = np.interp(tr.t, s.gps.t, s.gps.x), np.interp(tr.t, s.gps.t, s.gps.y)
    out = {"gps": np.hypot(gx - tr.x, gy - tr.y)}
    est = smooth(s.frames.frame, s.frames.t, s.gps.fixes(cfg.gps), [], read_odometry_csv(sm / "odometry.csv"),
                 cfg.backend)
    out["gps+odo"] = np.hypot(np.array([q.x for q in est]) - tr.x, np.array([q.y for q in est]) - tr.y)
    for key, run in (("smoothed", sm), ("online", fi)):
        if replay:
            xy, cov = _replayed(s, run, cfg, online=key == "online")
        else:
            t = read_csv(run / "trajectory.csv")
            xy = np.column_stack([t.floats("x"), t.floats("y")])
            sx, sy, cxy = t.floats("sigma_x"), t.floats("sigma_y"), t.floats("cov_xy")
            cov = np.stack([np.stack([sx**2, cxy], -1), np.stack([cxy, sy**2], -1)], -2)
        d = xy - np.column_stack([tr.x, tr.y])
        out[key] = np.hypot(d[:, 0], d[:, 1])
        if key == "smoothed":  # in sigmas of each frame's own 2-D covariance
            out["sigmas"] = sigma_errors(d, cov)
    out["beyond"] = out["online"] > np.maximum(2.0 * out["gps"], 3.0)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--presets", nargs="+", default=list(PRESETS))
    ap.add_argument("--seqs", type=Path, default=CACHE / "regimes" / "seq")
    ap.add_argument("--runs", type=Path, default=CACHE / "regimes" / "runs")
    ap.add_argument("--replay", action="store_true",
                    help="smoothed and online from the current back end on the runs' fixes and odometry")
    a = ap.parse_args(argv)
    print(f"{'preset':11s} {'GPS':>16s} {'GPS + odometry':>16s} {'smoothed':>16s} {'1.5 sigma':>9s} {'>5 sigma':>8s}"
          f" {'online':>16s} {'online beyond':>13s}")
    for preset in a.presets:
        pooled: dict[str, list[np.ndarray]] = {}
        for seed in a.seeds:
            name = f"{preset}-{seed}"
            seq = simulated(a.seqs / name, preset, seed)
            for k, v in evaluate(seq, *_run(seq, a.runs, name), replay=a.replay).items():
                pooled.setdefault(k, []).append(v)
        c = {k: np.concatenate(v) for k, v in pooled.items()}
        print(f"{preset:11s} {_stats(c['gps']):>16s} {_stats(c['gps+odo']):>16s} {_stats(c['smoothed']):>16s} "
              f"{100 * np.mean(c['sigmas'] <= 1.5):8.0f}% {int(np.sum(c['sigmas'] > 5)):8d} "
              f"{_stats(c['online']):>16s} {int(c['beyond'].sum()):6d} of {len(c['beyond'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
