"""Noise-model order, covariance rotation, the exact Gauss-Markov decomposition, the biased GPS factor."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from backend import factors as fx


def test_pose2_sigmas_are_in_gtsam_order_x_y_theta():
    m = fx.pose2_sigmas(1.0, 2.0, 0.1)
    np.testing.assert_allclose(m.sigmas(), [1.0, 2.0, 0.1], atol=1e-12)


def test_world_covariance_rotates_a_body_marginal():
    # a node at heading 90 deg, tightly held sideways (body y): in the world that is the x axis
    g = gtsam.NonlinearFactorGraph()
    g.add(
        gtsam.PriorFactorPose2(fx.frame_key(0), gtsam.Pose2(3, 4, np.pi / 2), fx.pose2_sigmas(1.0, 0.1, 0.01))
    )
    v = gtsam.Values()
    v.insert(fx.frame_key(0), gtsam.Pose2(3, 4, np.pi / 2))
    body = gtsam.Marginals(g, v).marginalCovariance(fx.frame_key(0))
    world = fx.world_covariance(v.atPose2(fx.frame_key(0)), body)
    np.testing.assert_allclose(np.diag(world), [0.01, 1.0, 1e-4], rtol=1e-6)


def _gm_precision_from_factors(t: np.ndarray, s: float, tau: float) -> np.ndarray:
    n = t.size
    phis = [fx.gauss_markov_phi(t[j] - t[j - 1], tau) for j in range(1, n)]
    L = np.zeros((n, n))
    for j in range(1, n):
        w = 1.0 / fx.gauss_markov_link_sigma(s, phis[j - 1]) ** 2
        L[j, j] += w
        L[j - 1, j - 1] += w
        L[j, j - 1] -= w
        L[j - 1, j] -= w
    for j in range(n):
        L[j, j] += fx.gauss_markov_node_precision(
            s, phis[j - 1] if j > 0 else None, phis[j] if j < n - 1 else None
        )
    return L


@pytest.mark.parametrize("seed", [0, 1])
def test_gauss_markov_factors_are_the_exact_prior(seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5, 40.0, size=12))
    s, tau = 3.0, 60.0
    cov = s**2 * np.exp(-np.abs(t[:, None] - t[None, :]) / tau)  # the GM process's covariance
    np.testing.assert_allclose(
        _gm_precision_from_factors(t, s, tau), np.linalg.inv(cov), rtol=1e-9, atol=1e-12
    )


def test_node_precision_is_positive_for_any_phi():
    for a in (1e-9, 0.1, 0.5, 0.99, 1 - 1e-9):
        for b in (1e-9, 0.3, 0.9, 1 - 1e-9):
            assert fx.gauss_markov_node_precision(3.0, a, b) > 0


def test_biased_gps_factor_measures_position_plus_bias():
    anchor = np.array([10.0, -5.0])
    bias = np.array([2.0, -1.5])
    pose = gtsam.Pose2(12.0, -3.0, 0.7)
    z = np.array([pose.x(), pose.y()]) + bias
    f = fx.gps_biased_factor(fx.bias_key(0), fx.frame_key(0), z, anchor, 0.7, 1.0, "gaussian", 1.345)
    v = gtsam.Values()
    v.insert(fx.bias_key(0), gtsam.Pose2(anchor[0] - bias[0], anchor[1] - bias[1], 0.0))
    v.insert(fx.frame_key(0), pose)
    assert f.error(v) < 1e-18
    v.update(fx.frame_key(0), gtsam.Pose2(13.0, -3.0, 0.7))  # 1 m off in x: whitened error 1 -> 0.5
    assert f.error(v) == pytest.approx(0.5, rel=1e-9)


def test_unknown_kernel_names_the_supported_ones():
    with pytest.raises(ValueError, match="huber"):
        fx.robust(gtsam.noiseModel.Isotropic.Sigma(2, 1.0), "tukey", 1.0)
