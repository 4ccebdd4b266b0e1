"""Generation time of each simulator preset (wall and CPU seconds), with what was generated.

    .venv/bin/python benchmarks/bench_sim.py [--presets demo set-like ...] [--seed 0] [--out DIR]
                                             [--set n_frames=220 ...]

Prints one line per preset: frames, image size, wall s, CPU s, and the split into world/motion/GPS,
aerial rendering, aerial writing, frames (render + encode + write) and LiDAR scans, plus the folder
size. Wall time depends on what else runs on the machine; CPU time less so.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

from fusion.sim import PRESETS, simulate


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _size_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="*", default=list(PRESETS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="keep the folders here (default: a temp dir)")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="preset overrides (ints or floats)")
    args = ap.parse_args()
    overrides: dict[str, object] = {}
    for item in args.set:
        key, _, val = item.partition("=")
        overrides[key] = int(val) if val.lstrip("-").isdigit() else float(val)
    root = args.out or Path(tempfile.mkdtemp(prefix="bench_sim_"))
    try:
        for name in args.presets:
            pr = PRESETS[name].with_overrides(**overrides)
            c0, w0 = _cpu_s(), time.perf_counter()
            res = simulate(root / name, name, args.seed, **overrides)
            wall, cpu = time.perf_counter() - w0, _cpu_s() - c0
            t = res.timings_s
            print(f"{name:9s} frames={res.n_frames:5d} image={pr.width}x{pr.height} lidar={'yes' if pr.lidar else 'no '} "
                  f"wall={wall:6.1f} s cpu={cpu:6.1f} s | world+motion+gps {t['world_motion_gps']:.1f} s, "
                  f"aerial render {t['aerial_render']:.1f} s, aerial write {t['aerial_write']:.1f} s, "
                  f"frames {t['frames']:.1f} s ({1000 * t['frames'] / max(res.n_frames, 1):.0f} ms/frame), "
                  f"lidar {t['lidar']:.1f} s | {_size_mb(root / name):.0f} MB", flush=True)
    finally:
        if args.out is None:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
