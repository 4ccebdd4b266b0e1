"""Accuracy of the whole pipeline on simulated `set-like` sequences (fixed seeds).

For each seed: simulate (cached under --cache), run `skyfix smooth` (offline) and `skyfix filter`
(online) through the library, and measure against truth.csv: the fix rate, the fixes' error
(median, p95, share > 3 m), the fused error offline and online over ALL frames, the share of frames
within 1.5 sigma, and front-end frames per second. (The calibration's pitch/roll errors:
benchmarks/bench_calibration.py.)

    python benchmarks/bench_accuracy.py [--quick] [--seeds 0 1 2] [--set section.key=value ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import CACHE, QUICK_FRAMES, Recorder, quick_sequence, simulated  # noqa: E402
from fusion.cli import parse_overrides  # noqa: E402


def _err(est, truth_xy: np.ndarray) -> np.ndarray:
    xy = np.array([[e.x, e.y] for e in est])
    return np.linalg.norm(xy - truth_xy, axis=1)


def _within(est, truth_xy: np.ndarray, k: float = 1.5) -> np.ndarray:
    """Per frame: is its error within ``k`` sigmas (2-D) of its own covariance?"""
    from fusion.evaluate import sigma_errors

    xy = np.array([[e.x, e.y] for e in est])
    return sigma_errors(xy - truth_xy, np.array([np.asarray(e.cov)[:2, :2] for e in est])) <= k


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help=f"the three seeds, {QUICK_FRAMES} frames each, online on the first only")
    ap.add_argument("--seeds", type=int, nargs="*", default=None)
    ap.add_argument("--preset", default="set-like")
    ap.add_argument("--cache", type=Path, default=CACHE)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--no-online", action="store_true")
    ap.add_argument("--tag", default="default", help="names the run folders under --cache/runs")
    args = ap.parse_args()
    from fusion.pipeline import filter_sequence, smooth_sequence
    from fusion.sim import load_truth

    seeds = args.seeds if args.seeds is not None else [11, 12, 13]
    over = parse_overrides(args.overrides)
    rec = Recorder("accuracy")
    pooled: dict[str, list[np.ndarray]] = {k: [] for k in ("fix", "gps", "off", "on")}
    n_frames = n_fix = 0
    within = []
    fe_time = 0.0
    for s in seeds:
        # --quick: the short sequences every quick benchmark shares (benchmarks._common)
        root = (quick_sequence(s, args.cache) if args.quick and args.preset == "set-like"
                else simulated(args.cache / f"{args.preset}-{s}", args.preset, s))
        tr = load_truth(root)
        txy = np.stack([tr.x, tr.y], axis=1)
        t0 = time.perf_counter()
        off = smooth_sequence(root, args.cache / "runs" / args.tag / f"{root.name}-smooth", preset="default", overrides=over,
                              progress=False)
        dt = time.perf_counter() - t0
        fe_time += off.timings_s.get("calibration+odometry_s", 0) + off.timings_s.get("visual_fixes_s", 0)
        idx = {int(f): i for i, f in enumerate(tr.frame)}
        fix_err = [np.hypot(st.fix.x - txy[idx[st.frame], 0], st.fix.y - txy[idx[st.frame], 1])
                   for st in off.statuses if st.fix is not None]
        e_off = _err(off.estimates, txy)
        from fusion.io.sequence import load_sequence

        seq = load_sequence(root)
        gx = np.interp(seq.frames.t, seq.gps.t, seq.gps.x)
        gy = np.interp(seq.frames.t, seq.gps.t, seq.gps.y)
        e_gps = np.hypot(gx - txy[:, 0], gy - txy[:, 1])
        pooled["fix"].append(np.array(fix_err))
        pooled["gps"].append(e_gps)
        pooled["off"].append(e_off)
        within.append(_within(off.estimates, txy))
        n_frames += len(seq)
        n_fix += len(fix_err)
        rec.add(f"seed {s}: frames", len(seq), "frames")
        rec.add(f"seed {s}: fix rate", 100.0 * len(fix_err) / len(seq), "%")
        if fix_err:
            rec.add(f"seed {s}: fix error median", float(np.median(fix_err)), "m")
        rec.add(f"seed {s}: GPS error median", float(np.median(e_gps)), "m")
        rec.add(f"seed {s}: offline error median", float(np.median(e_off)), "m")
        rec.add(f"seed {s}: offline error p95", float(np.percentile(e_off, 95)), "m")
        rec.add(f"seed {s}: smooth wall time", dt, "s")
        if not args.no_online and not (args.quick and s != seeds[0]):  # quick: online on the first seed only
            on = filter_sequence(root, args.cache / "runs" / args.tag / f"{root.name}-filter", preset="default",
                                 overrides=over, progress=False)
            e_on = _err(on.estimates, txy)
            pooled["on"].append(e_on)
            rec.add(f"seed {s}: online error median", float(np.median(e_on)), "m")
            if on.latency_s is not None:
                rec.add(f"seed {s}: online latency mean", 1e3 * float(np.mean(on.latency_s)), "ms/frame")
    fix = np.concatenate(pooled["fix"]) if n_fix else np.array([np.nan])
    off_all = np.concatenate(pooled["off"])
    rec.add("pooled: frames", n_frames, "frames", seeds=" ".join(map(str, seeds)))
    rec.add("pooled: fix rate", 100.0 * n_fix / n_frames, "%", goal=">= 60 %")
    rec.add("pooled: fix error median", float(np.median(fix)), "m", goal="<= 0.3 m")
    rec.add("pooled: fix error p95", float(np.percentile(fix, 95)), "m", goal="<= 1.5 m")
    rec.add("pooled: fixes > 3 m", 100.0 * float(np.mean(fix > 3.0)), "%", goal="< 2 %")
    rec.add("pooled: GPS error median", float(np.median(np.concatenate(pooled["gps"]))), "m")
    rec.add("pooled: offline error median", float(np.median(off_all)), "m", goal="<= 0.3 m")
    rec.add("pooled: offline error p95", float(np.percentile(off_all, 95)), "m", goal="<= 1.0 m")
    rec.add("pooled: frames within 1.5 sigma", 100.0 * float(np.mean(np.concatenate(within))), "%",
            goal="about 68 %")
    if pooled["on"]:
        rec.add("pooled: online error median", float(np.median(np.concatenate(pooled["on"]))), "m",
                goal="<= 0.6 m")
    rec.add("front end throughput (smooth: both passes)", n_frames / max(fe_time, 1e-9), "frames/s")
    rec.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
