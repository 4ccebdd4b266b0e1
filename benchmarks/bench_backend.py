"""Back-end benchmark: batch smoothing time and peak memory against the number of frames, the fitted
growth exponent, and the online latency per frame of iSAM2 and the EKF.

Data: backend.synthetic (frames at 10 Hz, GPS 1 Hz with a Gauss-Markov bias, visual fixes on 30 % of the
frames with 3 % wrong, odometry 1.5 %). Each batch size runs in its own process so that its peak RSS is
its own. Figures: wall-clock seconds on this machine (2 shared cores), MiB, ms; the median position
error (m, no alignment, all frames) so a fast wrong answer shows. Run:
``.venv/bin/python benchmarks/bench_backend.py [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _common import Recorder, peak_rss_mib  # noqa: E402


def _sequence(n: int, seed: int = 0):
    from backend.synthetic import make_sequence

    return make_sequence(np.random.default_rng(seed), n_frames=n, rate_hz=10.0, fix_fraction=0.3)


def one_batch(n: int) -> dict[str, float]:
    """Smooth n frames once (this process); returns timings (s), peak RSS (MiB) and the median error (m)."""
    from backend import BatchSmoother

    seq = _sequence(n)
    rss_data = peak_rss_mib()
    t0 = time.perf_counter()
    c0 = time.process_time()
    bs = BatchSmoother()
    bs.build(seq.frame_ids, seq.frame_t, seq.gps, seq.fixes, seq.odometry)
    est = bs.optimize()
    total = time.perf_counter() - t0
    cpu = time.process_time() - c0
    err = seq.errors_m(np.array([[e.x, e.y] for e in est]))
    r = bs.report
    return {
        "n": n,
        "total_s": total,
        "cpu_s": cpu,
        "build_s": r.time_s["build"],
        "optimize_s": r.time_s["optimize"],
        "covariance_s": r.time_s["covariance"],
        "estimates_s": r.time_s["estimates"],
        "iterations": float(sum(r.iterations)),
        "peak_rss_mib": peak_rss_mib(),
        "rss_after_data_mib": rss_data,
        "median_err_m": float(np.median(err)),
    }


def online_latency(n: int, estimator: str, lag_s: float | None = None) -> tuple[np.ndarray, float]:
    from backend import filter_online
    from fusion.core.config import OnlineConfig

    seq = _sequence(n, seed=1)
    est, lat = filter_online(
        seq.frame_ids,
        seq.frame_t,
        seq.gps,
        seq.fixes,
        seq.odometry,
        None,
        estimator,
        OnlineConfig(lag_s=lag_s),
    )
    return lat, float(np.median(seq.errors_m(np.array([[e.x, e.y] for e in est]))))


def accuracy(rec: Recorder, seeds: range) -> None:
    """Set-like sequences (150 frames at 1.6 Hz, GPS mean error 3-7 m, fixes on 60 % of the frames, 3 %
    wrong): medians over the seeds of per-sequence figures, errors without alignment over all frames."""
    from backend import filter_online, smooth
    from backend.synthetic import make_sequence, replace_fixes_with_wrong
    from fusion.core.config import BackendConfig
    from fusion.evaluate import sigma_errors

    rows: dict[str, list[float]] = {}

    def put(name: str, v: float) -> None:
        rows.setdefault(name, []).append(float(v))

    inside: list[np.ndarray] = []
    for seed in seeds:
        seq = next(
            s
            for k in range(20)
            if 3.0
            <= (s := make_sequence(np.random.default_rng([seed, k]), n_frames=150)).gps_error_m().mean()
            <= 7.0
        )
        cfg = BackendConfig()

        def err(est, sq=seq):
            return sq.errors_m(np.array([[e.x, e.y] for e in est]))

        put("GPS fixes: mean error", seq.gps_error_m().mean())
        put(
            "batch GPS only: median", np.median(err(smooth(seq.frame_ids, seq.frame_t, seq.gps, [], [], cfg)))
        )
        put(
            "batch GPS+odometry: median",
            np.median(err(smooth(seq.frame_ids, seq.frame_t, seq.gps, [], seq.odometry, cfg))),
        )
        full = smooth(seq.frame_ids, seq.frame_t, seq.gps, seq.fixes, seq.odometry, cfg)
        e = err(full)
        put("batch GPS+odometry+fixes: median", np.median(e))
        put("batch GPS+odometry+fixes: p95", np.percentile(e, 95))
        r = np.array([[x.x, x.y] for x in full]) - seq.truth_xy
        inside.append(sigma_errors(r, np.array([x.cov[:2, :2] for x in full])) <= 1.5)
        bad = replace_fixes_with_wrong(seq, np.random.default_rng(99), 0.2)
        eb = bad.errors_m(
            np.array(
                [
                    [x.x, x.y]
                    for x in smooth(bad.frame_ids, bad.frame_t, bad.gps, bad.fixes, bad.odometry, cfg)
                ]
            )
        )
        put("batch, 20 % of fixes wrong: median / clean median", np.median(eb) / np.median(e))
        for est_name in ("isam2", "ekf"):
            o, _ = filter_online(seq.frame_ids, seq.frame_t, seq.gps, seq.fixes, seq.odometry, cfg, est_name)
            put(f"online {est_name}: median", np.median(err(o)))
    n = len(list(seeds))
    for name, vals in rows.items():
        unit = "" if "/" in name else "m"
        rec.add(f"set-like: {name}", float(np.median(vals)), unit, max=round(max(vals), 3), seeds=n)
    frac = float(np.mean(np.concatenate(inside)))
    rec.add("set-like: batch frames within 1.5 sigma (2-D; Gaussian 0.675)", frac, "", seeds=n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="3 accuracy seeds instead of 10; 500 online frames")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one_batch(args.one)))
        return
    rec = Recorder("backend")
    accuracy(rec, range(3) if args.quick else range(10))
    sizes = [1000, 10_000, 50_000]  # the sizes, quick too (about 9 s together)
    rows = []
    for n in sizes:
        out = subprocess.run(
            [sys.executable, __file__, "--one", str(n)], capture_output=True, text=True, check=True
        )
        row = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(row)
        tag = f"{n // 1000}k" if n >= 1000 else str(n)
        goal = {"goal": "< 10 s"} if n == 50_000 else {}
        rec.add(f"batch {tag} frames: total (build+LM+covariances)", row["total_s"], "s", **goal)
        rec.add(f"batch {tag} frames: total CPU time (process)", row["cpu_s"], "s")
        rec.add(f"batch {tag} frames: LM stages", row["optimize_s"], "s", iterations=int(row["iterations"]))
        rec.add(f"batch {tag} frames: marginal covariances", row["covariance_s"], "s")
        rec.add(f"batch {tag} frames: Estimate records (fusion.core validation)", row["estimates_s"], "s")
        rec.add(
            f"batch {tag} frames: peak RSS",
            row["peak_rss_mib"],
            "MiB",
            **({"goal": "< 2048 MiB"} if n == 50_000 else {}),
        )
        rec.add(f"batch {tag} frames: median error", row["median_err_m"], "m")
    ns = np.array([r["n"] for r in rows], dtype=float)
    ts = np.array([r["total_s"] for r in rows])
    slope = float(np.polyfit(np.log(ns), np.log(ts), 1)[0])
    rec.add(
        "batch wall time growth exponent (fit of log t on log N)",
        slope,
        "",
        sizes=",".join(str(int(n)) for n in ns),
        goal="< 1.2",
    )
    cs = np.array([r["cpu_s"] for r in rows])
    rec.add("batch CPU time growth exponent", float(np.polyfit(np.log(ns), np.log(cs), 1)[0]), "")
    n_on = 500 if args.quick else 3000
    online: dict[str, tuple[np.ndarray, float]] = {}
    for estimator, lag in (("isam2", None), ("isam2", 10.0), ("ekf", None)):
        lat, med = online_latency(n_on, estimator, lag)
        if lag is not None:
            estimator = f"isam2 fixed-lag {lag:g} s"
        online[estimator] = (lat, med)
        rec.add(f"online {estimator}: latency per frame, mean ({n_on} frames)", 1e3 * lat.mean(), "ms", goal="< 5 ms")
        rec.add(f"online {estimator}: latency per frame, median", 1e3 * np.median(lat), "ms")
        rec.add(f"online {estimator}: latency per frame, p99", 1e3 * np.percentile(lat, 99), "ms", goal="< 20 ms")
        rec.add(
            f"online {estimator}: latency, last 10% of frames, mean", 1e3 * lat[-n_on // 10 :].mean(), "ms"
        )
        rec.add(f"online {estimator}: median error", med, "m")
    # the graph against the EKF, measured in this run on the same frames: ratios survive a noisy machine
    (lat_g, med_g), (lat_e, med_e) = online["isam2"], online["ekf"]
    rec.add("graph vs EKF: iSAM2 / EKF latency, mean", float(lat_g.mean() / lat_e.mean()), "x", frames=n_on)
    rec.add("graph vs EKF: iSAM2 / EKF latency, p99", float(np.percentile(lat_g, 99) / np.percentile(lat_e, 99)), "x")
    rec.add("graph vs EKF: iSAM2 / EKF median error", float(med_g / med_e), "x")
    rec.finish()


if __name__ == "__main__":
    main()
