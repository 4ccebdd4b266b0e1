"""GPS bursts from the flagged steps between consecutive fixes (backend/screen.py, stage 2).

A burst is a jump of the GPS (less the odometry) away and one back that cancel. Multipath often ramps in
or out over two fixes, so an edge is a flagged step alone or with its neighbouring step inside the burst;
the pairs of edges are taken largest first, each step and each fix in one burst at most. Taken in time
order instead, a small jump and back just before a large burst (sim set-like seed 12: 2.8 m at GPS fixes
55-57, a 6.5-m burst ramping in at 57-58 and out at 64-65) used up the large burst's entry, and its fixes
were kept.
"""

from __future__ import annotations

import numpy as np

from backend.dead_reckoning import Steps


def _edges(st: Steps, k: int, inward: int, stop: int) -> list[tuple[np.ndarray, float]]:
    """Step ``k`` alone, and with its neighbour towards the burst's inside (``inward`` +1 or -1) where that
    neighbour is the step between the next consecutive fixes and short of step ``stop``: (jump, variance)."""
    out = [(st.d[k], float(st.var[k]))]
    j = k + inward
    if 0 <= j < len(st.m) and st.m[j] == st.m[k] + inward and (j < stop if inward > 0 else j > stop):
        out.append((st.d[k] + st.d[j], float(st.var[k] + st.var[j])))
    return out


def burst_pairs(tg: np.ndarray, st: Steps, flagged: list[int], v1: float, gate: float, *, min_size_m: float,
                cancel: float, max_s: float) -> list[tuple[int, int, float]]:
    """The bursts among the ``flagged`` steps of ``st`` (backend.dead_reckoning.Steps; ``tg`` the fixes'
    times): pairs (k, k2, size m) whose edges are at least ``min_size_m``, cancel to ``cancel`` of it, pass
    ``gate`` against the GPS white variance ``v1`` (twice) and their own, and span at most ``max_s``; the
    largest first, no step or fix in two of them, in time order."""
    cands = []
    for n, k in enumerate(flagged):
        for k2 in flagged[n + 1:]:
            if tg[st.m[k2]] - tg[st.m[k] + 1] > max_s:
                continue
            best = 0.0
            for e, ve in _edges(st, k, +1, k2 - 1):
                for x, vx in _edges(st, k2, -1, k + 1):
                    r = e + x
                    size = max(float(np.hypot(*e)), float(np.hypot(*x)))
                    if (size >= min_size_m and float(np.hypot(*r)) <= cancel * size
                            and float(r @ r) / (2 * v1 + ve + vx) <= gate):
                        best = max(best, size)
            if best > 0.0:
                cands.append((best, k, k2))
    used: set[int] = set()
    spans: list[tuple[int, int]] = []
    out = []
    for size, k, k2 in sorted(cands, key=lambda c: -c[0]):
        a, b = int(st.m[k]) + 1, int(st.m[k2])
        if k in used or k2 in used or any(a <= y and x <= b for x, y in spans):
            continue
        used |= {k, k2}
        spans.append((a, b))
        out.append((k, k2, size))
    return sorted(out)
