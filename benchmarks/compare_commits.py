"""Speed of ``skyfix localize`` at two commits, alternated in one window: the ratio, not the clock.

This machine's speed varies by 1.5-2x from hour to hour and by 10 % from run to run, so a frames/s
figure from one hour says little against another hour's. This runs the working tree ("head") and a
git revision ("base", exported to a temporary folder with ``git archive``) one after the other,
``--rounds`` times, each time on the same sequences (the ``set-like`` seeds of the benchmarks'
cache, simulated when missing) in a fresh process, through that tree's own ``[pipeline]``
measurement (``bench_frontend.pipeline_throughput``, so the base must have it: f0576ba and later), and
prints per round the frames per second of the whole command and the process CPU per frame
(``time.process_time``, both cores), then the ratios head / base:

    .venv/bin/python benchmarks/compare_commits.py --base 7d22bc5
    .venv/bin/python benchmarks/compare_commits.py --base HEAD~3 --seeds 12 --rounds 4

Both trees run with this checkout's virtual environment. Not part of ``skyfix bench`` (it needs a
base revision).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._common import CACHE, simulated  # noqa: E402

# in a fresh interpreter whose sys.path starts at the tree being measured: that tree's own
# [pipeline] measurement (bench_frontend.pipeline_throughput: the whole command, every frame)
_RUN = """
import json, sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from benchmarks.bench_frontend import pipeline_throughput
c0 = time.process_time()
r = pipeline_throughput([Path(p) for p in sys.argv[2:]])
print(json.dumps({"frames": r["frames"], "wall_fps": r["wall_fps"], "cpu_s": time.process_time() - c0}))
"""


def export(rev: str, dest: Path) -> None:
    """The tree of ``rev`` (this repository) written to ``dest``."""
    try:
        tar = subprocess.run(["git", "-C", str(ROOT), "archive", "--format=tar", rev], check=True,
                             capture_output=True).stdout
    except subprocess.CalledProcessError as e:
        raise SystemExit(f"compare_commits: git archive {rev}: {e.stderr.decode().strip()}") from None
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True)


def measure(tree: Path, seqs: list[Path]) -> dict[str, float]:
    out = subprocess.run([sys.executable, "-c", _RUN, str(tree), *map(str, seqs)], check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", required=True, help="git revision to compare the working tree against")
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--cache", type=Path, default=CACHE)
    args = ap.parse_args()
    seqs = [simulated(args.cache / f"set-like-{s}", "set-like", s) for s in args.seeds]
    with tempfile.TemporaryDirectory(prefix="skyfix-base-") as tmp:
        base = Path(tmp)
        export(args.base, base)
        fps: dict[str, list[float]] = {"base": [], "head": []}
        cpu: dict[str, list[float]] = {"base": [], "head": []}
        for k in range(args.rounds):
            for name, tree in (("base", base), ("head", ROOT)):
                m = measure(tree, seqs)
                fps[name].append(m["wall_fps"])
                cpu[name].append(1e3 * m["cpu_s"] / m["frames"])
                print(f"round {k + 1} {name:>4} ({args.base if name == 'base' else 'working tree'}): "
                      f"{fps[name][-1]:6.2f} frames/s, {cpu[name][-1]:6.1f} ms CPU per frame", flush=True)
    mean = {n: sum(v) / len(v) for n, v in fps.items()}
    mcpu = {n: sum(v) / len(v) for n, v in cpu.items()}
    per_round = ", ".join(f"{h / b:.2f}" for h, b in zip(fps["head"], fps["base"], strict=True))
    print(f"mean: base {mean['base']:.2f} frames/s, head {mean['head']:.2f} frames/s: "
          f"head/base {mean['head'] / mean['base']:.3f}x (per round {per_round})")
    print(f"CPU per frame: base {mcpu['base']:.1f} ms, head {mcpu['head']:.1f} ms: "
          f"head/base {mcpu['head'] / mcpu['base']:.3f}x")


if __name__ == "__main__":
    main()
