"""Aerial windows: the part of the orthophoto that a frame's BEV can lie on, in the BEV's own layout.

Frames and conventions: map coordinates are metres in the working CRS (x east, y north); headings
are radians counter-clockwise from east. A window is a raster of ``gsd_m`` metres per pixel whose
up (-v) direction points along the prior heading, so the BEV (whose up is the body's forward) and
the window differ by a small rotation (the heading error) and a translation (the position error).
``AerialWindow.georef`` maps a window pixel (pixel centres at integers) to map coordinates exactly.

Everything that does not depend on the frame is computed once per orthophoto in
:class:`AerialBase`: the orthophoto resampled to the working gsd, its grey image, its gradients
and its validity mask. A window is then one ``warpAffine`` of those rasters.

Coverage: an orthophoto may end (its extent, nodata, alpha) inside a window. ``AerialWindow.valid`` marks
the covered pixels; a window is cut wherever it holds any, and the share of the BEV's ground that lands on
covered pixels (:func:`best_cover` over the placements searched, :func:`cover_at` at a pose) decides
whether a frame is searched at all (``AerialConfig.min_valid_fraction``, carried as ``AerialWindow.min_cover``
for the matcher, which searches only placements with at least that share).

Policies (``AerialConfig.policy``):

- ``prior``: one window, continuous heading, sized by the BEV's extent swept over
  +-``sigma_k`` heading sigmas plus a margin of ``sigma_k`` position sigmas.
- ``report``: the report's preprocessing: the aerial rotated by the multiple of 90 deg nearest
  the GPS heading, three square windows ahead of the GPS point.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property

import cv2
import numpy as np

from frontend.ipm import bev_ground_from_px
from fusion.core.config import AerialConfig
from fusion.core.raster import Orthophoto, RasterGeoref


def gray_f32(image: np.ndarray) -> np.ndarray:
    """HxW[x3] image -> HxW float32 grey."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    return image.astype(np.float32)


def gradients(gray: np.ndarray, blur_sigma_px: float = 1.0) -> np.ndarray:
    """HxW float32 grey -> HxWx2 float32 (d/du, d/dv) per pixel (Sobel, after a Gaussian blur)."""
    g = cv2.GaussianBlur(gray, (0, 0), blur_sigma_px) if blur_sigma_px > 0 else gray
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=1.0 / 8.0)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=1.0 / 8.0)
    return np.dstack([gx, gy])


@dataclass
class AerialBase:
    """The orthophoto resampled once to the working gsd (north-up), with its frame-independent
    features. ``image``: HxW[x3] uint8; ``gray``: HxW float32; ``grad``: HxWx2 float32 (d/du, d/dv);
    ``valid``: HxW bool; ``georef``: pixel <-> map. ``cache`` holds matcher features of the whole
    orthophoto (e.g. SIFT keypoints), keyed by the matcher."""

    image: np.ndarray
    gray: np.ndarray
    grad: np.ndarray
    valid: np.ndarray
    georef: RasterGeoref
    source: str = ""
    cache: dict[str, object] = field(default_factory=dict)
    valid_u8: np.ndarray | None = None  # ``valid`` as 0/1 uint8, for warping
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def cached(self, key: str, make: Callable[[], object]) -> object:
        """``cache[key]``, made by ``make()`` on first use; one thread makes it while the others wait
        (localizers in several threads share one base: a whole orthophoto's features are made once)."""
        with self._lock:
            if key not in self.cache:
                self.cache[key] = make()
            return self.cache[key]

    @classmethod
    def from_orthophoto(cls, ortho: Orthophoto, gsd_m: float) -> AerialBase:
        g = ortho.georef
        if not g.is_north_up:
            raise ValueError(f"{ortho.source}: the orthophoto must be north-up")
        x0, a, _, y0, _, e = g.transform
        s = a / gsd_m  # resize factor
        if abs(s - 1.0) < 1e-3 and abs(-e - a) < 1e-9 * a:
            image, valid = ortho.image, ortho.valid
            georef = g
        else:
            w = max(1, int(round(g.width * s)))
            h = max(1, int(round(g.height * -e / gsd_m)))
            interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
            image = cv2.resize(ortho.image, (w, h), interpolation=interp)
            valid = cv2.resize(ortho.valid.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
            # exact pixel size of the resized grid (the extent is kept)
            georef = RasterGeoref((x0, g.width * a / w, 0.0, y0, 0.0, g.height * e / h), w, h, g.crs)
        gray = gray_f32(image)
        return cls(image, gray, gradients(gray), valid, georef, ortho.source,
                   valid_u8=np.ascontiguousarray(valid, dtype=np.uint8))


@dataclass(frozen=True)
class AerialWindow:
    """A window of the orthophoto in the BEV's layout: up (-v) is ``heading_rad``.

    ``image``: HxW[x3] uint8; ``gray``: HxW float32; ``grad``: HxWx2 float32 (d/du, d/dv in window
    pixels), each warped from ``base`` on first access unless given (``image_``, ``gray_``, ``grad_``); ``valid``: HxW bool; ``georef``: window pixel -> map (m); ``prior_px``: the prior position
    (u, v); ``base_from_window``: 2x3, window pixel -> pixel of ``base``; ``heading_sweep_rad``: the
    half-range of heading error (rad) that a matcher should search; ``heading_sigma_rad`` and
    ``prior_cov_px`` (2x2, window px^2) the prior's uncertainty, for matchers that weigh modes by it;
    ``min_cover``: the least share of the BEV's ground on covered (``valid``) pixels a searched placement
    needs."""

    image_: np.ndarray | None
    gray_: np.ndarray | None
    grad_: np.ndarray | None
    valid: np.ndarray
    georef: RasterGeoref
    heading_rad: float
    prior_px: tuple[float, float]
    base_from_window: np.ndarray
    base: AerialBase | None = None
    heading_sweep_rad: float = 0.0
    heading_sigma_rad: float = 0.0
    prior_cov_px: np.ndarray | None = None
    min_cover: float = 0.0

    # image, gray and grad are warped from the base on first use (a matcher needs one or none of them)
    @cached_property
    def image(self) -> np.ndarray:
        return self.image_ if self.image_ is not None else self._warp(self._base().image)

    @cached_property
    def gray(self) -> np.ndarray:
        if self.gray_ is not None:
            return self.gray_
        return self._warp(self._base().gray) if self.image_ is None else gray_f32(self.image_)

    @cached_property
    def grad(self) -> np.ndarray:
        if self.grad_ is not None:
            return self.grad_
        if self.base is None:
            return gradients(self.gray)
        # the gradient is a covector: d/d(window px) = A_lin^T d/d(base px), per pixel
        L = np.asarray(self.base_from_window, dtype=np.float32)[:, :2]
        return cv2.transform(self._warp(self.base.grad), np.ascontiguousarray(L.T))

    def _base(self) -> AerialBase:
        if self.base is None:
            raise ValueError("AerialWindow without a base needs its image, gray and grad given")
        return self.base

    def _warp(self, src: np.ndarray) -> np.ndarray:
        h, w = self.valid.shape
        return cv2.warpAffine(src, np.asarray(self.base_from_window, dtype=np.float64), (w, h),
                              flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=0)

    @property
    def gsd_m(self) -> float:
        return self.georef.gsd_m

    @property
    def valid_fraction(self) -> float:
        return float(self.valid.mean()) if self.valid.size else 0.0


def _bev_corners_ground(size_px: tuple[int, int], origin_px: tuple[float, float], gsd_m: float) -> np.ndarray:
    """(4, 2) ground (x forward, y left, m) of the BEV's outer corners (layout of frontend.ipm)."""
    w, h = size_px
    return bev_ground_from_px(np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]),
                              origin_px, gsd_m)


class AerialWindower:
    """Cuts aerial windows around a prior. Built once per orthophoto; ``gsd_m`` is the BEV's."""

    def __init__(self, cfg: AerialConfig, ortho: Orthophoto, gsd_m: float) -> None:
        self.cfg = cfg
        self.gsd_m = float(gsd_m)
        self.base = AerialBase.from_orthophoto(ortho, self.gsd_m)

    # --- geometry -------------------------------------------------------------------------------
    def margin_m(self, prior_cov: np.ndarray) -> float:
        """Half-size added to each side for the position uncertainty: sigma_k * largest sigma (m)."""
        sig = float(np.sqrt(max(np.linalg.eigvalsh(np.asarray(prior_cov, dtype=np.float64)).max(), 0.0)))
        return float(np.clip(self.cfg.sigma_k * sig, self.cfg.min_margin_m, self.cfg.max_margin_m))

    def heading_sweep_rad(self, heading_sigma_rad: float) -> float:
        """Half-range of the heading search (rad): sigma_k sigmas, at most ``max_heading_search_deg``."""
        return float(min(self.cfg.sigma_k * abs(heading_sigma_rad), np.deg2rad(self.cfg.max_heading_search_deg)))

    def extent(self, prior_cov: np.ndarray, heading_sigma_rad: float, bev_size_px: tuple[int, int],
               origin_px: tuple[float, float]) -> tuple[float, float, float, float]:
        """(fwd_min, fwd_max, left_min, left_max) in metres about the prior, in the heading frame."""
        corners = _bev_corners_ground(bev_size_px, origin_px, self.gsd_m)
        sweep = self.heading_sweep_rad(heading_sigma_rad)
        pts = [corners]
        for a in np.linspace(-sweep, sweep, 9):
            c, s = np.cos(a), np.sin(a)
            pts.append(corners @ np.array([[c, s], [-s, c]]))
        # the rotation about the camera point sweeps arcs: include the arc's extreme points
        p = np.concatenate(pts)
        m = self.margin_m(prior_cov)
        return (float(p[:, 0].min() - m), float(p[:, 0].max() + m), float(p[:, 1].min() - m),
                float(p[:, 1].max() + m))

    # --- cutting --------------------------------------------------------------------------------
    def cut_box(self, prior_xy: np.ndarray, heading_rad: float, box_m: tuple[float, float, float, float],
                heading_sweep_rad: float = 0.0) -> AerialWindow | None:
        """The window covering ``box_m`` = (fwd_min, fwd_max, left_min, left_max) metres about
        ``prior_xy`` (map, m) in the frame of ``heading_rad``; None if the box misses the orthophoto."""
        f0, f1, l0, l1 = box_m
        g = self.gsd_m
        w = int(np.ceil((l1 - l0) / g))
        h = int(np.ceil((f1 - f0) / g))
        fc, lc = 0.5 * (f0 + f1), 0.5 * (l0 + l1)
        fwd = np.array([np.cos(heading_rad), np.sin(heading_rad)])
        left = np.array([-fwd[1], fwd[0]])
        centre = np.asarray(prior_xy, dtype=np.float64) + fc * fwd + lc * left
        georef = RasterGeoref.centred(float(centre[0]), float(centre[1]), g, w, h, yaw_up_rad=float(heading_rad),
                                      crs=self.base.georef.crs)
        if not self._overlaps(georef):
            return None
        M = np.linalg.inv(self.base.georef.matrix) @ georef.matrix  # window px -> base px
        A = M[:2].astype(np.float64)
        b = self.base
        vu8 = b.valid_u8 if b.valid_u8 is not None else b.valid.astype(np.uint8)
        valid = cv2.warpAffine(vu8, A, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
        prior_px = georef.px_from_map(np.asarray(prior_xy, dtype=np.float64)[None])[0]
        return AerialWindow(None, None, None, valid, georef, float(heading_rad),
                            (float(prior_px[0]), float(prior_px[1])), A, b, float(heading_sweep_rad))

    def _overlaps(self, georef: RasterGeoref) -> bool:
        bx0, by0, bx1, by1 = self.base.georef.bounds
        x0, y0, x1, y1 = georef.bounds
        return x0 < bx1 and x1 > bx0 and y0 < by1 and y1 > by0

    def windows(self, prior_xy: np.ndarray, prior_cov: np.ndarray, heading_rad: float, heading_sigma_rad: float,
                bev_size_px: tuple[int, int], origin_px: tuple[float, float]) -> list[AerialWindow]:
        """The windows to search for a BEV of ``bev_size_px`` = (width, height) with its camera point at
        ``origin_px``, given the prior (map m, 2x2 cov m^2) and the heading (rad, sigma rad).
        Only windows that hold covered ground (valid orthophoto pixels); the prior itself may lie off
        the orthophoto or over its nodata. Empty when none does."""
        if self.cfg.policy == "report":
            wins = self._report_windows(prior_xy, heading_rad, bev_size_px, origin_px, heading_sigma_rad)
        else:
            box = self.extent(prior_cov, heading_sigma_rad, bev_size_px, origin_px)
            win = self.cut_box(prior_xy, heading_rad, box, self.heading_sweep_rad(heading_sigma_rad))
            wins = [] if win is None else [self._with_prior(win, prior_cov, heading_sigma_rad)]
        return [replace(w, min_cover=self.cfg.min_valid_fraction) for w in wins if w.valid.any()]

    @staticmethod
    def _with_prior(win: AerialWindow, prior_cov: np.ndarray, heading_sigma_rad: float) -> AerialWindow:
        L = np.linalg.inv(win.georef.matrix[:2, :2])  # map m -> window px
        cov_px = L @ np.asarray(prior_cov, dtype=np.float64) @ L.T
        return replace(win, heading_sigma_rad=float(abs(heading_sigma_rad)), prior_cov_px=cov_px)

    def _report_windows(self, prior_xy: np.ndarray, heading_rad: float, bev_size_px: tuple[int, int],
                        origin_px: tuple[float, float], heading_sigma_rad: float) -> list[AerialWindow]:
        """The report's policy: heading snapped to the nearest multiple of 90 deg; three square windows
        of the BEV's larger extent, ahead of the GPS point (left, centre, right)."""
        snapped = float(np.round(heading_rad / (np.pi / 2)) * (np.pi / 2))
        # the snapped window is off by up to 45 deg plus the heading's own uncertainty
        sweep = min(abs(heading_rad - snapped) + self.heading_sweep_rad(heading_sigma_rad), np.pi / 2)
        corners = _bev_corners_ground(bev_size_px, origin_px, self.gsd_m)
        side = float(max(np.ptp(corners[:, 0]), np.ptp(corners[:, 1])))
        out = []
        for lc in (0.5 * side, 0.0, -0.5 * side):
            win = self.cut_box(prior_xy, snapped, (0.0, side, lc - side / 2, lc + side / 2), sweep)
            if win is not None:
                out.append(win)  # the report searched without a prior: none attached
        return out


# --- coverage: the share of the BEV's ground that lands on covered orthophoto pixels ------------------
def footprint_box(A_window_from_bev: np.ndarray, bev_shape: tuple[int, ...], window_shape: tuple[int, ...],
                  pad_px: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1): the window pixels under a BEV of ``bev_shape`` (rows, cols) placed by
    ``A_window_from_bev`` (2x3 or 3x3, affine part used), padded by ``pad_px`` and clipped to the window."""
    A = np.asarray(A_window_from_bev, dtype=np.float64)[:2]
    h0, w0 = bev_shape[:2]
    corners = np.array([[0, 0], [w0 - 1, 0], [w0 - 1, h0 - 1], [0, h0 - 1]], np.float64)
    fp = corners @ A[:, :2].T + A[:, 2]
    H, W = window_shape[:2]
    x0, y0 = max(int(fp[:, 0].min()) - pad_px, 0), max(int(fp[:, 1].min()) - pad_px, 0)
    x1, y1 = min(int(fp[:, 0].max()) + pad_px + 1, W), min(int(fp[:, 1].max()) + pad_px + 1, H)
    return x0, y0, x1, y1


def rotated_mask(mask: np.ndarray, origin_px: tuple[float, float], phi_rad: float) -> np.ndarray:
    """float32 ``mask`` (HxW) turned by ``phi_rad`` about ``origin_px`` (x' = R(phi) (x - o) + o_c) into the
    smallest canvas that holds it; values in [0, 1]."""
    h, w = mask.shape
    o = np.asarray(origin_px, dtype=np.float64)
    c, s = np.cos(phi_rad), np.sin(phi_rad)
    R = np.array([[c, -s], [s, c]])
    corners = (np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]) - o) @ R.T
    lo, hi = np.floor(corners.min(axis=0)), np.ceil(corners.max(axis=0))
    M = np.hstack([R, (-lo - 0.5 - R @ o)[:, None]])
    size = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))
    return cv2.warpAffine(mask.astype(np.float32), M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=0)


def best_cover(window: AerialWindow, bev_valid: np.ndarray, origin_px: tuple[float, float], factor: int = 4,
               n_angles: int = 5) -> float:
    """The largest share of ``bev_valid`` (the BEV's ground, HxW bool) that one placement inside the window
    puts on covered pixels, over translations (every ``factor`` px) and ``n_angles`` rotations within the
    window's heading sweep. 1.0 for a window without nodata; 0.0 when the BEV does not fit in the window."""
    if window.valid.all():
        return 1.0
    h, w = window.valid.shape
    cov = cv2.resize(window.valid.astype(np.float32), (max(w // factor, 1), max(h // factor, 1)),
                     interpolation=cv2.INTER_AREA)
    sweep = float(window.heading_sweep_rad)
    best = 0.0
    for phi in (np.linspace(-sweep, sweep, n_angles) if sweep > 0 else [0.0]):
        m = rotated_mask(bev_valid, origin_px, float(phi))
        mh, mw = m.shape
        m = cv2.resize(m, (max(mw // factor, 1), max(mh // factor, 1)), interpolation=cv2.INTER_AREA)
        n = float(m.sum())
        if n <= 0 or m.shape[0] > cov.shape[0] or m.shape[1] > cov.shape[1]:
            continue
        best = max(best, float(cv2.matchTemplate(cov, m, cv2.TM_CCORR).max()) / n)
    return float(min(best, 1.0))


def cover_at(window: AerialWindow, bev_valid: np.ndarray, A_window_from_bev: np.ndarray, step: int = 2) -> float:
    """The share of ``bev_valid`` (HxW bool; every ``step``-th pixel) that ``A_window_from_bev`` (2x3 or 3x3,
    BEV px -> window px) puts on covered window pixels."""
    vv, uu = np.nonzero(bev_valid[::step, ::step])
    if len(vv) == 0:
        return 0.0
    A = np.eye(3)
    a = np.asarray(A_window_from_bev, dtype=np.float64)
    A[:a.shape[0]] = a
    p = np.stack([uu * step, vv * step, np.ones(len(uu))], axis=1) @ A.T
    xy = p[:, :2] / p[:, 2:3]
    h, w = window.valid.shape
    u, v = np.round(xy[:, 0]).astype(int), np.round(xy[:, 1]).astype(int)
    inside = (u >= 0) & (v >= 0) & (u < w) & (v < h)
    on = np.zeros(len(u), bool)
    on[inside] = window.valid[v[inside], u[inside]]
    return float(on.mean())
