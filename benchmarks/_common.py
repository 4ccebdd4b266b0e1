"""Shared by the benchmark scripts: figures with units, printed and collected as JSON.

``rec = Recorder("backend")``; ``rec.add("batch_50k", 4.2, "s", goal="< 10 s", ok=True)``;
``rec.finish()`` prints nothing more and, when ``SKYFIX_BENCH_JSON`` names a file (``skyfix bench``
sets it), writes every figure there. Machine facts are recorded once per run.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import resource
from pathlib import Path
from typing import Any

import numpy as np

from fusion.bench import machine

#: where the benchmarks keep their simulated sequences (bench_accuracy's --cache default)
CACHE = Path("/tmp/skyfix-bench")
#: --quick: the set-like seeds' sequences are this many frames; seed 11's serves every quick benchmark
QUICK_FRAMES = 20


def simulated(root: Path, preset: str, seed: int, n_frames: int | None = None) -> Path:
    """The simulated sequence at ``root``, simulated first if it is not there yet or was made from
    another preset definition (``root/.sim-preset`` holds the one it was made from)."""
    from fusion.sim import get_preset, simulate

    over = {"n_frames": n_frames} if n_frames else {}
    stamp = f"{get_preset(preset).with_overrides(**over)!r} seed={seed}\n"
    root.parent.mkdir(parents=True, exist_ok=True)
    # one simulation at a time per folder: benchmarks run side by side share the cache
    with open(root.parent / f".{root.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / "truth.csv").exists() or not (root / ".sim-preset").exists() \
                or (root / ".sim-preset").read_text() != stamp:
            (root / ".sim-preset").unlink(missing_ok=True)  # not the simulator's: replacing the folder would refuse it
            simulate(root, preset, seed, force=root.exists(), **over)
            (root / ".sim-preset").write_text(stamp)
    return root


def true_step(tr: Any, a: int, b: int) -> tuple[float, float, float]:
    """The true motion from row ``a`` to row ``b`` of a simulator's truth, in ``a``'s axes: (dx, dy, dyaw)."""
    c, s = np.cos(tr.yaw[a]), np.sin(tr.yaw[a])
    dx, dy = tr.x[b] - tr.x[a], tr.y[b] - tr.y[a]
    return c * dx + s * dy, -s * dx + c * dy, float((tr.yaw[b] - tr.yaw[a] + np.pi) % (2 * np.pi) - np.pi)


def quick_sequence(seed: int = 11, cache: Path = CACHE) -> Path:
    """The short set-like sequence the quick benchmarks share (simulated once per machine)."""
    return simulated(cache / f"set-like-{seed}-q{QUICK_FRAMES}", "set-like", seed, QUICK_FRAMES)


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


class Recorder:
    def __init__(self, suite: str) -> None:
        self.suite = suite
        self.figures: list[dict[str, Any]] = []

    def add(self, name: str, value: float, unit: str, **extra: Any) -> None:
        v = float(value)
        # JSON has no NaN: a figure that does not exist (the error of no fixes) is null
        self.figures.append({"suite": self.suite, "name": name, "value": v if math.isfinite(v) else None,
                             "unit": unit, **extra})
        tail = "".join(f"  [{k}: {v}]" for k, v in extra.items())
        print(f"{self.suite:>10} | {name:<48} {value:>12.4g} {unit}{tail}", flush=True)

    def finish(self) -> None:
        path = os.environ.get("SKYFIX_BENCH_JSON")
        if not path:
            return
        p = Path(path)
        data = json.loads(p.read_text()) if p.exists() else {"machine": machine(), "figures": []}
        figures: list[dict[str, Any]] = list(data["figures"])
        figures.extend(self.figures)
        data["figures"] = figures
        p.write_text(json.dumps(data, indent=1, allow_nan=False))
