"""The horizon calibrator: pitch and roll from the vanishing points of an Atlanta world (one vertical
direction, several horizontal pairs) in the line segments of one frame, smoothed over frames."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from frontend.attitude import (
    STATUS_NO_LINES,
    STATUS_NO_VP,
    STATUS_OK,
    Attitude,
    cam_from_level,
    check_image,
    gated,
    kalman_step,
)
from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.config import CalibrationConfig
from fusion.core.errors import InputError

# --- horizon (vanishing points of an Atlanta world: one vertical, several horizontal pairs) ---------


@dataclass(frozen=True)
class Segments:
    """Line segments in normalised camera coordinates (undistorted): ``mid`` (N, 2) midpoints,
    ``dir`` (N, 2) unit directions, ``weight`` (N,) lengths in pixels of the analysed image."""

    mid: np.ndarray
    dir: np.ndarray
    weight: np.ndarray

    def __len__(self) -> int:
        return len(self.weight)

    def take(self, idx: np.ndarray) -> Segments:
        return Segments(self.mid[idx], self.dir[idx], self.weight[idx])


def detect_segments(gray: np.ndarray, intr: Intrinsics, min_length_px: float) -> Segments:
    """LSD segments of an HxW uint8 image taken with ``intr``, longer than ``min_length_px``, as
    :class:`Segments` (endpoints undistorted through ``intr``)."""
    lsd = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD)
    found = lsd.detect(gray)[0]
    if found is None:
        return Segments(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))
    ln = found.reshape(-1, 4).astype(np.float64)  # x1, y1, x2, y2 (OpenCV 5: (N, 4); 4.x: (N, 1, 4))
    length = np.hypot(ln[:, 2] - ln[:, 0], ln[:, 3] - ln[:, 1])
    ln, length = ln[length >= min_length_px], length[length >= min_length_px]
    p1 = intr.rays(ln[:, 0:2])[:, :2]
    p2 = intr.rays(ln[:, 2:4])[:, :2]
    d = p2 - p1
    n = np.linalg.norm(d, axis=1)
    ok = n > 1e-12
    return Segments(0.5 * (p1 + p2)[ok], (d[ok] / n[ok, None]), length[ok])


def _n_inliers(fit: dict[str, object]) -> int:
    """The total inlier count of a fit's ``last_fit`` record (0 without one)."""
    return int(np.sum(np.asarray(fit.get("inliers", [0]))))


def vp_residual(seg_mid: np.ndarray, seg_dir: np.ndarray, v: tuple[np.ndarray, np.ndarray, np.ndarray]
                ) -> np.ndarray:
    """Sine of the angle between each segment and the line from its midpoint to the vanishing point of
    camera-frame direction ``v`` (broadcast over the leading axes of ``v``; segments along the last).
    Signed; the sign flips with ``v``'s."""
    vx, vy, vz = (np.asarray(c)[..., None] for c in v)
    mx, my = seg_mid[:, 0], seg_mid[:, 1]
    a = my * vz - vy
    b = vx - mx * vz
    return (seg_dir[:, 0] * a + seg_dir[:, 1] * b) / np.sqrt(a * a + b * b + 1e-18)


def manhattan_directions(pitch_rad: np.ndarray, roll_rad: np.ndarray, yaw_rad: np.ndarray
                         ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Camera-frame directions along the road, across it, and vertical, for road yaw ``yaw_rad``
    relative to the camera's heading (broadcast)."""
    ca, sa = np.cos(yaw_rad), np.sin(yaw_rad)
    z = np.zeros_like(ca)
    one = np.ones_like(np.asarray(pitch_rad, dtype=np.float64))
    return [cam_from_level(pitch_rad, roll_rad, (ca, sa, z)),
            cam_from_level(pitch_rad, roll_rad, (-sa, ca, z)),
            cam_from_level(pitch_rad, roll_rad, (0.0 * one, 0.0 * one, one))]


def _rho(seg_mid: np.ndarray, seg_dir: np.ndarray, v: tuple[np.ndarray, np.ndarray, np.ndarray],
         tau: float) -> np.ndarray:
    """Truncated-quadratic support of each segment for vanishing direction ``v`` (broadcast)."""
    r = vp_residual(seg_mid, seg_dir, tuple(np.asarray(c, dtype=np.float32) for c in v))  # type: ignore[arg-type]
    return np.maximum(0.0, 1.0 - (r / tau) ** 2)


def _support(seg: Segments, pitch: np.ndarray, roll: np.ndarray, yaw: np.ndarray, tau: float,
             n_yaws: int) -> tuple[np.ndarray, np.ndarray]:
    """Length-weighted support of each (pitch, roll) hypothesis on the grid ``pitch`` x ``roll`` (1-D,
    radians), with the vertical and ``n_yaws`` horizontal direction pairs (along/across) whose yaws are
    picked greedily from ``yaw`` (1-D). Returns the support (P, R) and the yaw indices (P, R, n_yaws);
    each segment counts once, for the direction it supports best."""
    P, R, A = np.meshgrid(pitch, roll, yaw, indexing="ij")
    along, across, _ = manhattan_directions(P, R, A)
    mid = seg.mid.astype(np.float32)
    dirs = seg.dir.astype(np.float32)
    w = seg.weight.astype(np.float32)
    rho_h = np.maximum(_rho(mid, dirs, along, tau), _rho(mid, dirs, across, tau))  # (P, R, A, N)
    P2, R2 = np.meshgrid(pitch, roll, indexing="ij")
    one = np.ones_like(P2)
    best = _rho(mid, dirs, cam_from_level(P2, R2, (0.0 * one, 0.0 * one, one)), tau)  # (P, R, N)
    picks = []
    for _ in range(n_yaws):
        cand = np.maximum(best[:, :, None, :], rho_h) @ w  # (P, R, A)
        k = np.argmax(cand, axis=2)
        picks.append(k)
        best = np.maximum(best, np.take_along_axis(rho_h, k[:, :, None, None], axis=2)[:, :, 0, :])
    return best @ w, np.stack(picks, axis=2)


def atlanta_directions(x: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Camera-frame directions for parameters ``x = (pitch, roll, yaw_1, ..., yaw_K)``: the vertical,
    then along and across for each road yaw (2K + 1 directions)."""
    out = [manhattan_directions(x[0], x[1], x[2])[2]]
    for a in x[2:]:
        along, across, _ = manhattan_directions(x[0], x[1], a)
        out += [along, across]
    return out


class HorizonCalibrator:
    """Pitch and roll from the vanishing points of line segments (module docstring)."""

    name = "horizon"

    def __init__(self, cfg: CalibrationConfig, camera: CameraMount) -> None:
        self.cfg = cfg
        self.camera = camera
        intr = camera.intrinsics
        self.scale = min(1.0, cfg.max_width_px / intr.width, cfg.lines_max_width_px / intr.width)
        self.intr = intr.scaled(self.scale) if self.scale < 1.0 else intr
        self.min_length_px = cfg.min_segment_frac * float(np.hypot(self.intr.width, self.intr.height))
        #: the last frame's raw (unsmoothed) fit, for diagnostics: (pitch, roll, yaw) rad and inlier counts
        self.last_fit: dict[str, object] = {}
        self._last_n = 0  # inliers of the previous frame's fit (stale-prior guard)

    # --- the per-frame measurement -------------------------------------------------------------------
    def segments(self, image: np.ndarray) -> Segments:
        gray = check_image(image)
        if gray.shape != (self.camera.intrinsics.height, self.camera.intrinsics.width):
            raise InputError(None, f"image is {gray.shape[1]}x{gray.shape[0]} px, the camera model says "
                                   f"{self.camera.intrinsics.width}x{self.camera.intrinsics.height}",
                             field="image")
        if self.scale < 1.0:
            gray = cv2.resize(gray, (self.intr.width, self.intr.height), interpolation=cv2.INTER_AREA)
        return detect_segments(gray, self.intr, self.min_length_px)

    def measure(self, seg: Segments, prior: tuple[float, float] | None = None) -> Attitude:
        """The raw single-frame fit (no smoothing, no gate); ``prior`` (pitch, roll) rad narrows the
        search to ``prior_window_deg`` around it (1.5 times that for roll)."""
        cfg = self.cfg
        if len(seg) < cfg.min_segments:
            return Attitude(np.nan, np.nan, np.inf, np.inf, STATUS_NO_LINES, self.name)
        deg = np.pi / 180.0
        K = cfg.road_directions
        # 1. coarse grid on the longest segments
        top = seg.take(np.argsort(-seg.weight)[:150])
        p_lo, p_hi = cfg.min_pitch_deg, cfg.max_pitch_deg
        r_lo, r_hi = -cfg.max_search_roll_deg, cfg.max_search_roll_deg
        if prior is not None:  # the previous frame narrows the search (pitch drifts, roll jitters)
            p_c, r_c = np.rad2deg(prior[0]), np.rad2deg(prior[1])
            p_lo, p_hi = max(p_lo, p_c - cfg.prior_window_deg), min(p_hi, p_c + cfg.prior_window_deg)
            r_lo, r_hi = max(r_lo, r_c - 1.5 * cfg.prior_window_deg), min(r_hi, r_c + 1.5 * cfg.prior_window_deg)
        p = np.arange(p_lo, p_hi + 1e-9, 2.0) * deg
        r = np.arange(r_lo, r_hi + 1e-9, 2.0) * deg
        a = np.arange(-45.0, 45.0, 3.0) * deg
        if len(p) == 0 or len(r) == 0:  # a prior outside the search range
            return Attitude(np.nan, np.nan, np.inf, np.inf, STATUS_NO_VP, self.name)
        sc, ks = _support(top, p, r, a, np.sin(3.0 * deg), K)
        i = np.unravel_index(int(np.argmax(sc)), sc.shape)
        # 2. finer grid around it, all segments, yaws re-picked on a finer grid
        dp = np.arange(-1.5, 1.5 + 1e-9, 0.5) * deg
        p, r, a = p[i[0]] + dp, r[i[1]] + dp, np.arange(-45.0, 45.0, 1.5) * deg
        sc, ks = _support(seg, p, r, a, np.sin(1.5 * cfg.inlier_deg * deg), K)
        i = np.unravel_index(int(np.argmax(sc)), sc.shape)
        x = np.concatenate([[p[i[0]], r[i[1]]], a[ks[i[0], i[1]]]])
        # 3. robust least squares over the inliers, re-assigned twice; yaws without support are dropped
        tau = np.sin(cfg.inlier_deg * deg)
        fit = None
        for _ in range(2):
            res = np.stack([vp_residual(seg.mid, seg.dir, v) for v in atlanta_directions(x)])  # (2K+1, N)
            k = np.argmin(np.abs(res), axis=0)
            inl = np.abs(res[k, np.arange(len(seg))]) < 2.0 * tau
            counts = np.array([int(np.sum(inl & (k == j))) for j in range(len(res))])
            keep = [j for j in range(len(x) - 2) if counts[1 + 2 * j] + counts[2 + 2 * j] >= 2]
            if int(counts.sum()) < cfg.min_segments or not keep:
                return Attitude(np.nan, np.nan, np.inf, np.inf, STATUS_NO_VP, self.name)
            if len(keep) < len(x) - 2:
                x = np.concatenate([x[:2], x[2:][keep]])
                continue
            fit = _refine(seg.take(np.nonzero(inl)[0]), k[inl], x, tau)
            x = fit[0]
        if fit is None:
            fit = (x, np.diag(np.full(len(x), np.deg2rad(1.0) ** 2)))
        x, cov = fit
        n_vert = int(counts[0])
        self.last_fit = {"pitch_rad": float(x[0]), "roll_rad": float(x[1]), "yaw_rad": [float(v) for v in x[2:]],
                         "inliers": [int(np.sum(counts[1::2])), int(np.sum(counts[2::2])), n_vert]}
        floor = cfg.min_sigma_deg * deg
        # few verticals: the fit leans on horizontal segments, some of them foreshortened texture rather
        # than 3D lines; the errors grow (sim set-like: pitch p90 1.2 deg with < 5 verticals, 0.2 with >= 20)
        inflate = 1.0 + cfg.few_verticals_inflation * max(0.0, 1.0 - n_vert / max(cfg.min_vertical_segments, 1))
        sp = float(max(np.sqrt(max(cov[0, 0], 0.0)), floor)) * inflate
        sr = float(max(np.sqrt(max(cov[1, 1], 0.0)), floor)) * inflate
        return Attitude(float(x[0]), float(x[1]), sp, sr, STATUS_OK, self.name)

    def measure_tracked(self, seg: Segments, prior: tuple[float, float] | None) -> Attitude:
        """:meth:`measure` around ``prior``, guarded against a stale prior: when the narrowed fit fails or
        keeps fewer than ``stale_inlier_ratio`` of the previous frame's inliers (or there is no previous
        fit of this calibrator), the full search runs too and the fit with more inliers wins."""
        meas = self.measure(seg, prior)
        n = _n_inliers(self.last_fit) if meas.status == STATUS_OK else 0
        if prior is not None and (meas.status != STATUS_OK or self._last_n == 0
                                  or n < self.cfg.stale_inlier_ratio * self._last_n):
            fit, n0 = self.last_fit, n
            full = self.measure(seg, None)
            n1 = _n_inliers(self.last_fit) if full.status == STATUS_OK else 0
            if n1 > n0:
                meas, n = full, n1
            else:
                self.last_fit = fit
        self._last_n = n
        return meas

    # --- the stage ----------------------------------------------------------------------------------
    def prepare(self, image: np.ndarray) -> Segments:
        """The part of :meth:`estimate` that depends on the image alone (its line segments): it needs no
        previous frame, so a caller may compute it ahead, in another thread, and pass it as ``prepared``."""
        return self.segments(image)

    def estimate(self, image: np.ndarray, *, prev: Attitude | None = None, prepared: object = None) -> Attitude:
        """Attitude of the camera that took ``image`` (HxW[x3] uint8, the camera's size); ``prev``: the
        previous frame's result, for causal smoothing; ``prepared``: :meth:`prepare` of ``image``, if
        already computed."""
        have_prev = prev is not None and np.isfinite(prev.pitch_rad) and np.isfinite(prev.roll_rad)
        prior = (prev.pitch_rad, prev.roll_rad) if (have_prev and prev is not None) else None
        seg = prepared if isinstance(prepared, Segments) else self.segments(image)
        meas = self.measure_tracked(seg, prior)
        att = meas
        if self.cfg.smooth and prev is not None and have_prev:
            att = kalman_step(prev, meas, np.deg2rad(self.cfg.pitch_process_deg),
                               np.deg2rad(self.cfg.roll_process_deg))
        return gated(att, self.cfg.max_abs_roll_deg)


def _refine(seg: Segments, family: np.ndarray, x0: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Robust Gauss-Newton (Cauchy weights, scale ``tau``) of ``x = (pitch, roll, yaw_1..yaw_K)`` on
    segments assigned to the directions of :func:`atlanta_directions` (``family`` indexes them).
    Returns the parameters and their covariance."""
    x = x0.astype(np.float64).copy()
    n = len(x)
    w = np.sqrt(seg.weight)  # length-weighted least squares (as the support score)
    eps = 1e-6
    rows = np.arange(len(seg))

    def resid(X: np.ndarray) -> np.ndarray:
        """Residuals (M, N) of each segment for its assigned direction, for M parameter vectors."""
        V = np.stack([np.stack(v, axis=-1) for v in atlanta_directions(X.T)], axis=1)  # (M, 2K+1, 3)
        v = V[:, family[rows]]  # (M, N, 3): each segment's vanishing direction
        mx, my = seg.mid[:, 0], seg.mid[:, 1]
        a = my * v[..., 2] - v[..., 1]
        b = v[..., 0] - mx * v[..., 2]
        return (seg.dir[:, 0] * a + seg.dir[:, 1] * b) / np.sqrt(a * a + b * b + 1e-18)

    def system(xx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # the point and its n forward perturbations in one evaluation
        R = resid(np.concatenate([xx[None, :], xx[None, :] + eps * np.eye(n)], axis=0))
        r0 = R[0]
        # the sign of each residual is arbitrary but fixed near xx: numerical derivatives are consistent
        J = ((R[1:] - r0) / eps).T
        rw = np.sqrt(1.0 / (1.0 + (r0 / tau) ** 2)) * w  # IRLS weights of the Cauchy loss
        return J * rw[:, None], r0 * rw, r0

    for _ in range(10):
        A, b, _r = system(x)
        H = A.T @ A
        # a tiny ridge keeps the solve defined when an angle is unobserved (its covariance then says so)
        step = np.linalg.solve(H + np.eye(n) * 1e-9 * max(1.0, np.trace(H)), -A.T @ b)
        x += step
        if np.max(np.abs(step)) < 1e-7:
            break
    A, b, _r = system(x)
    H = A.T @ A
    s2 = float(np.sum(b ** 2) / max(1, len(b) - n))
    try:
        cov = np.linalg.inv(H) * s2
    except np.linalg.LinAlgError:
        cov = np.diag(np.full(n, np.inf))
    return x, cov
