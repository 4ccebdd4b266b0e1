"""Resuming an interrupted `skyfix smooth`: what the re-run costs against a fresh run.

Simulates a demo sequence, then, each in a fresh process (`python -m fusion smooth SEQ --out RUN`):
a fresh run (CPU time C: the least of two runs), a run killed with SIGKILL half way, and the re-run
into the killed run's folder (CPU time R). Half way (``--kill-at``): ``cpu`` (the default) when the
child has used C/2 of CPU time, ``wall`` at half the fresh run's wall time, ``pass1`` when half of
pass 1's rows are in the cache. CPU times are the children's own (user + system, every thread:
os.wait4, and /proc/PID/stat while it runs). Prints R / C (the goal: at most 60 %), the steps the
killed run had finished, and whether the re-run's trajectory.csv, fixes.csv and odometry.csv are
byte-identical to the fresh run's.

A perfect resume after a kill at C/2 costs about 1/2 + S/C of a fresh run, S being the start-up that
every run pays again before its first frame (imports, the orthophoto read and the localizer built:
about 6 s of CPU here), so the goal needs a run of some length: 400 frames by default, about four
minutes for the whole benchmark on two cores.

    python benchmarks/bench_resume.py [--quick] [--frames N]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import CACHE, Recorder, simulated  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
COMPARED = ("trajectory.csv", "fixes.csv", "odometry.csv")
GOAL = 0.60


def proc_cpu_s(pid: int) -> float:
    """CPU time (user + system, all threads) a running process has used so far, s."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime, stime


#: when to kill: f(CPU s used, wall s since the start, the run folder) -> bool
Kill = Callable[[float, float, Path], bool]


def smooth(seq: Path, out: Path, kill: Kill | None = None) -> tuple[float, float, str]:
    """Run `skyfix smooth` in a child process: (wall s, CPU s, stdout); with ``kill``, SIGKILL it as
    soon as ``kill`` says so (polled every 20 ms)."""
    cmd = [sys.executable, "-m", "fusion", "smooth", str(seq), "--out", str(out)]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    if kill is not None:
        while proc.poll() is None and not kill(proc_cpu_s(proc.pid), time.perf_counter() - t0, out):
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
    text = proc.stdout.read() if proc.stdout is not None else ""
    _pid, status, ru = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if kill is None and proc.returncode != 0:
        raise SystemExit(f"skyfix smooth failed ({proc.returncode}): {' '.join(cmd)}")
    return wall, ru.ru_utime + ru.ru_stime, text


def cached_steps(out: Path) -> dict[str, int]:
    """Steps per kind in the run's resume cache (whole lines only)."""
    counts: dict[str, int] = {}
    for p in (out / ".cache").glob("*.jsonl"):
        for line in p.read_text().splitlines():
            try:
                k = json.loads(line)["k"]
            except (ValueError, KeyError, TypeError):
                continue
            counts[k] = counts.get(k, 0) + 1
    return counts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="24 frames (the start-up dominates: not the goal's figure)")
    ap.add_argument("--frames", type=int, default=None, help="frames to simulate (default 400)")
    ap.add_argument("--kill-at", nargs="+", choices=["cpu", "wall", "pass1"], default=["cpu"],
                    help="when the killed run is killed (several: one killed run and re-run each)")
    ap.add_argument("--cache", type=Path, default=CACHE)
    args = ap.parse_args()
    n = args.frames or (24 if args.quick else 400)
    seq = simulated(args.cache / f"demo-resume-{n}", "demo", 4, n)
    runs = args.cache / "runs" / f"resume-{n}"
    shutil.rmtree(runs, ignore_errors=True)
    rec = Recorder("resume")
    rec.add("frames", n, "frames")
    # the fresh run twice (once with --quick), the least CPU time kept: the shares below err high
    fresh_runs = [smooth(seq, runs / f"fresh{k}" / "run") for k in range(1 if args.quick else 2)]
    wall, cpu = min(r[0] for r in fresh_runs), min(r[1] for r in fresh_runs)
    rec.add("fresh run: wall time", wall, "s")
    rec.add("fresh run: CPU time", cpu, "s", runs=len(fresh_runs))
    kills: dict[str, tuple[str, Kill]] = {
        "cpu": ("at half the fresh run's CPU time", lambda c, _t, _out: c >= cpu / 2),
        "wall": ("at half the fresh run's wall time", lambda _c, t, _out: t >= wall / 2),
        "pass1": ("when half of pass 1's rows are done", lambda _c, _t, out: cached_steps(out).get("mot", 0) >= n // 2)}
    same = True
    for key in args.kill_at:
        what, when = kills[key]
        same = resume_once(rec, seq, runs / f"resumed-{key}" / "run", runs / "fresh0" / "run", what, when, n, cpu,
                           args.quick) and same
    rec.finish()
    return 0 if same else 1


def resume_once(rec: Recorder, seq: Path, out: Path, fresh: Path, what: str, when: Kill, n: int, cpu: float,
                quick: bool) -> bool:
    """One killed run and its re-run: their figures; whether the outputs are the fresh run's."""
    _w, cpu_killed, _ = smooth(seq, out, kill=when)
    done = cached_steps(out)
    rec.add(f"killed {what}: CPU time", cpu_killed, "s")
    rec.add(f"killed {what}: pass-1 rows done", done.get("mot", 0), "rows", fixes=done.get("fix", 0), of=n)
    wall2, cpu2, text = smooth(seq, out)
    share = cpu2 / cpu
    rec.add(f"killed {what}: re-run wall time", wall2, "s")
    rec.add(f"killed {what}: re-run CPU time / fresh run CPU time", 100.0 * share, "%",
            goal=f"<= {100 * GOAL:.0f} %", ok=bool(share <= GOAL) if not quick else "n/a (quick)")
    ok = all((fresh / f).read_bytes() == (out / f).read_bytes() for f in COMPARED)
    rec.add(f"killed {what}: re-run outputs byte-identical ({', '.join(COMPARED)})", float(ok), "bool")
    for line in text.splitlines():
        if "front-end steps from" in line:
            print(f"    {line.strip()}")
    return ok


if __name__ == "__main__":
    raise SystemExit(main())
