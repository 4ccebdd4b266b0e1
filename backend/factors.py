"""The one place where measurements become gtsam factors and noise models.

Conventions:

- Keys: ``frame_key(i)`` is the Pose2 of the i-th frame in time order (not its frame id),
  ``gps_key(j)`` a Pose2 node at the time of the j-th used GPS fix, ``bias_key(b)`` the Pose2 that
  stands for the GPS bias of block ``b`` (see below).
- Poses are ``gtsam.Pose2(x_m, y_m, yaw_rad)`` of the body in a *local* world frame: the working CRS
  (x east, y north) shifted by an origin so that the numbers stay small (UTM coordinates are 1e5-1e6 m).
- gtsam's Pose2 tangent order is (x, y, theta), in the body frame. Every noise model here is built by
  a helper that says so; graph code never writes a sigma array inline.
- Only built-in C++ factors (BetweenFactorPose2, PriorFactorPose2, PoseTranslationPrior2D): a Python
  CustomFactor costs O(|Values|) per call inside the optimisers.

The GPS bias (deps-notes, "A slowly varying GPS bias with built-in factors only"): the bias node of
block b is a Pose2 ``C_b = (o_b - bias_b, 0)`` whose rotation is pinned to 0 and whose translation is
the block's anchor ``o_b`` (its first GPS position, local frame) minus the bias. Then
``between(C_b, X) = C_b^-1 X`` has translation ``t_X + bias_b - o_b``, so a BetweenFactorPose2 with
measured translation ``z - o_b`` and a huge theta sigma is the measurement ``z = t_X + bias_b + noise``.
The anchor keeps the lever ``|t_X - translation(C_b)|`` small, so the pinned rotation (sigma
``BIAS_THETA_PIN_RAD``) cannot leak into positions.

The Gauss-Markov prior of the bias, exactly, with built-in factors: for b_j = phi_j b_{j-1} + w_j,
var(w_j) = s^2 (1 - phi_j^2), the joint density's exponent expands as
``sum_j [phi_j (b_j - b_{j-1})^2 + (1 - phi_j) b_j^2 - phi_j (1 - phi_j) b_{j-1}^2] / (s^2 (1 - phi_j^2))``
plus ``b_0^2 / s^2``. So it is a between factor per link with precision ``phi / (s^2 (1 - phi^2))`` and
a prior on every node with precision (see :func:`gauss_markov_node_precision`)
``[1/s^2 or 1/(s^2 (1 + phi_left))] - [phi_right / (s^2 (1 + phi_right)) or 0]``, which is positive.
"""

from __future__ import annotations

import math
from dataclasses import replace

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, G, X

from fusion.core.types import AbsoluteFix, OdometryDelta

#: rotation pin of the bias nodes (rad); the anchor keeps its lever arm to tens of metres
BIAS_THETA_PIN_RAD = 1e-4
#: "free" sigma: heading of a position-only measurement, position of a heading-only prior
FREE_THETA_SIGMA_RAD = 1e3
FREE_POSITION_SIGMA_M = 1e4
#: position sigma of the first frame's heading prior: loose, but keeps iSAM2's Cholesky well conditioned
#: while no absolute measurement has arrived (1e4 m against 1 cm odometry made it indeterminate)
FIRST_POSITION_SIGMA_M = 100.0

KERNELS = ("gaussian", "huber", "cauchy")
#: added to a sub-interval's Pose2 covariance (order x, y, theta; m^2, m^2, rad^2) to keep it positive definite
POSE2_COV_FLOOR = np.diag([1e-3**2, 1e-3**2, 1e-4**2])


def frame_key(i: int) -> int:
    """Key of the i-th frame's Pose2 (i counts frames in time order)."""
    return X(i)


def gps_key(j: int) -> int:
    """Key of the Pose2 node at the time of the j-th GPS fix used."""
    return G(j)


def bias_key(b: int) -> int:
    """Key of the bias node of GPS block b."""
    return C(b)


# ---------------------------------------------------------------------------------------------------
# noise models


def pose2_sigmas(x_m: float, y_m: float, theta_rad: float) -> gtsam.noiseModel.Diagonal:
    """A diagonal Pose2 noise model in gtsam's tangent order (x, y, theta), body frame; m, m, rad."""
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([x_m, y_m, theta_rad], dtype=np.float64))


def pose2_covariance(cov_xy_theta: np.ndarray) -> gtsam.noiseModel.Gaussian:
    """A full Pose2 noise model from a 3x3 covariance in gtsam's order (x, y, theta); m^2, rad^2."""
    c = np.asarray(cov_xy_theta, dtype=np.float64)
    if c.shape != (3, 3):
        raise ValueError(f"Pose2 covariance must be 3x3 (x, y, theta), got {c.shape}")
    return gtsam.noiseModel.Gaussian.Covariance(c)


def position_covariance(cov_xy: np.ndarray) -> gtsam.noiseModel.Gaussian:
    """A 2-D position noise model from a 2x2 world-frame covariance (x east, y north), m^2."""
    c = np.asarray(cov_xy, dtype=np.float64)
    if c.shape != (2, 2):
        raise ValueError(f"position covariance must be 2x2, got {c.shape}")
    return gtsam.noiseModel.Gaussian.Covariance(c)


def position_with_free_heading(sigma_m: float) -> gtsam.noiseModel.Diagonal:
    """A Pose2 model (x, y, theta) that constrains position by ``sigma_m`` and leaves theta free."""
    return pose2_sigmas(sigma_m, sigma_m, FREE_THETA_SIGMA_RAD)


def heading_only(sigma_rad: float) -> gtsam.noiseModel.Diagonal:
    """A Pose2 model (x, y, theta) that constrains heading by ``sigma_rad`` and leaves position free."""
    return pose2_sigmas(FREE_POSITION_SIGMA_M, FREE_POSITION_SIGMA_M, sigma_rad)


def bias_model(sigma_m: float) -> gtsam.noiseModel.Diagonal:
    """A Pose2 model (x, y, theta) for bias nodes: ``sigma_m`` on the bias, the rotation pinned."""
    return pose2_sigmas(sigma_m, sigma_m, BIAS_THETA_PIN_RAD)


def robust(model: gtsam.noiseModel.Base, kernel: str, k: float) -> gtsam.noiseModel.Base:
    """Wrap ``model`` in a robust kernel: ``gaussian`` (none), ``huber`` or ``cauchy`` with parameter k
    (in whitened units, i.e. sigmas)."""
    if kernel == "gaussian":
        return model
    if kernel == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), model)
    if kernel == "cauchy":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(k), model)
    raise ValueError(f"unknown robust kernel {kernel!r}; supported: {', '.join(KERNELS)}")


# ---------------------------------------------------------------------------------------------------
# Gauss-Markov bias


def gauss_markov_phi(dt_s: float, tau_s: float) -> float:
    """The correlation exp(-dt/tau) of a first-order Gauss-Markov process over dt (clipped to (0, 1))."""
    return float(np.clip(np.exp(-max(dt_s, 0.0) / tau_s), 1e-9, 1.0 - 1e-9))


def gauss_markov_link_sigma(sigma_m: float, phi: float) -> float:
    """Sigma (m) of the between factor (b_j - b_{j-1}) in the exact decomposition of the GM prior."""
    return float(sigma_m * np.sqrt((1.0 - phi * phi) / phi))


def gauss_markov_node_precision(sigma_m: float, phi_left: float | None, phi_right: float | None) -> float:
    """Precision (1/m^2) of the prior on one bias node, given the phi of its left/right links (None
    where the node has no such link). Positive for all phi in (0, 1)."""
    s2 = sigma_m * sigma_m
    p = 1.0 / s2 if phi_left is None else 1.0 / (s2 * (1.0 + phi_left))
    if phi_right is not None:
        p -= phi_right / (s2 * (1.0 + phi_right))
    return p


# ---------------------------------------------------------------------------------------------------
# factors


def odometry_pose(delta: OdometryDelta) -> gtsam.Pose2:
    """The relative motion of an odometry record as a Pose2 (body frame of frame_i)."""
    return gtsam.Pose2(delta.dx, delta.dy, delta.dyaw)


def between_factor(
    key_i: int, key_j: int, rel: gtsam.Pose2, cov_xy_theta: np.ndarray
) -> gtsam.BetweenFactorPose2:
    """X_i^-1 X_j = rel, with a 3x3 covariance in the body frame of i, order (x, y, theta)."""
    return gtsam.BetweenFactorPose2(key_i, key_j, rel, pose2_covariance(cov_xy_theta))


def motion_prior_cov(sigma_m: float, sigma_yaw_rad: float) -> np.ndarray:
    """The 3x3 (x, y, theta) covariance of the zero-motion prior used where odometry is missing."""
    return np.diag([sigma_m**2, sigma_m**2, sigma_yaw_rad**2])


def fix_corr_factor(lags_s: np.ndarray, corr: float, tau_s: float) -> float:
    """The variance factor of one fix for the correlation of fix errors in time, ``rho(lag) = corr *
    exp(-lag / tau_s)``: ``1 + sum_j rho(|t - t_j|)`` over the other fixes' lags (s). A run of n fixes
    whose errors are correlated carries the information of n / factor independent ones (the variance of
    the mean of correlated errors, 1 + sum of the correlations), at 1.6 Hz as at 10 Hz."""
    lags = np.abs(np.asarray(lags_s, dtype=np.float64))
    lags = lags[lags < FIX_CORR_HORIZON * tau_s]
    return 1.0 + corr * float(np.exp(-lags / tau_s).sum())


#: fixes further apart than this many time constants add less than e^-6 each: left out of the sum
FIX_CORR_HORIZON = 6.0


def correlated_fix(fix: AbsoluteFix, gap_s: float | None, corr: float, tau_s: float) -> AbsoluteFix:
    """Causal: ``fix`` with its covariance scaled for the correlation with the previous fix's error,
    rho = corr * exp(-gap_s / tau_s), by the AR(1) factor (1 + rho) / (1 - rho). The batch sums over all
    its neighbours instead (:func:`decorrelated_fixes`); a causal sum over the past only would give the
    first fix of a run full weight and its followers less. ``gap_s`` None: no previous fix, unchanged."""
    if gap_s is None or corr <= 0.0:
        return fix
    rho = corr * math.exp(-max(gap_s, 0.0) / tau_s)
    return replace(fix, cov=np.asarray(fix.cov, dtype=np.float64) * ((1.0 + rho) / (1.0 - rho)))


def decorrelated_fixes(fixes: list[AbsoluteFix], corr: float, tau_s: float) -> list[AbsoluteFix]:
    """Batch: every fix scaled by :func:`fix_corr_factor` for all the other fixes, on both sides."""
    if corr <= 0.0 or len(fixes) < 2:
        return list(fixes)
    t = np.array([f.t for f in fixes], dtype=np.float64)
    order = np.argsort(t)
    ts = t[order]
    w = FIX_CORR_HORIZON * tau_s
    out = list(fixes)
    for n, k in enumerate(order):
        lo, hi = np.searchsorted(ts, ts[n] - w), np.searchsorted(ts, ts[n] + w)
        lags = np.delete(ts[lo:hi], n - lo) - ts[n]
        out[k] = replace(fixes[k], cov=np.asarray(fixes[k].cov, dtype=np.float64) * fix_corr_factor(lags, corr, tau_s))
    return out


def acceleration_factor(keys: tuple[int, int, int], dt: tuple[float, float], sigma_mps: float,
                        k: float) -> gtsam.NonlinearFactor:
    """``(t2 - t1) / dt2 - (t1 - t0) / dt1`` (m/s, world frame) of three poses' positions, zero with
    ``sigma_mps`` per axis under a Huber kernel (``k``). A Pose2's position moves by R(theta) d for a
    tangent step (d, dtheta), which gives the Jacobians."""
    c = (1.0 / dt[0], -1.0 / dt[0] - 1.0 / dt[1], 1.0 / dt[1])

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        poses = [values.atPose2(this.keys()[n]) for n in range(3)]
        e = sum((cn * p.translation() for cn, p in zip(c, poses, strict=True)), np.zeros(2))
        if H is not None:
            for n, p in enumerate(poses):
                J = np.zeros((2, 3))
                J[:, :2] = c[n] * p.rotation().matrix()
                H[n] = J
        return np.asarray(e, dtype=np.float64)

    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k),
                                           gtsam.noiseModel.Isotropic.Sigma(2, sigma_mps))
    return gtsam.CustomFactor(noise, list(keys), error)


def fix_factor(
    key: int, fix: AbsoluteFix, origin_xy: np.ndarray, kernel: str, k: float
) -> gtsam.PoseTranslationPrior2D:
    """A visual fix as a position prior on a frame: error t_X - (xy - origin), world 2x2 covariance."""
    z = np.array([fix.x - origin_xy[0], fix.y - origin_xy[1]])
    return gtsam.PoseTranslationPrior2D(key, z, robust(position_covariance(fix.cov), kernel, k))


def gps_position_factor(
    key: int, z_local: np.ndarray, sigma_m: float, kernel: str, k: float
) -> gtsam.PoseTranslationPrior2D:
    """A GPS position (local frame, m) with isotropic ``sigma_m``, without a bias state."""
    model = gtsam.noiseModel.Isotropic.Sigma(2, sigma_m)
    return gtsam.PoseTranslationPrior2D(key, np.asarray(z_local, dtype=np.float64), robust(model, kernel, k))


def gps_biased_factor(
    bias_k: int,
    key: int,
    z_local: np.ndarray,
    anchor_local: np.ndarray,
    yaw_hint_rad: float,
    sigma_m: float,
    kernel: str,
    k: float,
) -> gtsam.BetweenFactorPose2:
    """z = t_X + bias + white noise, through ``between(C_b, X)`` (module docstring). ``yaw_hint_rad``
    is the node's current heading guess: the measured rotation is free (sigma 1e3) but keeping it near
    the node's heading keeps Pose2's log map from rescaling the translation residual."""
    rel = gtsam.Pose2(float(z_local[0] - anchor_local[0]), float(z_local[1] - anchor_local[1]), yaw_hint_rad)
    return gtsam.BetweenFactorPose2(bias_k, key, rel, robust(position_with_free_heading(sigma_m), kernel, k))


def bias_prior_factor(bias_k: int, anchor_local: np.ndarray, sigma_m: float) -> gtsam.PriorFactorPose2:
    """Zero-mean prior of sigma ``sigma_m`` on the bias of a node anchored at ``anchor_local``."""
    return gtsam.PriorFactorPose2(
        bias_k, gtsam.Pose2(float(anchor_local[0]), float(anchor_local[1]), 0.0), bias_model(sigma_m)
    )


def bias_link_factor(
    bias_a: int, bias_b: int, anchor_a: np.ndarray, anchor_b: np.ndarray, sigma_m: float
) -> gtsam.BetweenFactorPose2:
    """bias_b - bias_a ~ N(0, sigma_m^2) per axis, between two anchored bias nodes."""
    d = np.asarray(anchor_b, dtype=np.float64) - np.asarray(anchor_a, dtype=np.float64)
    return gtsam.BetweenFactorPose2(
        bias_a, bias_b, gtsam.Pose2(float(d[0]), float(d[1]), 0.0), bias_model(sigma_m)
    )


def heading_prior_factor(key: int, guess: gtsam.Pose2, sigma_rad: float) -> gtsam.PriorFactorPose2:
    """A weak heading prior with a loose position prior (FIRST_POSITION_SIGMA_M) around ``guess``: makes a
    single frame, a stationary vehicle or a graph without absolute data solvable."""
    return gtsam.PriorFactorPose2(
        key, guess, pose2_sigmas(FIRST_POSITION_SIGMA_M, FIRST_POSITION_SIGMA_M, sigma_rad)
    )


# ---------------------------------------------------------------------------------------------------
# covariances


def world_covariance(pose: gtsam.Pose2, cov_body: np.ndarray) -> np.ndarray:
    """A Pose2 marginal (3x3, body tangent x, y, theta) rotated into the world frame (x east, y north,
    yaw): ``J C J^T`` with ``J = blockdiag(R(yaw), 1)``, since X * Exp(xi) moves the position by R xi_xy."""
    c, s = np.cos(pose.theta()), np.sin(pose.theta())
    J = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = J @ np.asarray(cov_body, dtype=np.float64) @ J.T
    return 0.5 * (out + out.T)
