"""Accuracy of the whole pipeline on simulated sequences of each regime (fixed seeds), one table row each.

For each seed: simulate (cached under --cache), run `skyfix smooth` (offline) and `skyfix filter`
(online) through the library, and measure against truth.csv: the fix rate, the fixes' error
(median, p95, share > 3 m), the fused error offline and online over ALL frames, the share of frames
within 1.5 sigma, and front-end frames per second. (The calibration's pitch/roll errors:
benchmarks/bench_calibration.py.)

    python benchmarks/bench_accuracy.py [--quick] [--seeds 11 12 13] [--presets set-like car-urban car-suburban
        kitti-like] [--set section.key=value ...]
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


#: per regime, what the issues ask (15 for set-like, 17 for the cars; None where they ask nothing): fix rate
#: %, fix median m, fixes > 3 m %, offline median and p95 m, online median m
GOALS: dict[str, tuple[float | None, ...]] = {
    "set-like": (60, 0.3, 2, 0.15, 0.8, 0.6),
    "car-suburban": (60, None, None, 0.3, 1.0, None),
    "car-urban": (40, 0.4, 2, 0.5, 2.0, 1.0),
    "kitti-like": (50, None, None, 0.3, 1.0, 0.6),
}


def _run_preset(preset: str, seeds: list[int], args: argparse.Namespace, over: dict, rec: Recorder) -> dict:
    """One regime over its seeds: the pooled figures of the module docstring (recorded per seed too)."""
    from fusion.io.sequence import load_sequence
    from fusion.pipeline import filter_sequence, smooth_sequence
    from fusion.sim import load_truth

    pooled: dict[str, list[np.ndarray]] = {k: [] for k in ("fix", "gps", "off", "on", "within")}
    n_frames = 0
    fe_time = 0.0
    for s in seeds:
        # --quick: the short sequences every quick benchmark shares (benchmarks._common)
        root = (quick_sequence(s, args.cache) if args.quick and preset == "set-like"
                else simulated(args.cache / f"{preset}-{s}", preset, s))
        tr = load_truth(root)
        txy = np.stack([tr.x, tr.y], axis=1)
        t0 = time.perf_counter()
        off = smooth_sequence(root, args.cache / "runs" / args.tag / f"{root.name}-smooth", preset="default",
                              overrides=over, progress=False)
        dt = time.perf_counter() - t0
        fe_time += off.timings_s.get("calibration+odometry_s", 0) + off.timings_s.get("visual_fixes_s", 0)
        idx = {int(f): i for i, f in enumerate(tr.frame)}
        fix_err = np.array([np.hypot(st.fix.x - txy[idx[st.frame], 0], st.fix.y - txy[idx[st.frame], 1])
                            for st in off.statuses if st.fix is not None])
        e_off = _err(off.estimates, txy)
        seq = load_sequence(root)
        gx = np.interp(seq.frames.t, seq.gps.t, seq.gps.x)
        gy = np.interp(seq.frames.t, seq.gps.t, seq.gps.y)
        e_gps = np.hypot(gx - txy[:, 0], gy - txy[:, 1])
        for k, v in (("fix", fix_err), ("gps", e_gps), ("off", e_off), ("within", _within(off.estimates, txy))):
            pooled[k].append(v)
        n_frames += len(seq)
        name = f"{preset} seed {s}"
        rec.add(f"{name}: frames", len(seq), "frames")
        rec.add(f"{name}: fix rate", 100.0 * len(fix_err) / len(seq), "%")
        if len(fix_err):
            rec.add(f"{name}: fix error median", float(np.median(fix_err)), "m")
        rec.add(f"{name}: GPS error median", float(np.median(e_gps)), "m")
        rec.add(f"{name}: offline error median", float(np.median(e_off)), "m")
        rec.add(f"{name}: offline error p95", float(np.percentile(e_off, 95)), "m")
        rec.add(f"{name}: smooth wall time", dt, "s")
        if not args.no_online and not (args.quick and s != seeds[0]):  # quick: online on the first seed only
            on = filter_sequence(root, args.cache / "runs" / args.tag / f"{root.name}-filter", preset="default",
                                 overrides=over, progress=False)
            e_on = _err(on.estimates, txy)
            pooled["on"].append(e_on)
            rec.add(f"{name}: online error median", float(np.median(e_on)), "m")
            if on.latency_s is not None:
                rec.add(f"{name}: online latency mean", 1e3 * float(np.mean(on.latency_s)), "ms/frame")
    c = {k: np.concatenate(v) if v else np.array([np.nan]) for k, v in pooled.items()}
    fix = c["fix"] if len(c["fix"]) else np.array([np.nan])
    return {"frames": n_frames, "fix rate": 100.0 * len(c["fix"]) / n_frames,
            "fix median": float(np.median(fix)), "fix p95": float(np.percentile(fix, 95)),
            "fixes > 3 m": 100.0 * float(np.mean(fix > 3.0)), "GPS median": float(np.median(c["gps"])),
            "offline median": float(np.median(c["off"])), "offline p95": float(np.percentile(c["off"], 95)),
            "within 1.5 sigma": 100.0 * float(np.mean(c["within"])),
            "online median": float(np.median(c["on"])), "front end": n_frames / max(fe_time, 1e-9)}


def _table(rows: dict[str, dict]) -> None:
    """One row per regime, each figure with its goal where the regime has one ("<=" / ">=" met or not)."""
    cols = [("fix rate", "%", 0, ">="), ("fix median", "m", 1, "<="), ("fixes > 3 m", "%", 2, "<"),
            ("offline median", "m", 3, "<="), ("offline p95", "m", 4, "<="), ("online median", "m", 5, "<=")]
    print(f"{'regime':13s} {'frames':>6s} {'GPS med':>8s} " + " ".join(f"{c:>16s}" for c, *_ in cols)
          + f" {'1.5 sigma':>9s}")
    for preset, r in rows.items():
        goal = GOALS.get(preset.removesuffix("-sharp"))
        cells = []
        for c, unit, gi, op in cols:
            v = r[c]
            g = None if goal is None else goal[gi]
            ok = "" if g is None or not np.isfinite(v) else (
                " ok" if (v >= g if op == ">=" else v < g if op == "<" else v <= g) else " NO")
            cells.append(f"{v:9.2f} {unit:<2s}{ok:>3s}".rjust(16))
        print(f"{preset:13s} {r['frames']:6d} {r['GPS median']:6.2f} m " + " ".join(cells)
              + f" {r['within 1.5 sigma']:8.0f}%")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help=f"the three seeds, {QUICK_FRAMES} frames each, online on the first only")
    ap.add_argument("--seeds", type=int, nargs="*", default=None)
    ap.add_argument("--presets", nargs="+", default=None,
                    help="regimes, one table row each (default: set-like car-urban car-suburban kitti-like; "
                         "--quick: set-like)")
    ap.add_argument("--cache", type=Path, default=CACHE)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--no-online", action="store_true")
    ap.add_argument("--tag", default="default", help="names the run folders under --cache/runs")
    args = ap.parse_args()
    seeds = args.seeds if args.seeds is not None else [11, 12, 13]
    over = parse_overrides(args.overrides)
    rec = Recorder("accuracy")
    presets = args.presets or (["set-like"] if args.quick else list(GOALS))
    rows = {p: _run_preset(p, seeds, args, over, rec) for p in presets}
    for p, r in rows.items():
        for k, v in r.items():
            rec.add(f"{p} pooled: {k}", v, "frames/s" if k == "front end" else "frames" if k == "frames"
                    else "%" if k in ("fix rate", "fixes > 3 m", "within 1.5 sigma") else "m",
                    seeds=" ".join(map(str, seeds)))
    rec.finish()
    _table(rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
