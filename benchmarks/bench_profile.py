"""Where a frame's time goes, per regime: ms per frame and share of each front-end stage.

For each preset (default: the helmet at 1.6 Hz, a car in street canyons at 1.6 Hz, a KITTI-like car at
10 Hz), one simulated sequence (cached under ``--cache``), every frame on one core as the pipeline runs
it, default config:

- ``decode``: reading the frame's image;
- ``calibration`` and ``odometry``: the pipeline's own step (``fusion.pipeline._FrontEnd.motion``), on
  consecutive frames;
- ``localizer``: the dense matcher's visual fix around a GPS prior (``bench_frontend.run``), split into
  its stages (IPM, aerial window, the match's features / coarse / fine search);

then the shares of their sum, and ``skyfix localize``'s own frames per second (its passes overlap the
stages on the machine's cores). So that the work goes where the time is (issue 20).

    .venv/bin/python benchmarks/bench_profile.py [--presets set-like car-urban kitti-like] [--frames 40]
    .venv/bin/python benchmarks/bench_profile.py --quick      # 12 frames of each

Wall-clock times of this machine (2 shared cores): compare regimes and stages within one run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import CACHE, Recorder, simulated  # noqa: E402
from benchmarks.bench_frontend import motion_costs, pipeline_throughput, run  # noqa: E402

DEFAULT_PRESETS = ["set-like", "car-urban", "kitti-like"]
#: the localizer's stages shown on their own (the rest of its time is its gates and bookkeeping)
STAGES = ("ipm", "aerial", "match.features", "match.coarse", "match.fine", "register")


def profile(seq: Path) -> dict[str, float]:
    """ms per frame of each stage on ``seq`` (every frame), and localize's frames per second."""
    shared = motion_costs([seq])
    loc = run([seq], "dense")
    out = {"decode": loc["decode_ms"], "calibration": shared["calibration"], "odometry": shared["odometry"],
           "localizer": loc["ms_per_frame"]}
    for s in STAGES:
        out[f"localizer: {s}"] = loc["stage_ms"].get(s, float("nan"))
    out["localize_fps"] = pipeline_throughput([seq])["wall_fps"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=DEFAULT_PRESETS)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--cache", type=Path, default=CACHE / "profile")
    ap.add_argument("--quick", action="store_true", help="12 frames of each preset")
    args = ap.parse_args()
    n = 12 if args.quick else args.frames
    rec = Recorder("profile")
    table = []
    for preset in args.presets:
        seq = simulated(args.cache / f"{preset}-{args.seed}-{n}f", preset, args.seed, n)
        p = profile(seq)
        total = p["decode"] + p["calibration"] + p["odometry"] + p["localizer"]
        for k in ("decode", "calibration", "odometry", "localizer"):
            rec.add(f"{preset}: {k}, per frame", p[k], "ms", share=f"{100 * p[k] / total:.0f} %")
        for s in STAGES:
            rec.add(f"{preset}: localizer: {s}, per frame (median)", p[f"localizer: {s}"], "ms")
        rec.add(f"{preset}: one core, all stages", 1e3 / total, "frames/s", frames=n)
        rec.add(f"{preset}: skyfix localize (its passes over the cores)", p["localize_fps"], "frames/s")
        table.append((preset, p, total))
    print()
    print(f"{'preset':<13} {'decode':>14} {'calibration':>14} {'odometry':>14} {'localizer':>14} "
          f"{'one core':>10} {'localize':>10}")
    for preset, p, total in table:
        cells = [f"{p[k]:6.1f} ms {100 * p[k] / total:3.0f}%" for k in ("decode", "calibration", "odometry",
                                                                      "localizer")]
        print(f"{preset:<13} " + " ".join(f"{c:>14}" for c in cells)
              + f" {1e3 / total:7.1f} f/s {p['localize_fps']:7.1f} f/s")
    print("(ms per frame on one core and its share of the four; localize: the command's frames/s, all cores)")
    if not np.all([np.isfinite(t) for _, _, t in table]):
        sys.exit(1)
    rec.finish()


if __name__ == "__main__":
    main()
