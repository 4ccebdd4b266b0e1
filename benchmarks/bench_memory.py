"""Memory over a long run: frames are streamed, so the front end's memory must stay flat.

Simulates a `long` sequence (small images so it stays tractable), then runs `smooth` and `filter`
while a thread samples this process's resident memory; prints the RSS at each quarter of each run
and the growth between the first and the last quarter, per 1000 frames.

    python benchmarks/bench_memory.py [--quick] [--frames N]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import CACHE, QUICK_FRAMES, Recorder, peak_rss_mib, quick_sequence, simulated  # noqa: E402


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class Sampler:
    def __init__(self, period_s: float = 0.2) -> None:
        self.period_s = period_s
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append((time.perf_counter(), rss_mib()))
            time.sleep(self.period_s)

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def quarters(self) -> list[float]:
        """Mean RSS (MiB) in each quarter of the run's duration."""
        t0, t1 = self.samples[0][0], self.samples[-1][0]
        out = []
        for q in range(4):
            a, b = t0 + q * (t1 - t0) / 4, t0 + (q + 1) * (t1 - t0) / 4
            v = [r for t, r in self.samples if a <= t <= b]
            out.append(sum(v) / max(len(v), 1))
        return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true",
                    help="filter only, on the short set-like sequence of the other quick benchmarks "
                         "instead of 1200 long frames")
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--cache", type=Path, default=CACHE)
    ap.add_argument("--mode", choices=["smooth", "filter", "both"], default="both",
                    help="run one mode per process for a clean heap (both: one after the other)")
    args = ap.parse_args()
    from fusion.pipeline import filter_sequence, smooth_sequence

    if args.quick and args.frames is None:
        # a smoke run of the sampler on the sequence the other quick benchmarks share (no long simulation)
        n, root = QUICK_FRAMES, quick_sequence(cache=args.cache)
    else:
        n = args.frames or 1200
        root = simulated(args.cache / f"long-{n}", "long", 0, n)
    rec = Recorder("memory")
    rec.add("long sequence frames", n, "frames")
    mode = "filter" if args.quick and args.mode == "both" else args.mode  # quick: one mode, the streaming one
    modes = [m for m in (("smooth", smooth_sequence), ("filter", filter_sequence)) if mode in ("both", m[0])]
    for name, fn in modes:
        run = args.cache / "runs" / f"{root.name}-memory-{name}"
        shutil.rmtree(run, ignore_errors=True)  # no resume from an earlier run's cache
        with Sampler() as s:
            t0 = time.perf_counter()
            fn(root, run, preset="default", progress=False)
            dt = time.perf_counter() - t0
        q = s.quarters()
        for k, v in enumerate(q):
            rec.add(f"{name}: RSS, quarter {k + 1} of the run", v, "MiB")
        rec.add(f"{name}: RSS growth, last vs first quarter, per 1000 frames", (q[3] - q[0]) * 1000.0 / n, "MiB")
        rec.add(f"{name}: wall time per frame", 1e3 * dt / n, "ms")
    rec.add("peak RSS of the process", peak_rss_mib(), "MiB")
    rec.finish()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
