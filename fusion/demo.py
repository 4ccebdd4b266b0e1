"""The ``simulate`` and ``demo`` commands: a simulated sequence written, and the demo world run through
everything (fusion.pipeline) with its tables printed."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from fusion.core.errors import SkyfixError
from fusion.pipeline import filter_sequence, smooth_sequence
from fusion.progress import progress_bar


def simulate_cmd(out: Path, *, preset: str = "demo", seed: int = 0, n_frames: int | None = None,
                 force: bool = False, duration_s: float | None = None) -> str:
    from fusion.sim import PRESETS, simulate

    if preset not in PRESETS:
        raise SkyfixError(f"unknown simulator preset {preset!r}; available: {', '.join(sorted(PRESETS))}")
    if duration_s is not None:
        n_frames = int(round(duration_s * PRESETS[preset].frame_rate_hz)) + 1
    if n_frames is not None and not 2 <= n_frames <= 100_000:
        raise SkyfixError(f"simulate: --frames/--duration give {n_frames} frames; expected 2 to 100000")
    t0 = time.perf_counter()
    with progress_bar(f"simulating {preset}", 100) as advance:
        last = [0]

        def cb(done: int, total: int) -> None:
            k = int(100 * done / max(total, 1))
            advance(k - last[0])
            last[0] = k

        extra = {} if n_frames is None else {"n_frames": n_frames}
        res = simulate(Path(out), preset, seed, progress=cb, force=force, **extra)
    return f"wrote {out}: preset {preset}, seed {seed}, {res.n_frames} frames in {time.perf_counter() - t0:.1f} s"


def run_demo(out: Path, *, seed: int = 0, preset: str = "demo", n_frames: int | None = None,
             printer: Callable[[str], None] = print) -> int:
    """Simulate the demo world, run the front end, the offline smoother and the online filter,
    print the tables and write the report folder."""
    out = Path(out)
    seq_dir = out / "sequence"
    # the demo replaces its own previous sequence (one an older skyfix wrote without a marker too); a
    # folder skyfix did not write is still refused
    from fusion.io.outdir import adopt_simulated

    adopt_simulated(seq_dir)
    printer(simulate_cmd(seq_dir, preset=preset, seed=seed, n_frames=n_frames, force=True))
    t0 = time.perf_counter()
    off = smooth_sequence(seq_dir, out / "smooth", preset="demo")
    printer(off.summary())
    on = filter_sequence(seq_dir, out / "filter", preset="demo")
    printer(on.summary())
    from fusion.report import write_demo_report

    report = write_demo_report(out, seq_dir, off, on)
    printer(report.table_text)
    printer(f"report: {report.path} (ran in {time.perf_counter() - t0:.1f} s)")
    return 0
