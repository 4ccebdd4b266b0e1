"""Test helpers over backend.synthetic: run a back end on a synthetic sequence and score it."""

from __future__ import annotations

import numpy as np

from backend.synthetic import SyntheticSequence
from fusion.core.types import Estimate
from fusion.evaluate import sigma_errors


def positions(est: list[Estimate]) -> np.ndarray:
    return np.array([[e.x, e.y] for e in est])


def errors_m(seq: SyntheticSequence, est: list[Estimate]) -> np.ndarray:
    """Horizontal error (m) per frame against the truth; checks one estimate per frame, in order."""
    assert [e.frame for e in est] == [int(f) for f in seq.frame_ids]
    return seq.errors_m(positions(est))


def mahalanobis_2d(seq: SyntheticSequence, est: list[Estimate]) -> np.ndarray:
    """Per frame, the 2-D error in sigmas of the estimate's own xy covariance."""
    return sigma_errors(positions(est) - seq.truth_xy, np.array([e.cov[:2, :2] for e in est]))
