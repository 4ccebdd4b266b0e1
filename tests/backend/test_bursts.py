"""GPS bursts from the flagged steps: edges that ramp over two steps, the largest burst first."""

from __future__ import annotations

import numpy as np
import pytest

from backend.bursts import burst_pairs
from backend.dead_reckoning import Steps

KW = dict(min_size_m=2.5, cancel=0.35, max_s=12.0)


def _steps(jumps: dict[int, tuple[float, float]], n: int = 20) -> tuple[np.ndarray, Steps]:
    d = np.zeros((n, 2))
    for k, v in jumps.items():
        d[k] = v
    return np.arange(n + 1, dtype=float), Steps(np.arange(n), d, np.ones(n), np.full(n, 0.05))


def test_a_small_jump_and_back_does_not_take_a_ramped_bursts_entry() -> None:
    """As on sim set-like seed 12: 2.8 m away and back at steps 4 and 7, then a 6.5-m burst ramping in at
    7-8 and out at 14-15, of which only 7 and 15 are flagged. Paired in time order, 4 and 7 made the burst
    and the 6.5-m one was kept; the larger is taken first."""
    tg, st = _steps({4: (2.2, -1.7), 7: (-2.3, 1.2), 8: (-3.8, 0.9), 14: (3.1, -0.8), 15: (3.3, -0.1)})
    pairs = burst_pairs(tg, st, [4, 7, 15], 0.14, 9.21, **KW)
    assert [(k, k2) for k, k2, _ in pairs] == [(7, 15)]
    assert pairs[0][2] == pytest.approx(np.hypot(6.4, -0.9))


def test_one_step_edges_and_two_bursts_apart() -> None:
    tg, st = _steps({2: (3.0, 1.0), 5: (-3.1, -0.9), 12: (0.0, 4.0), 14: (0.2, -4.1)})
    pairs = burst_pairs(tg, st, [2, 5, 12, 14], 0.14, 9.21, **KW)
    assert [(k, k2) for k, k2, _ in pairs] == [(2, 5), (12, 14)]


def test_edges_that_do_not_cancel_or_are_small_make_no_burst() -> None:
    tg, st = _steps({2: (3.0, 0.0), 5: (-1.0, 0.0), 9: (2.0, 0.0), 11: (-1.5, 0.0)})
    assert burst_pairs(tg, st, [2, 5, 9, 11], 0.14, 9.21, **KW) == []  # 3 m not back; 2 m under 2.5 m


def test_a_burst_longer_than_the_limit_is_not_one() -> None:
    tg, st = _steps({1: (4.0, 0.0), 17: (-4.0, 0.0)})
    assert burst_pairs(tg, st, [1, 17], 0.14, 9.21, **KW) == []  # 15 s between its edges
