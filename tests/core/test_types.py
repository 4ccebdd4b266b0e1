from __future__ import annotations

import numpy as np
import pytest

from fusion.core.types import AbsoluteFix, Estimate, GpsFix, OdometryDelta, wrap_angle


def test_covariances_are_validated_and_read_only() -> None:
    f = AbsoluteFix(1, 0.5, 10.0, 20.0, [[0.04, 0.01], [0.01, 0.09]])
    assert not f.cov.flags.writeable
    with pytest.raises(ValueError, match="not symmetric"):
        AbsoluteFix(1, 0.5, 10.0, 20.0, [[0.04, 0.02], [0.01, 0.09]])
    with pytest.raises(ValueError, match="positive definite"):
        AbsoluteFix(1, 0.5, 10.0, 20.0, [[0.04, 0.1], [0.1, 0.09]])
    with pytest.raises(ValueError, match="2x2"):
        AbsoluteFix(1, 0.5, 10.0, 20.0, np.eye(3))
    with pytest.raises(ValueError, match="non-finite"):
        Estimate(1, 0.0, 0.0, 0.0, 0.0, np.diag([1.0, np.nan, 1.0]))
    # a 3x3 whose 2x2 minors are positive but whose determinant is not
    bad = np.array([[1.0, 0.9, 0.9], [0.9, 1.0, -0.9], [0.9, -0.9, 1.0]])
    assert np.linalg.eigvalsh(bad).min() < 0
    with pytest.raises(ValueError, match="positive definite"):
        OdometryDelta(0, 1, 1.0, 0.0, 0.0, bad)
    rng = np.random.default_rng(0)
    for _ in range(200):  # agreement with the eigenvalue test on random symmetric matrices
        a = rng.normal(size=(3, 3))
        m = a @ a.T - rng.uniform(0, 1.5) * np.eye(3)
        pd = bool(np.linalg.eigvalsh(m).min() > 0)
        try:
            Estimate(0, 0.0, 0.0, 0.0, 0.0, m)
            assert pd
        except ValueError:
            assert not pd


def test_gps_fix_checks() -> None:
    with pytest.raises(ValueError, match="sigma_m"):
        GpsFix(0.0, 1.0, 2.0, 0.0)
    with pytest.raises(ValueError, match="non-finite"):
        GpsFix(float("nan"), 1.0, 2.0, 1.0)


def test_wrap_angle() -> None:
    assert wrap_angle(3 * np.pi / 2) == pytest.approx(-np.pi / 2)
    np.testing.assert_allclose(wrap_angle(np.array([0.1, 2 * np.pi + 0.1])), [0.1, 0.1])
