"""The online loop's rule for fixes its gate refused (fusion.pipeline._agree): several refused fixes
whose offsets from their priors agree point at the estimate, scattered ones at the matcher."""

from __future__ import annotations

import numpy as np

from fusion.core.types import AbsoluteFix
from fusion.pipeline import _agree


def _rejected(offsets: list[tuple[float, float]], sigma: float = 0.2) -> list:
    cov = np.eye(2) * sigma**2
    return [(k, AbsoluteFix(k, float(k), 0.0, 0.0, cov), np.array(d)) for k, d in enumerate(offsets)]


def test_the_same_offset_agrees_within_noise_and_drift() -> None:
    assert _agree(_rejected([(2.0, 0.1), (2.2, -0.1), (1.9, 0.3)]))


def test_scattered_offsets_do_not_agree() -> None:
    assert not _agree(_rejected([(2.0, 0.0), (2.1, 0.0), (-7.0, 0.5)]))  # one aliased 9 m the other way
    assert not _agree(_rejected([(2.0, 0.0), (0.0, 2.0)]))
