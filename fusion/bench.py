"""``skyfix bench``: run every benchmark script in ``benchmarks/`` and collect their figures.

Each script prints its figures with units and, through ``benchmarks/_common.Recorder``, adds them
to one JSON file. Scripts run one after the other in fresh processes (so peak memory is per
script), with ``--quick`` passed through.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fusion.core.errors import SkyfixError

ROOT = Path(__file__).resolve().parents[1]
#: the full run's arguments, sized for the fifteen-minute budget on a 2-core machine (each script run by
#: hand keeps its own, larger defaults); the set-like seeds 11-13 are simulated once and shared
FULL_ARGS = {
    "bench_frontend.py": ["--seeds", "11", "12", "13", "--cache", "/tmp/skyfix-bench", "--stride", "4"],
    "bench_odometry.py": ["--seeds", "0"],
    "bench_memory.py": ["--frames", "200", "--mode", "filter"],
}
#: left out of the full run unless named with ``only``
FULL_SKIP = {"bench_sim.py": "the simulator's own speed: `skyfix bench --only sim`",
             "bench_integrity.py": "every regime's faults, about 5 min a sequence: `skyfix bench --only integrity`",
             "bench_height.py": "a wrong camera height in sequence.yaml, three regimes, about 15 min: "
                                "`skyfix bench --only height`"}
#: left out of ``--quick`` (the two-minute budget) unless named with ``only``
QUICK_SKIP = {"bench_memory.py": "memory over a long run says little in a minute: `skyfix bench --only memory`",
              "bench_profile.py": "three regimes' stage profile, 30 s: `skyfix bench --quick --only profile`",
              "bench_integrity.py": "a minute for one short sequence's faults: `skyfix bench --quick --only integrity`"}
ORDER = ["bench_backend.py", "bench_frontend.py", "bench_profile.py", "bench_calibration.py", "bench_odometry.py",
         "bench_sim.py", "bench_accuracy.py"]


def machine() -> dict[str, Any]:
    """The facts a benchmark's figures depend on: CPU, cores, memory, Python, the date."""
    try:
        mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError):
        mem_gib = float("nan")
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gib": round(mem_gib, 1), "python": sys.version.split()[0],
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def run_bench(*, quick: bool = False, json_path: Path | None = None, only: list[str] | None = None) -> int:
    bdir = ROOT / "benchmarks"
    if not bdir.is_dir():
        raise SkyfixError(f"{bdir}: no benchmarks folder (skyfix bench runs from a source checkout)")
    scripts = sorted(bdir.glob("bench_*.py"), key=lambda p: (ORDER.index(p.name) if p.name in ORDER else 99, p.name))
    if only:
        scripts = [s for s in scripts if any(o in s.name for o in only)]
    fd, tmp = tempfile.mkstemp(suffix=".json")
    os.close(fd)
    os.unlink(tmp)
    env = {**os.environ, "SKYFIX_BENCH_JSON": tmp, "PYTHONPATH": str(ROOT)}
    failures = []
    t0 = time.perf_counter()
    raw: dict[str, str] = {}
    elapsed: dict[str, float] = {}
    for s in scripts:
        text = s.read_text()
        q = quick and "--quick" in text
        if quick and not q:
            print(f"== {s.name}: skipped in --quick (it has no quick mode)", flush=True)
            continue
        if quick and s.name in QUICK_SKIP and not only:
            print(f"== {s.name}: skipped in --quick ({QUICK_SKIP[s.name]})", flush=True)
            continue
        if not quick and s.name in FULL_SKIP and not only:
            print(f"== {s.name}: skipped ({FULL_SKIP[s.name]})", flush=True)
            continue
        extra = [] if quick or only else FULL_ARGS.get(s.name, [])
        print(f"== {s.name}{' --quick' if q else ''}{' ' + ' '.join(extra) if extra else ''}", flush=True)
        ts = time.perf_counter()
        r = subprocess.run([sys.executable, str(s)] + (["--quick"] if q else []) + extra, env=env, cwd=ROOT,
                           stdout=subprocess.PIPE, text=True)
        sys.stdout.write(r.stdout)
        elapsed[s.name] = round(time.perf_counter() - ts, 1)
        print(f"== {s.name}: {elapsed[s.name]} s", flush=True)
        if "Recorder(" not in text:
            raw[s.name] = r.stdout  # a script that prints its own table: kept verbatim
        if r.returncode != 0:
            failures.append(s.name)
    data = json.loads(Path(tmp).read_text()) if Path(tmp).exists() else {"figures": []}
    data.setdefault("figures", [])
    if "machine" not in data:
        data["machine"] = machine()
    data["printed"] = raw
    data["quick"] = quick
    data["total_s"] = round(time.perf_counter() - t0, 1)
    data["script_s"] = elapsed
    data["failed"] = failures
    if json_path is not None:
        from fusion.io.csvtable import atomic_write_text

        atomic_write_text(Path(json_path), json.dumps(data, indent=1, allow_nan=False))
        print(f"wrote {json_path}: {len(data['figures'])} figures in {data['total_s']} s")
    Path(tmp).unlink(missing_ok=True)
    if failures:
        print(f"failed: {', '.join(failures)}", file=sys.stderr)
        return 1
    return 0
