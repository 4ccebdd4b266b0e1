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

import numpy as np

from frontend.attitude import (
    STATUS_OK,
    Attitude,
    cam_from_level,
    check_image,
    gated,
    kalman_step,
)
from frontend.ground import GroundFeatures, GroundKeypoints, GroundPair
from frontend.horizon import HorizonCalibrator, Segments
from fusion.core.camera import CameraMount
from fusion.core.config import CalibrationConfig
from fusion.core.errors import ConfigError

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
        self._att = gated(Attitude(float(np.deg2rad(pitch)), float(np.deg2rad(roll or 0.0)), s, s,
                                   STATUS_OK, self.name), cfg.max_abs_roll_deg)

    def prepare(self, image: np.ndarray) -> None:
        """Nothing depends on the image alone (see :meth:`HorizonCalibrator.prepare`)."""
        return None

    def estimate(self, image: np.ndarray | None = None, *, prev: Attitude | None = None,
                 prepared: object = None) -> Attitude:
        return self._att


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
        return self.ground.detect(self.ground.prepare(check_image(image)), p_prior, r_prior)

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
            att = kalman_step(prev, meas, np.deg2rad(self.cfg.pitch_process_deg),
                               np.deg2rad(self.cfg.roll_process_deg))
        return gated(att, self.cfg.max_abs_roll_deg)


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
            att = kalman_step(prev, meas, np.deg2rad(self.cfg.pitch_process_deg),
                               np.deg2rad(self.cfg.roll_process_deg))
        return gated(att, self.cfg.max_abs_roll_deg)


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
