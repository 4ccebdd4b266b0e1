"""How far does the camera odometry alone drift? The pairs a run used, chained against the truth.

For each (run folder, simulated sequence) pair: the run's ``odometry.csv`` chained from the first true pose
(a frame without a pair starts again from its true pose, counted), against ``truth.csv``:

- ``final``: the chain's end position error over the distance travelled (%);
- ``segments``: the relative translational error of KITTI's odometry benchmark, over all segments of
  ``--lengths`` metres (every 5th frame a start): the segment's displacement in its first pose's own frame,
  chain against truth, over the length (%); and the heading error over those segments (deg per 100 m);
- ``ground scale``: the median ratio of the ground source's step length to the true one (pairs of 0.3 m or
  more), whose bias is a scale drift.

    python benchmarks/bench_drift.py RUN SEQ [RUN SEQ ...] [--lengths 50 100]

e.g. ``RUN`` = the folder ``skyfix smooth SEQ --out RUN`` wrote. Pooled per regime (the sequence folder's
name without its ``-seed``).
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._common import true_step  # noqa: E402
from frontend.odometry.common import integrate  # noqa: E402
from fusion.core.types import wrap_angle  # noqa: E402
from fusion.io.run import read_odometry_csv  # noqa: E402
from fusion.sim import load_truth  # noqa: E402


def chained(run: Path, seq: Path) -> tuple[SimpleNamespace, SimpleNamespace, np.ndarray, int, list[float]]:
    """The chain's poses (x, y, yaw per frame), the truth's, the cumulative true distance (m), the frames
    started again from the truth, and the ground pairs' length ratios."""
    tr = load_truth(seq)
    idx = {int(f): k for k, f in enumerate(tr.frame)}
    pairs = {d.frame_j: d for d in read_odometry_csv(run / "odometry.csv")}
    est = np.zeros((len(tr.t), 3))
    est[0] = tr.x[0], tr.y[0], tr.yaw[0]
    restarts, ratios = 0, []
    for k in range(1, len(tr.t)):
        d = pairs.get(int(tr.frame[k]))
        if d is None or idx.get(d.frame_i) != k - 1:
            est[k] = tr.x[k], tr.y[k], tr.yaw[k]
            restarts += 1
            continue
        est[k] = integrate([d], *est[k - 1])[1]
        true_len = float(np.hypot(*true_step(tr, k - 1, k)[:2]))
        if d.source == "ground" and true_len >= 0.3:
            ratios.append(math.hypot(d.dx, d.dy) / true_len)
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(tr.x), np.diff(tr.y)))])
    chain = SimpleNamespace(x=est[:, 0], y=est[:, 1], yaw=est[:, 2])
    return chain, SimpleNamespace(x=tr.x, y=tr.y, yaw=tr.yaw), dist, restarts, ratios


def segment_errors(est: SimpleNamespace, truth: SimpleNamespace, dist: np.ndarray, length: float
                   ) -> tuple[list[float], list[float]]:
    """Relative translational (fraction of ``length``) and heading (rad) errors of its segments: each
    segment's motion in its first pose's own axes (``true_step``), chain against truth."""
    te, re_ = [], []
    for i in range(0, len(dist), 5):
        j = int(np.searchsorted(dist, dist[i] + length))
        if j >= len(dist):
            break
        (ex, ey, eyaw), (tx, ty, tyaw) = true_step(est, i, j), true_step(truth, i, j)
        te.append(math.hypot(ex - tx, ey - ty) / length)
        re_.append(abs(float(wrap_angle(eyaw - tyaw))))
    return te, re_


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pairs", nargs="+", type=Path, metavar="RUN SEQ")
    ap.add_argument("--lengths", type=float, nargs="+", default=[50.0, 100.0])
    a = ap.parse_args(argv)
    if len(a.pairs) % 2:
        ap.error("give RUN SEQ pairs")
    pooled: dict[str, dict[str, list[float]]] = {}
    head = f"{'sequence':18s} {'dist':>7s} {'restarts':>8s} {'final':>7s} " + " ".join(
        f"{f'{L:g} m':>8s} {'deg/100m':>9s}" for L in a.lengths) + f" {'ground scale':>12s}"
    print(head)
    for run, seq in zip(a.pairs[::2], a.pairs[1::2], strict=True):
        est, truth, dist, restarts, ratios = chained(run, seq)
        final = 100.0 * math.hypot(est.x[-1] - truth.x[-1], est.y[-1] - truth.y[-1]) / max(float(dist[-1]), 1e-9)
        regime = re.sub(r"-\d+$", "", seq.name)
        pool = pooled.setdefault(regime, {"final": [], "ratio": [], **{f"t{L:g}": [] for L in a.lengths},
                                          **{f"r{L:g}": [] for L in a.lengths}})
        pool["final"].append(final)
        pool["ratio"] += ratios
        cells = []
        for L in a.lengths:
            te, r = segment_errors(est, truth, dist, L)
            pool[f"t{L:g}"] += te
            pool[f"r{L:g}"] += r
            cells.append(f"{100 * np.mean(te) if te else math.nan:7.2f}% "
                         f"{math.degrees(np.mean(r)) * 100 / L if r else math.nan:9.2f}")
        print(f"{seq.name:18s} {dist[-1]:6.0f}m {restarts:8d} {final:6.2f}% " + " ".join(cells)
              + f" {np.median(ratios) if ratios else math.nan:12.4f}")
    for regime, p in pooled.items():
        cells = [f"{100 * np.mean(p[f't{L:g}']) if p[f't{L:g}'] else math.nan:7.2f}% "
                 f"{math.degrees(np.mean(p[f'r{L:g}'])) * 100 / L if p[f'r{L:g}'] else math.nan:9.2f}"
                 for L in a.lengths]
        print(f"{regime + ' (pooled)':18s} {'':7s} {'':8s} {np.mean(p['final']):6.2f}% " + " ".join(cells)
              + f" {np.median(p['ratio']) if p['ratio'] else math.nan:12.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
