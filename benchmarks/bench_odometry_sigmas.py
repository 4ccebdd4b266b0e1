"""Are the odometry's sigmas honest? Per source and regime, each pair's error against the truth divided by
its own sigma.

For each (run folder, simulated sequence) pair: the run's ``odometry.csv`` against the sequence's
``truth.csv``, the error of each pair in the frame of its first frame (along, across, yaw). Printed per
regime (the sequence folder's name without its ``-seed``) and source: pairs, the normalised errors' rms
per axis (1 is honest; the target is 0.7-1.5), the largest, the pairs beyond 5 sigma, and the errors'
95th percentiles in metres and degrees.

    python benchmarks/bench_odometry_sigmas.py RUN SEQ [RUN SEQ ...]

e.g. ``RUN`` = the folder ``skyfix smooth SEQ --out RUN`` wrote.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import true_step  # noqa: E402
from fusion.core.types import wrap_angle  # noqa: E402
from fusion.io.run import read_odometry_csv  # noqa: E402
from fusion.sim import load_truth  # noqa: E402


def pair_errors(run: Path, seq: Path) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """source -> [(error (along, across, yaw), sigma (same))] for the pairs of ``run/odometry.csv``."""
    tr = load_truth(seq)
    idx = {int(f): k for k, f in enumerate(tr.frame)}
    out: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for d in read_odometry_csv(run / "odometry.csv"):
        if d.frame_i not in idx or d.frame_j not in idx:
            continue
        true = true_step(tr, idx[d.frame_i], idx[d.frame_j])
        e = np.array([d.dx - true[0], d.dy - true[1], wrap_angle(d.dyaw - true[2])])
        out.setdefault(d.source, []).append((e, np.sqrt(np.diag(np.asarray(d.cov)))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", type=Path, help="RUN SEQ [RUN SEQ ...]")
    a = ap.parse_args(argv)
    if len(a.pairs) % 2:
        ap.error("give the run folders and sequences in pairs: RUN SEQ [RUN SEQ ...]")
    table: dict[tuple[str, str], list[tuple[np.ndarray, np.ndarray]]] = {}
    for run, seq in zip(a.pairs[::2], a.pairs[1::2], strict=True):
        regime = re.sub(r"-\d+$", "", seq.name)
        for src, rows in pair_errors(run, seq).items():
            table.setdefault((regime, src), []).extend(rows)
    print(f"{'regime':12s} {'source':10s} {'pairs':>5s} | rms along across yaw | max along across yaw | >5 sigma"
          " | p95 xy (m), yaw (deg)")
    for (regime, src), rows in sorted(table.items()):
        e = np.array([r[0] for r in rows])
        n = e / np.array([r[1] for r in rows])
        rms, mx = np.sqrt((n**2).mean(axis=0)), np.abs(n).max(axis=0)
        print(f"{regime:12s} {src:10s} {len(rows):5d} | {rms[0]:5.2f} {rms[1]:5.2f} {rms[2]:5.2f} | "
              f"{mx[0]:5.1f} {mx[1]:5.1f} {mx[2]:5.1f} | {int((np.abs(n) > 5).any(axis=1).sum()):3d} | "
              f"{np.percentile(np.hypot(e[:, 0], e[:, 1]), 95):.2f} m, "
              f"{math.degrees(float(np.percentile(np.abs(e[:, 2]), 95))):.2f} deg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
