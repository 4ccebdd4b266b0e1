"""The per-frame visual localizer: image + prior -> an absolute fix of the camera's ground point.

Stages (each timed, in ms): ``gate`` (roll gate), ``aerial`` (window(s) around the prior, cut before
the BEV: their size depends only on the BEV grid; then the covered share of each), ``ipm`` (metric BEV),
``match`` (the configured matcher), ``register`` (robust fit, gates, covariance). Positions are map
metres (working CRS, x east, y north); headings radians CCW from east; covariances m^2 in the world
frame.

Coverage: the orthophoto may end, or hold nodata, inside a window (a tile along the road). A frame is
searched when some placement puts at least ``aerial.min_valid_fraction`` of the BEV's ground on covered
pixels, else refused as ``no-aerial``; ``LocalizeResult.aerial_cover`` reports the share.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from frontend.aerial import AerialWindow, AerialWindower, best_cover, cover_at
from frontend.height import BevGeometry, bev_scale
from frontend.ipm import Bev
from frontend.ipm_report import make_ipm
from frontend.matchers import DenseAlignment, Matches, make_matcher
from frontend.registration import Registrar, Registration
from fusion.core.camera import CameraMount
from fusion.core.config import Config
from fusion.core.errors import SkyfixError
from fusion.core.raster import Orthophoto
from fusion.core.types import AbsoluteFix, FixQuality, wrap_angle


@dataclass
class LocalizeResult:
    """``status``: ``ok`` or the reason there is no fix; ``fix``: the AbsoluteFix or None;
    ``quality``: the evidence (also inside ``fix``); ``timings_ms``: per stage; ``debug``: name -> BGR
    uint8 image (``bev``, ``matches``, ``overlay``) when debug images were asked for; ``candidate``:
    for status ``far-from-prior``, the fix the registration would give (the prior may be the one that
    is wrong: a causal caller can check such candidates against each other). ``aerial_cover``: the share of
    the BEV's ground on covered orthophoto pixels, at the registered pose when there is one, else the
    largest over the placements searched (below ``aerial.min_valid_fraction`` for ``no-aerial``, unless the
    best placement was held back at the edge of the covered ones); 0 when no window holds covered ground,
    None when the frame was refused before the aerial stage."""

    frame: int
    t: float
    status: str
    fix: AbsoluteFix | None
    quality: FixQuality
    timings_ms: dict[str, float] = field(default_factory=dict)
    registration: Registration | None = None
    debug: dict[str, np.ndarray] | None = None
    candidate: AbsoluteFix | None = None
    aerial_cover: float | None = None


class FrameLocalizer:
    """Built once per sequence: ``FrameLocalizer(cfg, camera, ortho).localize(...)``.

    ``debug_images`` (attribute or the ``debug`` argument of :meth:`localize`) asks for the report's
    figures: the BEV, the matches (sparse matchers) and the BEV overlaid on the aerial window."""

    def __init__(self, cfg: Config, camera: CameraMount, ortho: Orthophoto, *, debug_images: bool = False) -> None:
        self.cfg = cfg
        self.camera = camera
        self._ipm_cfg = _range_cfg(cfg, camera)
        self.windower = AerialWindower(cfg.aerial, ortho, cfg.ipm.gsd_m)
        self._own_stages()
        self.debug_images = debug_images

    def with_height(self, height_m: float) -> FrameLocalizer:
        """A localizer for the same orthophoto (its windower shared) with the camera ``height_m`` up."""
        c = copy.copy(self)
        c.camera = replace(self.camera, height_m=float(height_m))
        c._ipm_cfg = _range_cfg(self.cfg, c.camera)
        c._own_stages()
        return c

    def _own_stages(self) -> None:
        """The stages with per-call state (remap tables, timings): one set per localizer."""
        self.ipm = make_ipm(self._ipm_cfg, self.camera.intrinsics, self.camera.height_m)
        self.matcher = make_matcher(self.cfg.matcher)
        self.registrar = Registrar(self.cfg.registration)

    def clone(self) -> FrameLocalizer:
        """A localizer for another thread: the same aerial windower (the orthophoto's frame-independent
        features, made once and shared; :meth:`AerialBase.cached`) with its own IPM, matcher and
        registrar. Its fixes equal this one's."""
        c = copy.copy(self)
        c._own_stages()
        return c

    def _angles(self, attitude: Any) -> tuple[float, float, str]:
        """(pitch_rad, roll_rad, status) from the calibration's Attitude, else the fixed mount."""
        if attitude is not None:
            return float(attitude.pitch_rad), float(attitude.roll_rad), str(getattr(attitude, "status", "ok"))
        c = self.cfg.calibration
        pitch = c.pitch_deg if c.pitch_deg is not None else self.camera.pitch_deg
        roll = c.roll_deg if c.roll_deg is not None else self.camera.roll_deg
        if pitch is None:
            raise SkyfixError("localize: no attitude given and no known pitch (calibration.pitch_deg or "
                              "sequence.yaml camera.pitch_deg)")
        return float(np.deg2rad(pitch)), float(np.deg2rad(roll or 0.0)), "ok"

    def localize(self, frame: int, t: float, image: np.ndarray, prior_xy: np.ndarray, prior_cov: np.ndarray,
                 heading_rad: float, heading_sigma_rad: float, attitude: Any = None, *,
                 debug: bool | None = None) -> LocalizeResult:
        """One frame. ``image``: HxW[x3] uint8 BGR; ``prior_xy`` (2,) map m with ``prior_cov`` 2x2 m^2;
        ``heading_rad`` CCW from east with ``heading_sigma_rad``; ``attitude``: the calibration's
        Attitude (pitch_rad, roll_rad, status) or None for the fixed mount."""
        want_debug = self.debug_images if debug is None else debug
        tm: dict[str, float] = {}
        t0 = time.perf_counter()
        prior_xy = np.asarray(prior_xy, dtype=np.float64).reshape(2)
        prior_cov = np.asarray(prior_cov, dtype=np.float64).reshape(2, 2)

        cover: float | None = None

        def done(status: str, reg: Registration | None = None, fix: AbsoluteFix | None = None,
                 dbg: dict[str, np.ndarray] | None = None, candidate: AbsoluteFix | None = None) -> LocalizeResult:
            tm["total"] = (time.perf_counter() - t0) * 1e3
            q = fix.quality if fix is not None else _quality(reg)
            return LocalizeResult(frame, t, status, fix, q, tm, reg, dbg, candidate, cover)

        # gate: attitude
        # the roll gate is the calibration's (its Attitude.status); a fixed mount is gated here on its roll
        pitch, roll, att_status = self._angles(attitude)
        max_roll = np.deg2rad(self.cfg.calibration.max_abs_roll_deg)
        t1 = time.perf_counter()
        tm["gate"] = (t1 - t0) * 1e3
        if att_status == "roll-gate" or (attitude is None and abs(roll) > max_roll):
            return done("roll-gate")
        if att_status != "ok" or not (np.isfinite(pitch) and np.isfinite(roll)):
            return done(att_status if att_status != "ok" else "no-attitude")

        # aerial windows (their size is the BEV grid's): none holds covered ground -> no BEV needed
        wins = self.windower.windows(prior_xy, prior_cov, heading_rad, heading_sigma_rad,
                                     (self.ipm.width, self.ipm.height), self.ipm.origin_px)
        t2 = time.perf_counter()
        tm["aerial"] = (t2 - t1) * 1e3
        if not wins:
            cover = 0.0
            return done("no-aerial")

        # ipm
        bev = self.ipm.project(image, pitch, roll)
        t3 = time.perf_counter()
        tm["ipm"] = (t3 - t2) * 1e3

        # the windows where some placement puts enough of this BEV's ground on covered pixels
        covers = [best_cover(x, bev.valid, bev.origin_px) for x in wins]
        cover = max(covers)
        wins = [x for x, c in zip(wins, covers, strict=True) if c >= self.cfg.aerial.min_valid_fraction]
        tm["aerial"] += (time.perf_counter() - t3) * 1e3
        if not wins:
            return done("no-aerial")

        reg, win, res = self._match_best(bev, wins, prior_xy, prior_cov, tm)
        if reg.A_window_from_bev is not None:
            cover = cover_at(win, bev.valid, reg.A_window_from_bev)
        dbg = self._debug(bev, win, res, reg) if want_debug else None
        if reg.xy_m is None or reg.cov_m2 is None or not (reg.ok or reg.status == "far-from-prior"):
            return done(reg.status, reg, dbg=dbg)
        yaw = float(wrap_angle(reg.yaw_rad)) if np.isfinite(reg.yaw_rad) else float("nan")
        scale = reg.scale
        if (self.cfg.calibration.estimate_height and isinstance(res, DenseAlignment) and reg.ok
                and reg.A_window_from_bev is not None):
            t4 = time.perf_counter()  # the rigid dense fit has no scale: measure it (frontend/height.py)
            geo = BevGeometry(self.camera.intrinsics, self.camera.height_m, pitch, roll, bev.origin_px, bev.gsd_m)
            s = bev_scale(bev.image, bev.valid, win.gray, win.valid, reg.A_window_from_bev, geo)
            scale = float("nan") if s is None else s
            tm["scale"] = (time.perf_counter() - t4) * 1e3
        q = FixQuality(reg.matches, reg.inliers, reg.residual_px, reg.score, scale, yaw)
        cov = reg.cov_m2 + attitude_cov(bev, self.camera.height_m, yaw if np.isfinite(yaw) else heading_rad,
                                        float(getattr(attitude, "sigma_pitch_rad", 0.0) or 0.0),
                                        float(getattr(attitude, "sigma_roll_rad", 0.0) or 0.0))
        fix = AbsoluteFix(frame, t, float(reg.xy_m[0]), float(reg.xy_m[1]), cov, q)
        if not reg.ok:  # far from the prior: kept aside, not emitted
            return done(reg.status, reg, dbg=dbg, candidate=fix)
        return done("ok", reg, fix, dbg)

    def _match_best(self, bev: Bev, wins: list[AerialWindow], prior_xy: np.ndarray, prior_cov: np.ndarray,
                    tm: dict[str, float]) -> tuple[Registration, AerialWindow, Matches | DenseAlignment | None]:
        """Match and register every window; the best registration (:func:`_rank`), its window and match.
        Adds the ``match``, ``match.*`` and ``register`` stage times to ``tm``."""
        tm["match"] = tm["register"] = 0.0
        best: tuple[Registration, AerialWindow, Matches | DenseAlignment | None] | None = None
        for win in wins:
            ta = time.perf_counter()
            res = self.matcher.match(bev, win)
            tb = time.perf_counter()
            reg = self.registrar.register(res, bev, win, prior_xy, prior_cov)
            tc = time.perf_counter()
            tm["match"] += (tb - ta) * 1e3
            for k, v in getattr(self.matcher, "timings_ms", {}).items():
                tm[f"match.{k}"] = tm.get(f"match.{k}", 0.0) + v
            tm["register"] += (tc - tb) * 1e3
            if best is None or _rank(reg) > _rank(best[0]):
                best = (reg, win, res)
        assert best is not None
        return best

    # --- debug figures (the report's 4.1-4.3) -------------------------------------------------------
    def _debug(self, bev: Bev, win: AerialWindow, res: Matches | DenseAlignment | None,
               reg: Registration) -> dict[str, np.ndarray]:
        def bgr(img: np.ndarray) -> np.ndarray:
            return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img.copy()

        out = {"bev": bgr(bev.image)}
        wimg = bgr(win.image)
        if isinstance(res, Matches) and len(res):
            h = max(wimg.shape[0], bev.image.shape[0])
            canvas = np.zeros((h, wimg.shape[1] + bev.image.shape[1], 3), np.uint8)
            canvas[:wimg.shape[0], :wimg.shape[1]] = wimg
            canvas[:bev.image.shape[0], wimg.shape[1]:] = bgr(bev.image)
            inl = reg.inlier_mask if reg.inlier_mask is not None else np.zeros(len(res), bool)
            for k, (pb, pw) in enumerate(zip(res.xy_bev_px, res.xy_window_px, strict=True)):
                col = (0, 255, 0) if k < len(inl) and inl[k] else (0, 0, 255)
                cv2.line(canvas, (int(pw[0]), int(pw[1])), (int(pb[0]) + wimg.shape[1], int(pb[1])), col, 1)
            out["matches"] = canvas
        if reg.A_window_from_bev is not None:
            A = reg.A_window_from_bev
            warped = cv2.warpPerspective(bgr(bev.image), A, (wimg.shape[1], wimg.shape[0]))
            m = cv2.warpPerspective(bev.valid.astype(np.uint8), A, (wimg.shape[1], wimg.shape[0])) > 0
            ov = wimg.copy()
            ov[m] = (0.5 * ov[m] + 0.5 * warped[m]).astype(np.uint8)
            cam = A @ np.array([bev.origin_px[0], bev.origin_px[1], 1.0])
            cv2.circle(ov, (int(cam[0] / cam[2]), int(cam[1] / cam[2])), 5, (0, 0, 255), 2)
            cv2.circle(ov, (int(win.prior_px[0]), int(win.prior_px[1])), 5, (255, 0, 0), 2)
            out["overlay"] = ov
        return out


_ORDER = ("no-aerial", "few-matches", "weak-peak", "few-inliers", "low-inlier-ratio", "bad-scale",
          "far-from-prior", "ok")


def attitude_cov(bev: Bev, height_m: float, yaw_rad: float, sigma_pitch_rad: float, sigma_roll_rad: float) -> np.ndarray:
    """2x2 world covariance (m^2) that the attitude's uncertainty adds to the fix.

    A pitch error dp stretches the BEV's range: a ground point at distance d moves by about
    d^2 dp / h along the heading. A roll error dr moves a ground point at lateral offset x by about
    (h + x^2 / h) dr across it. The registration centres the BEV's content, so the camera point moves
    by the mean of these over the BEV's valid pixels: E[d^2] dp / h along, (h + E[x^2] / h) dr across."""
    vv, uu = np.nonzero(bev.valid)
    if len(vv) == 0:
        return np.zeros((2, 2))
    d2, x2 = np.mean(bev.ground_from_px(np.column_stack([uu, vv])) ** 2, axis=0)  # mean squares: forward, lateral
    h = height_m
    f = np.array([np.cos(yaw_rad), np.sin(yaw_rad)])
    left = np.array([-f[1], f[0]])
    cov = np.zeros((2, 2))
    if np.isfinite(sigma_pitch_rad) and sigma_pitch_rad > 0:
        cov += (d2 / h * sigma_pitch_rad) ** 2 * np.outer(f, f)
    if np.isfinite(sigma_roll_rad) and sigma_roll_rad > 0:
        cov += ((h + x2 / h) * sigma_roll_rad) ** 2 * np.outer(left, left)
    return cov


def _range_cfg(cfg: Config, camera: CameraMount) -> Any:
    """The localizer's IPM config: out to ``ipm.localize_far_m``, and no further than the camera's sampling
    supports where ``ipm.localize_max_footprint`` is set."""
    ipm = cfg.ipm if cfg.ipm.localize_far_m is None else cfg.ipm.model_copy(update={"far_m": cfg.ipm.localize_far_m})
    if cfg.ipm.localize_max_footprint is not None:
        reach = supported_range_m(camera.intrinsics.fy, camera.height_m, cfg.ipm.gsd_m, cfg.ipm.localize_max_footprint)
        ipm = ipm.model_copy(update={"far_m": min(ipm.far_m, max(reach, cfg.ipm.near_m + 8.0))})
    return ipm


def supported_range_m(fy_px: float, height_m: float, gsd_m: float, max_footprint: float) -> float:
    """The ground distance (m) out to which one image row covers at most ``max_footprint`` BEV cells of
    ``gsd_m`` along the view: a row spans ``(d^2 + h^2) / (f_y h)`` metres of ground at distance d,
    whatever the pitch (d = h / tan(depression), dd/d(depression) = -(d^2 + h^2) / h)."""
    return float(np.sqrt(max(max_footprint * gsd_m * fy_px * height_m - height_m**2, 0.0)))


def _rank(reg: Registration) -> tuple[int, float]:
    r = _ORDER.index(reg.status) if reg.status in _ORDER else 0
    s = reg.inliers if reg.inliers else (reg.score if np.isfinite(reg.score) else -1.0)
    return r, float(s)


def _quality(reg: Registration | None) -> FixQuality:
    if reg is None:
        return FixQuality()
    return FixQuality(reg.matches, reg.inliers, reg.residual_px, reg.score, reg.scale, reg.yaw_rad)
