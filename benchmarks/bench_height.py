"""A camera height that sequence.yaml gets wrong: what it costs, and what the measured height gives back.

For each regime and seed: simulate (cached under --cache), copy the folder with sequence.yaml's height times
each --factors value (the images are the same drive), and run `skyfix smooth` with and without
``calibration.estimate_height``. Per run: the fixes (share of frames, median error, median along-track error),
the offline median / p95, and the reported height's error against truth.csv's mean height.

    python benchmarks/bench_height.py [--seeds 21] [--presets set-like-sharp car-suburban-sharp kitti-like-sharp]
        [--factors 1.0 1.1 0.9]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import CACHE, simulated  # noqa: E402


def _with_height(root: Path, factor: float) -> Path:
    """``root`` copied with sequence.yaml's camera height times ``factor`` (``root`` itself for 1)."""
    from fusion.sim.faults import wrong_height_sequence

    dst = root.parent / f"{root.name}-h{factor:g}"
    if factor == 1.0 or (dst / "truth.csv").exists():
        return root if factor == 1.0 else dst
    return wrong_height_sequence(root, dst, factor)


def _one(root: Path, out: Path, estimate: bool) -> dict[str, float]:
    from fusion.pipeline import smooth_sequence
    from fusion.sim import load_truth

    tr = load_truth(root)
    idx = {int(f): i for i, f in enumerate(tr.frame)}
    run = smooth_sequence(root, out, preset="default", progress=False,
                          overrides={"calibration": {"estimate_height": estimate}})
    err, along = [], []
    for s in run.statuses:
        if s.fix is not None:
            i = idx[s.frame]
            d = np.array([s.fix.x - tr.x[i], s.fix.y - tr.y[i]])
            err.append(float(np.hypot(*d)))
            along.append(float(d @ [np.cos(tr.yaw[i]), np.sin(tr.yaw[i])]))
    e = np.hypot(*(np.array([[q.x, q.y] for q in run.estimates]) - np.stack([tr.x, tr.y], 1)).T)
    h = run.camera_height or {}
    h_true = float(np.mean(tr.height_m))
    return {"fixes": 100.0 * len(err) / len(run.estimates), "fix median": float(np.median(err)) if err else np.nan,
            "along median": float(np.median(along)) if along else np.nan, "offline median": float(np.median(e)),
            "offline p95": float(np.percentile(e, 95)),
            "height error": 100.0 * (h["estimated_m"] / h_true - 1.0) if "estimated_m" in h else np.nan,
            "re-runs": float(len(h.get("passes_at_m", [])))}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[21])
    ap.add_argument("--presets", nargs="+", default=["set-like-sharp", "car-suburban-sharp", "kitti-like-sharp"],
                    help="sharp presets: the benchmark sets the height error itself")
    ap.add_argument("--factors", type=float, nargs="+", default=[1.0, 1.1, 0.9])
    ap.add_argument("--cache", type=Path, default=CACHE)
    ap.add_argument("--tag", default="height")
    args = ap.parse_args(argv)
    print(f"{'run':<34} {'est':>3} {'fixes %':>7} {'fix med':>7} {'along':>6} {'off med':>7} {'off p95':>7} "
          f"{'h err %':>7} {'re-runs':>7}")
    for preset in args.presets:
        for seed in args.seeds:
            base = simulated(args.cache / f"{preset}-{seed}", preset, seed)
            for fac in args.factors:
                root = _with_height(base, fac)
                for est in (False, True):
                    if fac == 1.0 and not est:
                        continue  # the same run as with the estimate, unless that finds a height to change
                    r = _one(root, args.cache / "runs" / args.tag / f"{root.name}-{'est' if est else 'given'}", est)
                    name = f"{preset} seed {seed} height x{fac:g}"
                    print(f"{name:<34} {'on' if est else 'off':>3} {r['fixes']:7.1f} {r['fix median']:7.3f} "
                          f"{r['along median']:+6.2f} {r['offline median']:7.3f} {r['offline p95']:7.3f} "
                          f"{r['height error']:+7.2f} {r['re-runs']:7.0f}", flush=True)


if __name__ == "__main__":
    main()
