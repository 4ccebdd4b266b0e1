"""Camera roll and pitch per frame, relative to the ground plane.

Angles follow fusion/core/camera.py: ``pitch`` positive when the camera looks down, ``roll`` positive when
the image content appears rotated clockwise (the right end of the horizon lower than the left).

Stages (one small class each, built from :class:`~fusion.core.config.CalibrationConfig`), all with
``estimate(image, *, prev=None) -> Attitude``:

- ``fixed``: the configured angles, else sequence.yaml's ``camera.pitch_deg`` / ``roll_deg``.
- ``horizon``: a geometric estimator with no learned model (the report used GeoCalib; skyfix does not).
  Line segments (OpenCV's LSD) are explained by an "Atlanta world" on flat ground: vertical segments
  (facade edges, poles, trunks) and ``road_directions`` pairs of horizontal directions (along and
  across a road; a junction or a building at another angle adds a pair). For a hypothesis (pitch,
  roll, yaws a_k of the pairs relative to the camera) the vanishing directions in the camera frame are
  ``R_cam_from_body @ (cos a_k, sin a_k, 0)``, ``R_cam_from_body @ (-sin a_k, cos a_k, 0)`` and
  ``R_cam_from_body @ (0, 0, 1)``: the horizontal ones lie on the ground's vanishing line, the horizon,
  the vertical one is the ground normal. A segment supports a direction when the line from its midpoint
  towards that vanishing point is parallel to it (residual: the sine of the angle, in undistorted
  normalised image coordinates, so vanishing points at infinity need no special case). A coarse grid
  over (pitch, roll), with the yaws picked greedily per hypothesis, finds the most length-weighted
  support (each segment counted once), a finer grid refines it, and a robust (Cauchy) Gauss-Newton fit
  over the inliers gives the angles and their covariance. Yaws are searched in [-45, 45) deg only:
  along and across are interchangeable for pitch and roll.
  Lane lines and road-parallel facade edges pin the forward vanishing point (pitch, strongly: 1 deg of
  pitch moves it by f * 0.0175 px); verticals pin the normal (roll, and pitch); crossing lines and a
  visible horizon add roll. With ``prev`` the search narrows around it and the angles are smoothed by
  one causal scalar Kalman step each (pitch drifts slowly, roll jitters: separate process noises).
- ``ground-flow``: the ground plane's normal from the homography of ground features between the previous
  frame and this one, matched on metric BEVs (needs motion and ground texture, no lines).
- ``fused``: both on every frame, averaged where they agree (on the simulator's set-like frames it
  has the smallest tails: pitch p95 0.39 deg against 0.62 for ``horizon``, at 3x its CPU time). Its
  horizon search follows the horizon's own track, not the fused estimate, so that the horizon fit and
  the ground features of a frame (``track``) can run ahead of the previous frame's fusion.
- ``auto``: ``fixed`` where the config or the sequence states the pitch, else ``fused``.

Every stage applies the roll gate: a frame with |roll| > ``max_abs_roll_deg`` gets status
``roll-gate`` (its angles are still reported).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from frontend.ground import GroundFeatures, GroundKeypoints, GroundPair
from fusion.core.camera import CameraMount, Intrinsics
from fusion.core.config import CalibrationConfig
from fusion.core.errors import ConfigError, InputError

STATUS_OK = "ok"
STATUS_ROLL_GATE = "roll-gate"
STATUS_NO_LINES = "no-lines"
STATUS_NO_VP = "no-vanishing-points"
#: Kalman innovations beyond this many sigmas reset the smoothing to the measurement
INNOVATION_GATE = 5.0


@dataclass(frozen=True)
class Attitude:
    """Camera pitch and roll relative to the ground plane, radians, with 1-sigma uncertainties.

    ``status`` is ``"ok"`` or the reason the frame should not be used (``roll-gate``, ``no-lines``,
    ``no-vanishing-points``); ``method`` names the stage that produced it."""

    pitch_rad: float
    roll_rad: float
    sigma_pitch_rad: float
    sigma_roll_rad: float
    status: str = STATUS_OK
    method: str = ""

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK

    @property
    def pitch_deg(self) -> float:
        return float(np.rad2deg(self.pitch_rad))

    @property
    def roll_deg(self) -> float:
        return float(np.rad2deg(self.roll_rad))


def _gate(att: Attitude, max_abs_roll_deg: float) -> Attitude:
    """Status ``roll-gate`` when |roll| exceeds the limit (an existing non-ok status is kept)."""
    if att.ok and abs(att.roll_rad) > np.deg2rad(max_abs_roll_deg):
        return replace(att, status=STATUS_ROLL_GATE)
    return att


def _check_image(image: np.ndarray) -> np.ndarray:
    """The image as HxW uint8 gray; raises InputError for anything else."""
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        img = cv2.cvtColor(img, code)
    if img.ndim != 2 or img.dtype != np.uint8 or min(img.shape) < 8:
        raise InputError(None, f"expected an HxW or HxWx3 uint8 image, got shape {np.shape(image)} "
                               f"dtype {np.asarray(image).dtype}", field="image")
    return img


# --- fixed --------------------------------------------------------------------------------------------


class FixedCalibrator:
    """The configured angles (``calibration.pitch_deg``/``roll_deg``), else the sequence's
    (``camera.pitch_deg``/``roll_deg``); a missing roll is taken as 0. Sigma: ``fixed_sigma_deg``."""

    name = "fixed"

    def __init__(self, cfg: CalibrationConfig, camera: CameraMount) -> None:
        pitch = cfg.pitch_deg if cfg.pitch_deg is not None else camera.pitch_deg
        roll = cfg.roll_deg if cfg.roll_deg is not None else camera.roll_deg
        if pitch is None:
            raise ConfigError("calibration.method 'fixed' needs calibration.pitch_deg or camera.pitch_deg "
                              "in sequence.yaml; neither is set")
        self.cfg = cfg
        s = float(np.deg2rad(cfg.fixed_sigma_deg))
        self._att = _gate(Attitude(float(np.deg2rad(pitch)), float(np.deg2rad(roll or 0.0)), s, s,
                                   STATUS_OK, self.name), cfg.max_abs_roll_deg)

    def prepare(self, image: np.ndarray) -> None:
        """Nothing depends on the image alone (see :meth:`HorizonCalibrator.prepare`)."""
        return None

    def estimate(self, image: np.ndarray | None = None, *, prev: Attitude | None = None,
                 prepared: object = None) -> Attitude:
        return self._att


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


def cam_from_level(pitch_rad: np.ndarray | float, roll_rad: np.ndarray | float,
                   b: tuple[np.ndarray | float, np.ndarray | float, np.ndarray | float]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``R_body_from_cam(pitch, roll).T @ b`` with broadcasting: level-body vectors (x fwd, y left, z up)
    -> camera-frame vectors (x right, y down, z forward), as three arrays."""
    bx, by, bz = b
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    x1 = cp * bx - sp * bz  # Ry(-pitch)
    z1 = sp * bx + cp * bz
    cx, cy, cz = -by, -z1, x1  # level body -> level camera
    return cx * cr - cy * sr, cx * sr + cy * cr, cz + 0.0 * cx  # Rz(roll)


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
        gray = _check_image(image)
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
            att = _kalman_step(prev, meas, np.deg2rad(self.cfg.pitch_process_deg),
                               np.deg2rad(self.cfg.roll_process_deg))
        return _gate(att, self.cfg.max_abs_roll_deg)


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


def _kalman_step(prev: Attitude, meas: Attitude, q_pitch_rad: float, q_roll_rad: float) -> Attitude:
    """Fuse this frame's measurement with the previous estimate propagated by a random walk; a failed
    measurement keeps the prediction (and the measurement's status). An innovation beyond
    ``INNOVATION_GATE`` sigmas means the prediction is stale (a bump, a re-mount): the measurement is
    taken alone."""
    var_p = prev.sigma_pitch_rad ** 2 + q_pitch_rad ** 2
    var_r = prev.sigma_roll_rad ** 2 + q_roll_rad ** 2
    if not (np.isfinite(meas.pitch_rad) and np.isfinite(meas.roll_rad)):
        return Attitude(prev.pitch_rad, prev.roll_rad, float(np.sqrt(var_p)), float(np.sqrt(var_r)),
                        meas.status, meas.method)

    def fuse(x0: float, v0: float, x1: float, s1: float) -> tuple[float, float]:
        v1 = s1 * s1
        if abs(x1 - x0) > INNOVATION_GATE * np.sqrt(v0 + v1):
            return x1, s1
        k = v0 / (v0 + v1)
        return x0 + k * (x1 - x0), float(np.sqrt(v0 * v1 / (v0 + v1)))

    p, sp = fuse(prev.pitch_rad, var_p, meas.pitch_rad, meas.sigma_pitch_rad)
    r, sr = fuse(prev.roll_rad, var_r, meas.roll_rad, meas.sigma_roll_rad)
    return Attitude(p, r, sp, sr, meas.status, meas.method)


# --- ground-flow (the ground plane's homography between consecutive frames) -------------------------


def attitude_from_normal(n_cam: np.ndarray) -> tuple[float, float]:
    """(pitch, roll) radians of a camera whose ground-plane normal, pointing from the camera towards
    the ground, is ``n_cam`` (3,) in the camera frame (any length)."""
    n = np.asarray(n_cam, dtype=np.float64)
    n = n / np.linalg.norm(n)
    # the camera-frame up vector is (cos p sin r, -cos p cos r, -sin p); n = -up
    return float(np.arcsin(np.clip(n[2], -1.0, 1.0))), float(np.arctan2(-n[0], n[1]))


class GroundFlowCalibrator:
    """Pitch and roll from the ground's homography between the previous frame and this one.

    Ground points seen in frames k and k+1 satisfy x_{k+1} ~ K (R + t n^T / d) K^-1 x_k, with n the
    plane normal in camera k and d the camera height (it scales t only: the normal, hence pitch and
    roll, needs no height). Features, fit and decomposition: frontend/ground.py (SIFT on the metric BEV
    for the prior attitude, MAGSAC, the decomposition nearest the prior ground normal with the scene in
    front); this frame's normal is ``R n``. The first frame, or one that shares too few ground
    features with the previous, gets status ``no-previous-frame`` / ``few-ground-matches``. The
    calibrator remembers the previous frame's features (``last_keypoints``: this frame's, and
    ``last_pair``: their fit with the previous frame's, which the ``ground`` odometry source reuses):
    feed frames in order."""

    name = "ground-flow"

    def __init__(self, cfg: CalibrationConfig, camera: CameraMount) -> None:
        self.cfg = cfg
        self.camera = camera
        self.ground = GroundFeatures(cfg, camera)
        self.intr = self.ground.intr
        self._prev_feats: GroundKeypoints | None = None
        self._prior = (float(np.deg2rad(0.5 * (cfg.min_pitch_deg + cfg.max_pitch_deg))), 0.0)
        self._rng = np.random.default_rng(0)
        self.last_fit: dict[str, object] = {}
        #: the ground features of the frame measured last, and their fit with the previous frame's
        self.last_keypoints: GroundKeypoints | None = None
        self.last_pair: GroundPair | None = None

    def reset(self) -> None:
        """Forget the previous frame (e.g. after a gap in the sequence)."""
        self._prev_feats = None

    def detect(self, image: np.ndarray, prior: tuple[float, float] | None = None) -> GroundKeypoints:
        """This frame's ground features, on the BEV for ``prior`` (pitch, roll) rad (default: the middle
        of the pitch range, level). Depends on no other frame: :meth:`measure` in two steps."""
        p_prior, r_prior = prior if prior is not None else self._prior
        return self.ground.detect(self.ground.prepare(_check_image(image)), p_prior, r_prior)

    def measure(self, image: np.ndarray, prior: tuple[float, float] | None = None,
                keypoints: GroundKeypoints | None = None) -> Attitude:
        """The raw fit for this frame against the remembered previous one (no smoothing, no gate);
        ``keypoints``: :meth:`detect` of ``image`` for the same ``prior``, if already found."""
        p_prior, r_prior = prior if prior is not None else self._prior
        kp = keypoints if keypoints is not None else self.detect(image, prior)
        self.last_keypoints = kp
        self.last_pair = None
        prev, self._prev_feats = self._prev_feats, kp
        fail = Attitude(np.nan, np.nan, np.inf, np.inf, "no-previous-frame", self.name)
        if prev is None:
            return fail
        # prior normal (towards the ground) in the previous camera
        up0 = np.array(cam_from_level(np.float64(p_prior), np.float64(r_prior), (0.0, 0.0, 1.0)), dtype=np.float64)
        pair = self.ground.pair(prev, kp, self.cfg.flow_min_inliers, self.cfg.flow_bootstrap, self._rng)
        if isinstance(pair, str):
            return replace(fail, status=pair)
        self.last_pair = pair  # the odometry picks its own decomposition of it, even where this prior finds none
        fit, boot = pair.for_prior(-up0)
        if fit is None:
            return replace(fail, status="no-ground-plane")
        pitch, roll = attitude_from_normal(fit.R @ fit.n)
        t_over_d = float(np.linalg.norm(fit.t))
        if t_over_d < self.cfg.flow_min_baseline:  # (nearly) standing still: the normal is not observable
            return replace(fail, status="no-motion")
        # uncertainty: the spread of the same fit on bootstrap resamples of the inliers (seeded)
        draws = [attitude_from_normal(R @ n) for R, _t, n in boot]
        floor = np.deg2rad(self.cfg.min_sigma_deg)
        if len(draws) >= 3:
            sd = np.std(np.array(draws), axis=0, ddof=1)
            sp, sr = float(max(sd[0], floor)), float(max(sd[1], floor))
        else:
            sp = sr = float(np.deg2rad(1.0))
        self.last_fit = {"inliers": fit.inliers, "matches": fit.matches, "t_over_d": t_over_d,
                         "pitch_rad": pitch, "roll_rad": roll}
        return Attitude(pitch, roll, sp, sr, STATUS_OK, self.name)

    def prepare(self, image: np.ndarray) -> None:
        """Nothing: the ground features are found on a BEV drawn for the prior attitude."""
        return None

    def estimate(self, image: np.ndarray, *, prev: Attitude | None = None, prepared: object = None) -> Attitude:
        """Attitude of the camera that took ``image`` (HxW[x3] uint8), from its ground homography with
        the previous frame given to this calibrator; ``prev``: that frame's result (prior, smoothing)."""
        prior = None
        if prev is not None and np.isfinite(prev.pitch_rad) and np.isfinite(prev.roll_rad):
            prior = (prev.pitch_rad, prev.roll_rad)
        meas = self.measure(image, prior)
        att = meas
        if self.cfg.smooth and prior is not None:
            assert prev is not None
            att = _kalman_step(prev, meas, np.deg2rad(self.cfg.pitch_process_deg),
                               np.deg2rad(self.cfg.roll_process_deg))
        return _gate(att, self.cfg.max_abs_roll_deg)


# --- fused: horizon and ground-flow together ---------------------------------------------------------


def _consistent(a: Attitude, b: Attitude, slack_rad: float) -> bool:
    """Whether two measurements agree within 3 sigma (plus ``slack_rad``) in both angles."""
    dp = abs(a.pitch_rad - b.pitch_rad)
    dr = abs(a.roll_rad - b.roll_rad)
    return (dp < 3.0 * np.hypot(a.sigma_pitch_rad, b.sigma_pitch_rad) + slack_rad
            and dr < 3.0 * np.hypot(a.sigma_roll_rad, b.sigma_roll_rad) + slack_rad)


def _fuse(a: Attitude, b: Attitude, method: str) -> Attitude:
    """Inverse-variance mean of two measurements, per angle."""
    def one(x0: float, s0: float, x1: float, s1: float) -> tuple[float, float]:
        w0, w1 = 1.0 / s0 ** 2, 1.0 / s1 ** 2
        return (w0 * x0 + w1 * x1) / (w0 + w1), float(np.sqrt(1.0 / (w0 + w1)))

    p, sp = one(a.pitch_rad, a.sigma_pitch_rad, b.pitch_rad, b.sigma_pitch_rad)
    r, sr = one(a.roll_rad, a.sigma_roll_rad, b.roll_rad, b.sigma_roll_rad)
    return Attitude(p, r, sp, sr, STATUS_OK, method)


@dataclass
class Tracked:
    """The part of a :class:`FusedCalibrator` frame that depends only on the frames before it through
    the horizon's own track (:meth:`FusedCalibrator.track`): the horizon fit, its inlier counts, and
    the ground features on the BEV for its attitude (None when they are to be found later, for the
    fused prior)."""

    horizon: Attitude
    horizon_inliers: list[int]
    flow_prior: tuple[float, float] | None
    keypoints: GroundKeypoints | None


class FusedCalibrator:
    """``horizon`` and ``ground-flow`` on every frame, fused by inverse variance where they agree
    (within 3 sigma + ``fuse_slack_deg``). The horizon fit is searched around the horizon's own last
    fit (its track: the stale-prior guard of :meth:`HorizonCalibrator.measure_tracked` widens it),
    and the ground-flow BEV is drawn for this frame's horizon fit where there is one
    (``flow_prior_from_horizon``), else for the horizon's last fit: neither needs the fused result of
    the previous frame, so a caller may run them ahead of it (:meth:`track`). Where the two disagree,
    the one nearer the previous estimate wins, or, on a first frame, the horizon fit if it saw enough
    verticals (``min_vertical_segments``), else ground-flow. Then the causal smoothing and the roll
    gate, as the single stages do. Feed frames in order (both parts remember the previous one)."""

    name = "fused"

    def __init__(self, cfg: CalibrationConfig, camera: CameraMount) -> None:
        self.cfg = cfg
        self.horizon = HorizonCalibrator(cfg, camera)
        self.flow = GroundFlowCalibrator(cfg, camera)
        self.last_parts: tuple[Attitude, Attitude] | None = None
        self._track: tuple[float, float] | None = None  # the horizon's last finite fit (pitch, roll)

    def prepare(self, image: np.ndarray) -> Segments:
        """The horizon's line segments of ``image`` (see :meth:`HorizonCalibrator.prepare`)."""
        return self.horizon.segments(image)

    def track(self, image: np.ndarray, prepared: object = None) -> Tracked:
        """The horizon fit of ``image`` around the horizon's last fit. Call in frame order (the
        horizon's track); it does not need :meth:`estimate` of the previous frame, so a pipeline runs
        it ahead, in another thread (then :meth:`detect_ground` in another), and passes the result to
        :meth:`estimate` as ``tracked``."""
        seg = prepared if isinstance(prepared, Segments) else self.horizon.segments(image)
        h = self.horizon.measure_tracked(seg, self._track)
        inliers = list(self.horizon.last_fit.get("inliers", [0, 0, 0]))  # type: ignore[call-overload]
        if np.isfinite(h.pitch_rad) and np.isfinite(h.roll_rad):
            self._track = (float(h.pitch_rad), float(h.roll_rad))
        return Tracked(h, inliers, self._track if self.cfg.flow_prior_from_horizon else None, None)

    def detect_ground(self, image: np.ndarray, tracked: Tracked) -> Tracked:
        """``tracked`` with the ground features of ``image`` on the BEV for its horizon track (as is
        when it has them). Needs no other frame (a pipeline may run it in any thread); without
        ``flow_prior_from_horizon`` the BEV is drawn for the fused prior, in :meth:`estimate`, and
        this returns ``tracked`` as is."""
        if not self.cfg.flow_prior_from_horizon or tracked.keypoints is not None:
            return tracked
        return replace(tracked, keypoints=self.flow.detect(image, tracked.flow_prior))

    def measure(self, image: np.ndarray, prev: Attitude | None = None, prepared: object = None,
                tracked: Tracked | None = None) -> Attitude:
        """This frame's fused measurement (no smoothing, no gate)."""
        have_prev = prev is not None and np.isfinite(prev.pitch_rad) and np.isfinite(prev.roll_rad)
        tr = tracked if tracked is not None else self.track(image, prepared)
        h = tr.horizon
        if self.cfg.flow_prior_from_horizon:
            tr = self.detect_ground(image, tr)
            g = self.flow.measure(image, tr.flow_prior, tr.keypoints)
        else:
            flow_prior = (prev.pitch_rad, prev.roll_rad) if (have_prev and prev is not None) else None
            if flow_prior is None and np.isfinite(h.pitch_rad):
                flow_prior = (h.pitch_rad, h.roll_rad)
            g = self.flow.measure(image, flow_prior)
        self.last_parts = (h, g)
        h_ok, g_ok = np.isfinite(h.pitch_rad), np.isfinite(g.pitch_rad)
        if not h_ok and not g_ok:
            return replace(h, method=self.name)
        if h_ok != g_ok:
            return replace(h if h_ok else g, method=self.name)
        if _consistent(h, g, np.deg2rad(self.cfg.fuse_slack_deg)):
            return _fuse(h, g, self.name)
        if have_prev and prev is not None:
            def dist(a: Attitude) -> float:
                return float(np.hypot(a.pitch_rad - prev.pitch_rad, a.roll_rad - prev.roll_rad))
            pick = h if dist(h) <= dist(g) else g
        else:
            counts = tr.horizon_inliers
            pick = h if len(counts) > 2 and counts[2] >= self.cfg.min_vertical_segments else g
        return replace(pick, method=self.name)

    def estimate(self, image: np.ndarray, *, prev: Attitude | None = None, prepared: object = None,
                 tracked: Tracked | None = None) -> Attitude:
        """Attitude of the camera that took ``image`` (HxW[x3] uint8, the camera's size); ``prev``: the
        previous frame's result; ``prepared``: :meth:`prepare` of ``image``, ``tracked``: :meth:`track`
        of it, if already computed."""
        meas = self.measure(image, prev, prepared, tracked)
        att = meas
        if self.cfg.smooth and prev is not None and np.isfinite(prev.pitch_rad) and np.isfinite(prev.roll_rad):
            att = _kalman_step(prev, meas, np.deg2rad(self.cfg.pitch_process_deg),
                               np.deg2rad(self.cfg.roll_process_deg))
        return _gate(att, self.cfg.max_abs_roll_deg)


# --- registry ------------------------------------------------------------------------------------------

Calibrator = FixedCalibrator | HorizonCalibrator | GroundFlowCalibrator | FusedCalibrator


def _auto(cfg: CalibrationConfig, camera: CameraMount) -> Calibrator:
    if cfg.pitch_deg is not None or camera.pitch_deg is not None:
        return FixedCalibrator(cfg, camera)
    return FusedCalibrator(cfg, camera)


CALIBRATORS: dict[str, Callable[[CalibrationConfig, CameraMount], Calibrator]] = {
    "fixed": FixedCalibrator,
    "horizon": HorizonCalibrator,
    "ground-flow": GroundFlowCalibrator,
    "fused": FusedCalibrator,
    "auto": _auto,
}


def make_calibrator(cfg: CalibrationConfig, camera: CameraMount) -> Calibrator:
    """The calibration stage named by ``cfg.method`` for ``camera``; raises ConfigError listing the
    supported names for an unknown one."""
    factory = CALIBRATORS.get(cfg.method)
    if factory is None:
        raise ConfigError(f"calibration.method: unknown calibrator {cfg.method!r}; supported: "
                          f"{', '.join(sorted(CALIBRATORS))}")
    return factory(cfg, camera)
