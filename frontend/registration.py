"""Robust BEV -> aerial-window registration, the camera point in map coordinates, and its covariance.

Sparse matches are fitted with RANSAC (``cv2.estimateAffinePartial2D``: a similarity, the default,
because the BEV is metric; OpenCV 5 has no USAC for it) or MAGSAC/RANSAC (``cv2.findHomography``,
the report's full homography). The camera's ground point (``Bev.origin_px``, below the BEV's
bottom row) is mapped through the fit to window pixels and through the window's georeference to
map metres. Its covariance comes from the fit: the inlier residual variance times the
least-squares parameter covariance, propagated to the extrapolated camera point, then to the world
frame (m^2, x east, y north), with eigenvalues floored at ``min_sigma_m``^2.

A dense alignment (``frontend.matchers.DenseAlignment``) brings its own camera point and pixel
covariance; it is gated on its peak, and refused as ``no-aerial`` when the peak lies at the edge of the
placements the orthophoto covers enough.

Every rejection has a reason string (:data:`REASONS`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from frontend.matchers import DenseAlignment, Matches
from fusion.core.config import RegistrationConfig

REASONS = ("few-matches", "few-inliers", "low-inlier-ratio", "bad-scale", "far-from-prior", "weak-peak",
           "roll-gate", "no-aerial")


@dataclass(frozen=True)
class Registration:
    """The outcome of one registration. ``status``: ``ok`` or one of :data:`REASONS`. ``xy_m``: (2,)
    camera ground point, map metres; ``cov_m2``: 2x2 world-frame covariance; ``yaw_rad``: heading
    implied by the fit (CCW from east); ``A_window_from_bev``: 3x3 BEV px -> window px."""

    status: str
    xy_m: np.ndarray | None = None
    cov_m2: np.ndarray | None = None
    yaw_rad: float = float("nan")
    scale: float = float("nan")
    matches: int = 0
    inliers: int = 0
    residual_px: float = float("nan")
    score: float = float("nan")
    A_window_from_bev: np.ndarray | None = None
    inlier_mask: np.ndarray | None = field(default=None, repr=False)
    detail: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def floor_cov(cov: np.ndarray, min_sigma_m: float) -> np.ndarray:
    """2x2 covariance with every eigenvalue raised to at least ``min_sigma_m``^2 (symmetric result)."""
    c = 0.5 * (np.asarray(cov, dtype=np.float64) + np.asarray(cov, dtype=np.float64).T)
    ev, vec = np.linalg.eigh(c)
    ev = np.maximum(ev, min_sigma_m**2)
    return (vec * ev) @ vec.T


def fit_similarity(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares similarity dst ~ [[a, -b], [b, a]] src + t over (N, 2) points.

    Returns (p = (a, b, tx, ty), cov_p (4x4, from the residual variance), sigma_px)."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    n = len(src)
    J = np.zeros((2 * n, 4))
    J[0::2, 0], J[0::2, 1], J[0::2, 2] = src[:, 0], -src[:, 1], 1.0
    J[1::2, 0], J[1::2, 1], J[1::2, 3] = src[:, 1], src[:, 0], 1.0
    y = dst.reshape(-1)
    p, *_ = np.linalg.lstsq(J, y, rcond=None)
    r = y - J @ p
    dof = max(2 * n - 4, 1)
    s2 = float(r @ r) / dof
    cov_p = s2 * np.linalg.pinv(J.T @ J)
    return p, cov_p, float(np.sqrt(s2))


def _similarity_point_jacobian(o: np.ndarray) -> np.ndarray:
    return np.array([[o[0], -o[1], 1.0, 0.0], [o[1], o[0], 0.0, 1.0]])


def _h_apply(h8: np.ndarray, xy: np.ndarray) -> np.ndarray:
    H = np.append(h8, 1.0).reshape(3, 3)
    p = np.c_[xy, np.ones(len(xy))] @ H.T
    return p[:, :2] / p[:, 2:3]


def _num_jac(h8: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(2N, 8) Jacobian of the homography's point mapping by central differences."""
    J = np.zeros((2 * len(xy), 8))
    for k in range(8):
        e = max(1e-6, 1e-6 * abs(h8[k]))
        hp, hm = h8.copy(), h8.copy()
        hp[k] += e
        hm[k] -= e
        J[:, k] = ((_h_apply(hp, xy) - _h_apply(hm, xy)) / (2 * e)).reshape(-1)
    return J


class Registrar:
    """``register(result, bev, window, prior_xy, prior_cov) -> Registration`` (module docstring)."""

    def __init__(self, cfg: RegistrationConfig) -> None:
        self.cfg = cfg

    # --- common tail: map coordinates, yaw, gates ---------------------------------------------------
    def _finish(self, cam_w_px: np.ndarray, cov_w_px: np.ndarray, fwd_w: np.ndarray, window, prior_xy: np.ndarray,  # noqa: ANN001
                prior_cov: np.ndarray, uncertain_reason: str, **evidence) -> Registration:  # noqa: ANN003
        g = window.georef
        L = g.matrix[:2, :2]
        xy = g.map_from_px(np.asarray(cam_w_px, dtype=np.float64)[None])[0]
        cov = floor_cov(L @ cov_w_px @ L.T, self.cfg.min_sigma_m)
        d = L @ fwd_w
        yaw = float(np.arctan2(d[1], d[0]))
        sig_max = float(np.sqrt(np.linalg.eigvalsh(cov).max()))
        if sig_max > self.cfg.max_fix_sigma_m:
            return Registration(uncertain_reason, xy, cov, yaw, detail=f"fix sigma {sig_max:.2f} m > {self.cfg.max_fix_sigma_m} m",
                                **evidence)
        dxy = xy - np.asarray(prior_xy, dtype=np.float64)
        S = np.asarray(prior_cov, dtype=np.float64) + cov
        m2 = float(dxy @ np.linalg.solve(S, dxy))
        if m2 > self.cfg.max_prior_sigma**2:
            return Registration("far-from-prior", xy, cov, yaw,
                                detail=f"{np.sqrt(m2):.1f} sigma from the prior (gate {self.cfg.max_prior_sigma})",
                                **evidence)
        return Registration("ok", xy, cov, yaw, **evidence)

    def register(self, result: Matches | DenseAlignment | None, bev, window, prior_xy: np.ndarray,  # noqa: ANN001
                 prior_cov: np.ndarray) -> Registration:
        """Fit ``result`` (the matcher's output for ``bev`` and ``window``) and gate it; ``prior_xy`` (2,) map m
        and ``prior_cov`` 2x2 m^2 are the position prior the window was cut around."""
        if result is None:
            return Registration("weak-peak", detail="the dense matcher found no support")
        if isinstance(result, DenseAlignment):
            return self._dense(result, window, prior_xy, prior_cov)
        return self._sparse(result, bev, window, prior_xy, prior_cov)

    # --- dense ---------------------------------------------------------------------------------------
    def _dense(self, a: DenseAlignment, window, prior_xy: np.ndarray, prior_cov: np.ndarray) -> Registration:  # noqa: ANN001
        cfg = self.cfg
        A = np.vstack([a.matrix(), [0.0, 0.0, 1.0]])
        ev: dict[str, Any] = dict(score=a.score, scale=1.0, A_window_from_bev=A)
        if a.at_cover_edge:  # the answer may lie where the orthophoto ends: too little aerial to tell
            return Registration("no-aerial", detail="the peak lies at the edge of the placements with enough "
                                "orthophoto cover", **ev)
        if a.score < cfg.min_score or a.peak_ratio < cfg.min_peak_ratio or a.alias_prob > cfg.max_alias_prob:
            return Registration("weak-peak", detail=f"peak {a.score:.3f} (min {cfg.min_score}), ratio "
                                f"{a.peak_ratio:.3f} (min {cfg.min_peak_ratio}), alias probability "
                                f"{a.alias_prob:.3f} (max {cfg.max_alias_prob})", **ev)
        fwd_w = A[:2, :2] @ np.array([0.0, -1.0])
        return self._finish(np.asarray(a.camera_window_px), np.asarray(a.cov_camera_px), fwd_w, window,
                            prior_xy, prior_cov, "weak-peak", **ev)

    # --- sparse --------------------------------------------------------------------------------------
    def _sparse(self, m: Matches, bev, window, prior_xy: np.ndarray, prior_cov: np.ndarray) -> Registration:  # noqa: ANN001
        cfg = self.cfg
        n = len(m)
        need = max(cfg.min_matches, 4 if cfg.model == "homography" else 2)
        if n < need:
            return Registration("few-matches", matches=n, detail=f"{n} matches < {need}")
        src = m.xy_bev_px.astype(np.float64)
        dst = m.xy_window_px.astype(np.float64)
        o = np.asarray(bev.origin_px, dtype=np.float64)
        cv2.setRNGSeed(0)  # the sampling (cv2's RNG, one per thread): a frame's fit does not depend on earlier calls
        if cfg.model == "similarity":
            M, mask = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=cfg.reproj_px,
                                                  maxIters=cfg.max_iters, confidence=cfg.confidence)
        else:
            method = cv2.USAC_MAGSAC if cfg.method == "magsac" else cv2.RANSAC
            M, mask = cv2.findHomography(src, dst, method, cfg.reproj_px, maxIters=cfg.max_iters,
                                         confidence=cfg.confidence)
        if M is None or mask is None:
            return Registration("few-inliers", matches=n, inliers=0, detail="no consensus")
        inl = mask.reshape(-1).astype(bool)
        k = int(inl.sum())
        if k < cfg.min_inliers:
            return Registration("few-inliers", matches=n, inliers=k, inlier_mask=inl,
                                detail=f"{k} inliers < {cfg.min_inliers}")
        if k / n < cfg.min_inlier_ratio:
            return Registration("low-inlier-ratio", matches=n, inliers=k, inlier_mask=inl,
                                detail=f"inlier ratio {k / n:.2f} < {cfg.min_inlier_ratio}")
        # refit on the inliers (centred for conditioning) and propagate to the camera point
        if cfg.model == "similarity":
            c0 = src[inl].mean(axis=0)
            p, cov_p, sig = fit_similarity(src[inl] - c0, dst[inl])
            a, b, tx, ty = p
            R = np.array([[a, -b], [b, a]])
            A = np.eye(3)
            A[:2, :2] = R
            A[:2, 2] = np.array([tx, ty]) - R @ c0
            Jo = _similarity_point_jacobian(o - c0)
            cam = Jo @ p
            cov_px = Jo @ cov_p @ Jo.T
            scale = float(np.hypot(a, b))
        else:
            H_ls, _ = cv2.findHomography(src[inl], dst[inl], 0)  # least squares on the inliers
            A = (H_ls if H_ls is not None else M) / (H_ls if H_ls is not None else M)[2, 2]
            h8 = A.reshape(-1)[:8]
            r = (_h_apply(h8, src[inl]) - dst[inl]).reshape(-1)
            s2 = float(r @ r) / max(2 * k - 8, 1)
            sig = float(np.sqrt(s2))
            J = _num_jac(h8, src[inl])
            cov_h = s2 * np.linalg.pinv(J.T @ J)
            Jo = _num_jac(h8, o[None])
            cam = _h_apply(h8, o[None])[0]
            cov_px = Jo @ cov_h @ Jo.T
            # local scale at the camera point: sqrt |det d(dst)/d(src)|
            eps = 1.0
            du = (_h_apply(h8, (o + [eps, 0])[None]) - _h_apply(h8, (o - [eps, 0])[None]))[0] / (2 * eps)
            dv = (_h_apply(h8, (o + [0, eps])[None]) - _h_apply(h8, (o - [0, eps])[None]))[0] / (2 * eps)
            scale = float(np.sqrt(abs(du[0] * dv[1] - du[1] * dv[0])))
        ev: dict[str, Any] = dict(matches=n, inliers=k, residual_px=sig, scale=scale, A_window_from_bev=A, inlier_mask=inl,
                  score=float(np.mean(m.scores[inl])) if k else float("nan"))
        if not np.isfinite(scale) or abs(scale - 1.0) > cfg.max_scale_dev:
            return Registration("bad-scale", detail=f"scale {scale:.3f} outside 1 +- {cfg.max_scale_dev}", **ev)
        fwd_w = A[:2, :2] @ np.array([0.0, -1.0])
        return self._finish(cam, cov_px, fwd_w, window, prior_xy, prior_cov, "few-inliers", **ev)
