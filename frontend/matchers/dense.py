"""Dense cross-view alignment: masked normalised cross-correlation of oriented-gradient images.

Cross-view pairs share little texture; what they share is painted markings and curb edges. Both
images become a two-channel *doubled-angle* gradient field ``f = (gx^2 - gy^2, 2 gx gy) / (|g|^2 + c^2)``:
the two flanks of a thin painted line have the same doubled angle, so the field survives
downsampling and a contrast change; ``c`` (``dense_noise_k`` median gradient magnitudes) softens
texture noise. The BEV is rotated about its camera point over the heading uncertainty
(``window.heading_sweep_rad``) and correlated with the window (``cv2.matchTemplate``,
``TM_CCORR_NORMED`` with the BEV's valid mask) coarse to fine: every angle at ``1/dense_coarse_factor``
resolution, then a small neighbourhood at full resolution with finer angles, then a parabola fit
for sub-pixel position and angle.

Partial cover: where the window holds nodata (the orthophoto ends inside it, or has holes), the
correlation counts only the BEV pixels that fall on covered ground, in the numerator and in both energies
of the normalisation (:func:`masked_ncc`), and the search keeps only placements that put at least
``window.min_cover`` of the BEV there. A window without nodata takes the unmasked path unchanged.

Evidence and covariance: the peak's NCC (``score``), the ratio of the best peak to the best peak
more than ``dense_exclusion_m`` away (``peak_ratio``; repeated dashes alias along the road), the
curvature of the fine surface at the peak and the spread of the coarse surface's secondary peaks
(weighted by ``exp(-(p1 - p_i) / dense_spread_tau)``), which elongates the covariance along the
road where dashes alias.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from frontend.aerial import footprint_box, gradients
from frontend.matchers import DenseAlignment, eroded
from fusion.core.config import MatcherConfig

#: rows per block when a whole orthophoto's field is computed (bounds the temporaries to a few MiB)
_ROWS = 256
#: pixels dropped inside the edge of nodata: the blurred gradient of the jump to the nodata fill reaches
#: ~3 px, and a false edge along a tile's boundary would pull road edges parallel to it
NODATA_ERODE_PX = 4


def doubled_angle(grad: np.ndarray, valid: np.ndarray, noise_k: float) -> np.ndarray:
    """HxWx2 gradient (d/du, d/dv) -> HxWx2 float32 doubled-angle field, zero outside ``valid``.
    Computed in blocks of rows into one output array: for a whole orthophoto (63 Mpx at 0.1 m for a
    600 x 1000 m area) the one-shot version held three HxWx2 temporaries, 1.5 GiB."""
    h = grad.shape[0]
    g32 = grad.astype(np.float32, copy=False)
    mags = []
    for r in range(0, h, _ROWS):
        gx, gy = g32[r:r + _ROWS, :, 0], g32[r:r + _ROWS, :, 1]
        m2 = gx * gx + gy * gy
        mags.append(np.sqrt(m2[valid[r:r + _ROWS] & (m2 > 0)]))
    all_mags = np.concatenate(mags) if mags else np.zeros(0, np.float32)
    med = float(np.median(all_mags)) if all_mags.size else 1.0
    del all_mags, mags
    c2 = np.float32((noise_k * max(med, 1e-3)) ** 2)
    out = np.empty(grad.shape[:2] + (2,), np.float32)
    for r in range(0, h, _ROWS):
        gx, gy = g32[r:r + _ROWS, :, 0], g32[r:r + _ROWS, :, 1]
        den = gx * gx + gy * gy + c2
        o = out[r:r + _ROWS]
        np.divide(gx * gx - gy * gy, den, out=o[..., 0])
        np.divide(np.float32(2.0) * gx * gy, den, out=o[..., 1])
        o[~valid[r:r + _ROWS]] = 0.0
    return out


def _pad_to(a: np.ndarray, h: int, w: int) -> np.ndarray:
    ph, pw = h - a.shape[0], w - a.shape[1]
    if ph == 0 and pw == 0:
        return a
    pad = ((0, ph), (0, pw)) + ((0, 0),) * (a.ndim - 2)
    return np.pad(a, pad)


def _down(a: np.ndarray, f: int) -> np.ndarray:
    if f == 1:
        return a
    h, w = a.shape[:2]
    return cv2.resize(a, (w // f, h // f), interpolation=cv2.INTER_AREA)


def _parabola(ym: float, y0: float, yp: float) -> tuple[float, float]:
    """Vertex offset in [-0.5, 0.5] and curvature (second difference) of three samples at -1, 0, 1."""
    d2 = ym - 2.0 * y0 + yp
    if d2 >= 0:
        return 0.0, d2
    return float(np.clip(0.5 * (ym - yp) / d2, -0.5, 0.5)), d2


def _subpixel_max(r: np.ndarray) -> float:
    """The surface's maximum, refined by a parabola through the peak along u and along v."""
    jv, ju = np.unravel_index(int(np.argmax(r)), r.shape)
    y0 = float(r[jv, ju])
    best = y0
    for ym, yp in ((r[jv, ju - 1], r[jv, ju + 1]) if 0 < ju < r.shape[1] - 1 else (None, None),
                   (r[jv - 1, ju], r[jv + 1, ju]) if 0 < jv < r.shape[0] - 1 else (None, None)):
        if ym is None or yp is None:
            continue
        d2 = float(ym) - 2.0 * y0 + float(yp)
        if d2 < 0:
            best -= (float(ym) - float(yp)) ** 2 / (8.0 * d2)
    return best


def masked_ncc(wf: np.ndarray, f: np.ndarray, m: np.ndarray, cov_w: np.ndarray, e_mean: float, norm: str,
               energy: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """NCC of the template field ``f`` (hxwx2, zero off its 0/1 mask ``m``) at every placement in the window
    field ``wf`` (HxWx2, zero off ``cov_w``), counting only the template pixels that fall on covered window
    pixels (``cov_w``: HxW float32 in [0, 1]): the uncovered part adds to neither the numerator nor either
    energy of the normalisation. ``norm``: ``local`` (the window's energy under the template; ``energy`` is
    the window's per-pixel energy if already computed) or ``global`` (``e_mean``, the window's mean energy
    per covered pixel, times the covered count). Returns (NCC surface, covered share of ``m``), both
    (H - h + 1) x (W - w + 1)."""
    num = cv2.matchTemplate(wf, f, cv2.TM_CCORR)
    n_cov = cv2.matchTemplate(cov_w, m, cv2.TM_CCORR)  # template pixels on covered ground
    e_t = cv2.matchTemplate(cov_w, np.ascontiguousarray((f * f).sum(axis=2)), cv2.TM_CCORR)
    if norm == "local":
        w2 = energy if energy is not None else np.ascontiguousarray((wf * wf).sum(axis=2))
        e_w = cv2.matchTemplate(w2, m, cv2.TM_CCORR)
    else:
        e_w = e_mean * n_cov
    r = num / (np.sqrt(np.maximum(e_t, 0.0) * np.maximum(e_w, 0.0)) + 1e-12)
    r[n_cov < 1.0] = -1.0  # nothing covered under the template: no evidence either way
    return r, n_cov / max(float(m.sum()), 1e-9)


@dataclass
class _Fields:
    """What the correlations of one (BEV, window) pair share. The BEV: its doubled-angle field ``f0`` and mask
    ``m0`` (float32), ``vb`` (bool), camera point ``o`` (px), padded size (``hc``, ``wc``), the 1/F versions
    ``f0c``, ``m0c``; the rotation canvas ``size`` (w, h) with the camera point at ``o_c``. The window: its
    field ``wf`` (padded to a multiple of F) and ``wf_c`` at 1/F, mean energies per valid pixel ``e_full``,
    ``e_c``, and the covered pixels ``cov_w`` / ``cov_wc`` (float32, None when the window has no nodata);
    ``min_cover`` the least covered share of a searched placement."""

    F: int
    f0: np.ndarray
    m0: np.ndarray
    vb: np.ndarray
    o: np.ndarray
    hc: int
    wc: int
    f0c: np.ndarray
    m0c: np.ndarray
    size: tuple[int, int]
    o_c: np.ndarray
    wf: np.ndarray
    wf_c: np.ndarray
    e_full: float
    e_c: float
    cov_w: np.ndarray | None
    cov_wc: np.ndarray | None
    min_cover: float


class DenseMatcher:
    """``match(bev, window) -> DenseAlignment`` (see the module docstring)."""

    name = "dense"

    def __init__(self, cfg: MatcherConfig) -> None:
        self.cfg = cfg

    # --- BEV rotated about its camera point ------------------------------------------------------
    @staticmethod
    def _canvas(bev, max_abs_phi: float, pad_to: int) -> tuple[tuple[int, int], np.ndarray]:  # noqa: ANN001
        """One canvas (width, height) and camera point o_c for every rotation within +-max_abs_phi, so
        that all correlation surfaces share one grid (surface cell + o_c = camera point)."""
        h, w = bev.valid.shape
        o = np.asarray(bev.origin_px, dtype=np.float64)
        corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]]) - o
        pts = []
        for phi in np.linspace(-max_abs_phi, max_abs_phi, 2 * int(np.ceil(np.rad2deg(max_abs_phi))) + 3):
            c, s = np.cos(phi), np.sin(phi)
            pts.append(corners @ np.array([[c, -s], [s, c]]).T)
        p = np.concatenate(pts)
        lo = np.floor(p.min(axis=0) + 0.5)
        hi = np.ceil(p.max(axis=0) - 0.5)
        size = np.ceil((hi - lo + 1) / pad_to).astype(int) * pad_to
        return (int(size[0]), int(size[1])), -lo

    @staticmethod
    def _rotate_field(f: np.ndarray, m: np.ndarray, o: np.ndarray, phi: float, size: tuple[int, int],
                      o_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Turn a doubled-angle field ``f`` (HxWx2) and its mask ``m`` by ``phi`` about pixel ``o`` into a canvas
        of ``size`` with ``o`` landing on ``o_c`` (x' = R(phi) (x - o) + o_c). An edge direction turns by
        ``phi`` with the image, so the doubled angle turns by ``2 phi``."""
        c, s = np.cos(phi), np.sin(phi)
        R = np.array([[c, -s], [s, c]])
        M = np.hstack([R, (o_c - R @ o)[:, None]])
        fw = cv2.warpAffine(f, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        mw = cv2.warpAffine(m, M, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        c2, s2 = np.cos(2 * phi), np.sin(2 * phi)
        keep = (mw > 0.5).astype(np.float32)
        out = cv2.transform(fw, np.array([[c2, -s2], [s2, c2]], np.float32))  # per-pixel 2x2 turn of the values
        np.multiply(out, keep[..., None], out=out)
        return out, keep

    def window_field(self, window) -> np.ndarray:  # noqa: ANN001
        """HxWx2 doubled-angle field of the window. With an ``AerialBase`` the field of the whole orthophoto
        is computed once (cached on the base) and each window warps it: the doubled angle turns by -2 alpha
        where alpha is the base axes' rotation relative to the window's."""
        valid = eroded(window.valid, NODATA_ERODE_PX) > 0
        base = window.base
        if base is None:
            return doubled_angle(window.grad, valid, self.cfg.dense_noise_k)
        key = f"dense:field:{self.cfg.dense_noise_k}"
        field_b = base.cached(key, lambda: doubled_angle(base.grad, eroded(base.valid, NODATA_ERODE_PX) > 0,
                                                          self.cfg.dense_noise_k))
        A = np.asarray(window.base_from_window, dtype=np.float64)
        h, w = window.valid.shape
        fw = cv2.warpAffine(field_b, A, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        alpha = float(np.arctan2(A[1, 0], A[0, 0]))
        c2, s2 = np.cos(-2 * alpha), np.sin(-2 * alpha)
        out = cv2.transform(fw, np.array([[c2, -s2], [s2, c2]], np.float32))
        out *= valid[..., None]
        return out

    def _refine_ecc(self, f0: np.ndarray, vb: np.ndarray, o: np.ndarray, wf: np.ndarray, wvalid: np.ndarray,
                    phi0: float, cam0: np.ndarray, F: int, step_c: float
                    ) -> tuple[np.ndarray, float, np.ndarray, float, int] | None:
        """ECC (Euclidean) of the edge-strength images from the coarse pose; returns (camera point in window
        px, rotation, 2x2 covariance px^2 from the Gauss-Newton information, sigma of the rotation, support)
        or None when ECC fails or wanders off the coarse cell."""
        T = np.sqrt((f0 * f0).sum(axis=2)).astype(np.float32)
        c, s = np.cos(phi0), np.sin(phi0)
        R = np.array([[c, -s], [s, c]])
        A0 = np.hstack([R, (cam0 - R @ o)[:, None]])  # BEV px -> window px at the coarse pose
        # only the window region under the BEV at the coarse pose (plus the search margin) takes part
        x0, y0, x1, y1 = footprint_box(A0, vb.shape, wvalid.shape, 3 * F + 8)
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        sub = wf[y0:y1, x0:x1]
        Iw = np.sqrt((sub * sub).sum(axis=2)).astype(np.float32)
        Im = eroded(wvalid[y0:y1, x0:x1], NODATA_ERODE_PX)
        Tm = vb.astype(np.uint8)
        cam0 = cam0 - [x0, y0]
        W0 = (A0 - np.array([[0.0, 0.0, x0], [0.0, 0.0, y0]])).astype(np.float32)  # into the cut-out
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(self.cfg.dense_ecc_iters), 1e-4)
        try:
            _, Wm = cv2.findTransformECCWithMask(T, Iw, Tm, Im, W0, cv2.MOTION_EUCLIDEAN, crit, 5)
        except cv2.error:
            return None
        Wm = Wm.astype(np.float64)
        phi = float(np.arctan2(Wm[1, 0], Wm[0, 0]))
        cam = Wm[:, :2] @ o + Wm[:, 2]
        if np.linalg.norm(cam - cam0) > 2.0 * F or abs(phi - phi0) > 2.0 * step_c:
            return None
        cam = cam + [x0, y0]
        # Gauss-Newton information of the normalised correlation at the solution, over (cam_u, cam_v, phi)
        Ib = cv2.GaussianBlur(Iw, (5, 5), 0)
        Tb = cv2.GaussianBlur(T, (5, 5), 0)
        h0, w0 = T.shape
        warped = cv2.warpAffine(Ib, Wm, (w0, h0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        wm = cv2.warpAffine(Im, Wm, (w0, h0), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
        m = wm & vb
        n = int(m.sum())
        if n < 100:
            return None
        gx = cv2.Sobel(warped, cv2.CV_32F, 1, 0, ksize=3, scale=1 / 8)[m]
        gy = cv2.Sobel(warped, cv2.CV_32F, 0, 1, ksize=3, scale=1 / 8)[m]
        c, s = np.cos(phi), np.sin(phi)
        R = np.array([[c, -s], [s, c]])
        dR = np.array([[-s, -c], [c, -s]])
        gw = np.stack([gx, gy], axis=1) @ R.T  # gradient in window pixels
        vv, uu = np.nonzero(m)
        d = (np.stack([uu, vv], axis=1) - o) @ dR.T
        J = np.stack([gw[:, 0], gw[:, 1], (gw * d).sum(axis=1)], axis=1)
        t, iv_ = Tb[m].astype(np.float64), warped[m].astype(np.float64)
        st, si = t.std() + 1e-9, iv_.std() + 1e-9
        tn, inn = (t - t.mean()) / st, (iv_ - iv_.mean()) / si
        rho = float(np.mean(tn * inn))
        sig2 = float(np.mean((tn - rho * inn) ** 2))
        info = (rho / si) ** 2 * (J.T @ J) / max(sig2, 1e-6)
        try:
            cov3 = np.linalg.inv(info) * 9.0 * self.cfg.dense_cov_scale  # ~3x3 px correlation cells
        except np.linalg.LinAlgError:
            return None
        return cam, phi, cov3[:2, :2], float(np.sqrt(max(cov3[2, 2], 0.0))), n

    def match(self, bev, window) -> DenseAlignment | None:  # noqa: ANN001
        """The BEV's pose in the window, or None when the BEV has no support (nothing valid)."""
        cfg = self.cfg
        tick = time.perf_counter()
        self.timings_ms: dict[str, float] = {}
        sweep = float(getattr(window, "heading_sweep_rad", 0.0))
        step_c = np.deg2rad(cfg.dense_coarse_step_deg)
        n_half = int(np.ceil(sweep / step_c - 1e-9))
        angles = np.arange(-n_half, n_half + 1) * step_c
        fs = self._fields(bev, window, float(np.abs(angles).max()) + step_c)
        if fs is None:
            return None
        F = fs.F
        self.timings_ms["features"] = (time.perf_counter() - tick) * 1e3
        tick = time.perf_counter()
        coarse = self._coarse(fs, angles)
        if coarse is None:
            return None
        S, C, R = coarse
        ia, iv, iu, p1, peak_ratio, alias_prob, cov_spread = self._peak(S, fs, window, angles)
        edge = R is not None and self._at_cover_edge(S, R, (ia, iv, iu), window.gsd_m)
        phi_c = float(angles[ia])
        if 0 < ia < len(angles) - 1:
            phi_c += _parabola(S[ia - 1, iv, iu], S[ia, iv, iu], S[ia + 1, iv, iu])[0] * step_c
        self.timings_ms["coarse"] = (time.perf_counter() - tick) * 1e3
        tick = time.perf_counter()
        o, o_c = fs.o, fs.o_c
        origin = (float(o[0]), float(o[1]))
        cam_c = np.array([iu * F, iv * F], dtype=np.float64) + o_c
        if cfg.dense_refine == "ecc":
            out = self._refine_ecc(fs.f0, fs.vb, o, fs.wf, window.valid, phi_c, cam_c, F, step_c)
            self.timings_ms["fine"] = (time.perf_counter() - tick) * 1e3
            if out is not None:
                cam, phi, cov_fit, sig_phi, n_support = out
                return DenseAlignment((float(cam[0]), float(cam[1])), phi, cov_fit + cov_spread, sig_phi, p1,
                                      float(peak_ratio), origin, n_support, alias_prob, S, edge)
            # ECC did not converge near the coarse peak: the coarse cell, with its own (coarse) uncertainty
            cov_c = np.eye(2) * (F * F / 12.0 + (np.linalg.norm(cam_c - o_c) * step_c) ** 2 / 12.0)
            n_cov = int(fs.vb.sum() * (1.0 if C is None else float(C[ia, iv, iu])))
            return DenseAlignment((float(cam_c[0]), float(cam_c[1])), phi_c, cov_c + cov_spread, step_c, p1,
                                  float(peak_ratio), origin, n_cov, alias_prob, S, edge)
        cam, phi, cov_curv, sig_phi, score, n_support = self._refine_ncc(fs, phi_c, np.array([iu * F, iv * F]))
        self.timings_ms["fine"] = (time.perf_counter() - tick) * 1e3
        return DenseAlignment((float(cam[0]), float(cam[1])), phi, cov_curv + cov_spread, sig_phi, score,
                              float(peak_ratio), origin, n_support, alias_prob, S, edge)

    def _fields(self, bev, window, max_abs_phi: float) -> _Fields | None:  # noqa: ANN001
        """The BEV's and the window's fields (:class:`_Fields`); None when the rotated BEV does not fit."""
        cfg = self.cfg
        F = int(cfg.dense_coarse_factor)
        wf = self.window_field(window)
        H, W = wf.shape[:2]
        Hp, Wp = int(np.ceil(H / F) * F), int(np.ceil(W / F) * F)
        wf = _pad_to(wf, Hp, Wp)
        wf_c = _down(wf, F)
        vw = _pad_to(window.valid, Hp, Wp)
        e_full = cv2.norm(wf) ** 2 / max(int(np.count_nonzero(vw)), 1)  # mean window energy per valid pixel
        e_c = cv2.norm(wf_c) ** 2 / max(int(np.count_nonzero(_down(vw.astype(np.float32), F) > 0.5)), 1)
        size, o_c = self._canvas(bev, max_abs_phi, F)
        if size[0] > Wp or size[1] > Hp:
            return None
        # the covered pixels (those the window's field is kept on; padding is uncovered): None when all are
        kept = eroded(window.valid, NODATA_ERODE_PX) > 0
        cov_w = None if kept.all() else _pad_to(kept.astype(np.float32), Hp, Wp)
        # the BEV's features, once; rotations act on the field
        gray = bev.image if bev.image.ndim == 2 else cv2.cvtColor(bev.image, cv2.COLOR_BGR2GRAY)
        vb = eroded(bev.valid, 3) > 0
        f0 = doubled_angle(gradients(gray.astype(np.float32)), vb, cfg.dense_noise_k)
        m0 = vb.astype(np.float32)
        h0, w0 = vb.shape
        hc, wc = int(np.ceil(h0 / F) * F), int(np.ceil(w0 / F) * F)
        return _Fields(F, f0, m0, vb, np.asarray(bev.origin_px, dtype=np.float64), hc, wc,
                       _down(_pad_to(f0, hc, wc), F), _down(_pad_to(m0, hc, wc), F), size, o_c, wf, wf_c,
                       float(e_full), float(e_c), cov_w, None if cov_w is None else _down(cov_w, F),
                       float(getattr(window, "min_cover", 0.0)))

    def _coarse(self, fs: _Fields, angles: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None] | None:
        """(S, C, R): the NCC surfaces at 1/F resolution, one per angle (cell + o_c = camera point), -1 where a
        placement puts less than ``min_cover`` of the BEV on covered ground; C the covered shares and R the
        surfaces before that exclusion (both None when the window is covered everywhere). None when a rotated
        BEV keeps too little support."""
        cfg = self.cfg
        size_c = (fs.size[0] // fs.F, fs.size[1] // fs.F)
        oc_bev, oc_can = (fs.o - (fs.F - 1) / 2.0) / fs.F, (fs.o_c - (fs.F - 1) / 2.0) / fs.F
        surfaces, covers, raws = [], [], []
        for phi in angles:
            fc, mc = self._rotate_field(fs.f0c, fs.m0c, oc_bev, float(phi), size_c, oc_can)
            if mc.sum() < 16:
                return None
            if fs.cov_wc is not None:
                r, c = masked_ncc(fs.wf_c, fc, mc, fs.cov_wc, fs.e_c, cfg.dense_norm)
                raws.append(r.copy())
                r[c < fs.min_cover] = -1.0
                covers.append(c)
            elif cfg.dense_norm == "local":
                r = cv2.matchTemplate(fs.wf_c, fc, cv2.TM_CCORR_NORMED, mask=mc)
            else:
                r = cv2.matchTemplate(fs.wf_c, fc, cv2.TM_CCORR) / (
                    float(np.linalg.norm(fc)) * np.sqrt(fs.e_c * float(mc.sum())) + 1e-12)
            surfaces.append(np.nan_to_num(r, nan=-1.0, posinf=-1.0, neginf=-1.0))
        if not covers:
            return np.stack(surfaces), None, None
        return np.stack(surfaces), np.stack(covers), np.nan_to_num(np.stack(raws), nan=-1.0)

    def _at_cover_edge(self, S: np.ndarray, R: np.ndarray, peak: tuple[int, int, int], gsd_m: float) -> bool:
        """Whether the coarse peak is held back by the cover constraint: a placement left out for too little
        cover (``S`` -1), within ``dense_exclusion_m`` of the peak and its angle +-1 step, correlates better
        (``R``, before the exclusion) than the peak. The optimum may then lie where the orthophoto ends (on
        tiles ending beside the road, set-like seeds 3-9: the 6 fixes this refused were all 1-3 m off)."""
        ia, iv, iu = peak
        r = int(self.cfg.dense_exclusion_m / (gsd_m * self.cfg.dense_coarse_factor))
        near = (slice(max(ia - 1, 0), ia + 2), slice(max(iv - r, 0), iv + r + 1), slice(max(iu - r, 0), iu + r + 1))
        left_out = S[near] <= -1.0
        return bool((R[near][left_out] > S[ia, iv, iu]).any())

    def _peak(self, S: np.ndarray, fs: _Fields, window, angles: np.ndarray  # noqa: ANN001
              ) -> tuple[int, int, int, float, float, float, np.ndarray]:
        """The coarse peak (ia, iv, iu) of the log-posterior over (angle, cell) and its evidence: NCC ``p1``,
        ``peak_ratio``, ``alias_prob`` and the aliasing spread (2x2 covariance, full-res px^2).

        log-posterior: kappa * NCC + the prior on position (window.prior_px with window.prior_cov_px) and on the
        angle (0 +- window.heading_sigma_rad). The prior only chooses among near-equal modes (repeated dashes
        alias every 9 m along a road); the fix itself is the refined peak."""
        cfg, F = self.cfg, fs.F
        logp = cfg.dense_kappa * S
        vv, uu = np.mgrid[0:S.shape[1], 0:S.shape[2]]
        cam_u, cam_v = uu * F + fs.o_c[0], vv * F + fs.o_c[1]  # camera point (full-res window px) of each cell
        pc = getattr(window, "prior_cov_px", None)
        if cfg.dense_use_prior and pc is not None:
            d0 = np.stack([cam_u - window.prior_px[0], cam_v - window.prior_px[1]], axis=-1)
            floor_px = cfg.dense_prior_floor_m / window.gsd_m
            Pi = np.linalg.inv(np.asarray(pc, dtype=np.float64) + floor_px**2 * np.eye(2))
            logp = logp - 0.5 * np.einsum("...i,ij,...j->...", d0, Pi, d0)[None]
        hs = float(getattr(window, "heading_sigma_rad", 0.0))
        if cfg.dense_use_prior and hs > 0:
            logp = logp - 0.5 * (angles[:, None, None] / hs) ** 2
        ia, iv, iu = np.unravel_index(int(np.argmax(logp)), logp.shape)
        p1 = float(S[ia, iv, iu])
        lmax = logp.max(axis=0)
        smax = S.max(axis=0)
        excl = cfg.dense_exclusion_m / (window.gsd_m * F)
        far = (vv - iv) ** 2 + (uu - iu) ** 2 > excl**2
        # alternative modes: local maxima of the angle-max log-posterior outside the exclusion disc
        loc = (lmax >= cv2.dilate(lmax, np.ones((3, 3), np.uint8))) & far
        p2 = float(smax[loc].max()) if np.any(loc) else -1.0
        peak_ratio = p1 / p2 if p2 > 1e-6 else np.inf
        w = np.exp(np.clip(lmax[loc] - lmax[iv, iu], -700, 50))
        alias_prob = float(w.sum() / (1.0 + w.sum())) if len(w) else 0.0
        d = np.stack([uu[loc] - iu, vv[loc] - iv], axis=1) * F
        cov_spread = (d.T * w) @ d / (1.0 + w.sum()) if len(w) else np.zeros((2, 2))
        return int(ia), int(iv), int(iu), p1, float(peak_ratio), alias_prob, cov_spread

    def _correlator(self, fs: _Fields, L: int, tl_full: np.ndarray, rad_full: int
                    ) -> Callable[[float], tuple[np.ndarray, np.ndarray | float, tuple[int, int]]]:
        """NCC at resolution 1/L of the BEV turned by ``phi`` over placements within ``rad_full`` (full-res px)
        of the template top-left ``tl_full``: phi -> (surface, support (BEV pixels on covered ground; per
        placement where the window has nodata), top-left of the surface's first cell)."""
        cfg = self.cfg
        f0, m0, hc, wc = fs.f0, fs.m0, fs.hc, fs.wc
        fL, mL = (f0, m0) if L == 1 else (_down(_pad_to(f0, hc, wc), L), _down(_pad_to(m0, hc, wc), L))
        wL = fs.wf if L == 1 else _down(fs.wf, L)
        oL, ocL = (fs.o - (L - 1) / 2.0) / L, (fs.o_c - (L - 1) / 2.0) / L
        sizeL = (fs.size[0] // L, fs.size[1] // L)
        tl = np.round(np.asarray(tl_full) / L).astype(int)
        rad = max(1, int(np.ceil(rad_full / L)))
        u0, v0 = max(tl[0] - rad, 0), max(tl[1] - rad, 0)
        u1, v1 = min(tl[0] + rad + sizeL[0], wL.shape[1]), min(tl[1] + rad + sizeL[1], wL.shape[0])
        crop = np.ascontiguousarray(wL[v0:v1, u0:u1])
        energy = np.ascontiguousarray((crop * crop).sum(axis=2))
        eL = fs.e_full if L == 1 else fs.e_c
        cov_crop = None
        if fs.cov_w is not None:
            cov_crop = np.ascontiguousarray((fs.cov_w if L == 1 else _down(fs.cov_w, L))[v0:v1, u0:u1])

        def ncc(phi: float) -> tuple[np.ndarray, np.ndarray | float, tuple[int, int]]:
            f, m = self._rotate_field(fL, mL, oL, phi, sizeL, ocL)
            if cov_crop is not None:
                r, c = masked_ncc(crop, f, m, cov_crop, eL, cfg.dense_norm, energy)
                return r, c * float(m.sum()), (u0, v0)
            num = cv2.matchTemplate(crop, f, cv2.TM_CCORR)
            if cfg.dense_norm == "local":
                den = np.sqrt(np.maximum(cv2.matchTemplate(energy, m, cv2.TM_CCORR), 1e-12)) * float(np.linalg.norm(f))
            else:
                den = np.sqrt(eL * float(m.sum())) * float(np.linalg.norm(f))
            return num / np.maximum(den, 1e-12), float(int(m.sum())), (u0, v0)
        return ncc

    def _refine_ncc(self, fs: _Fields, phi_c: float, tl0: np.ndarray
                    ) -> tuple[np.ndarray, float, np.ndarray, float, float, int]:
        """Refinement by NCC from the coarse peak (``tl0``: the template's top-left, full-res px): the angle by
        two parabola stages, then the position at full resolution. Returns (camera point in window px,
        rotation, 2x2 curvature covariance px^2, sigma of the rotation, score, support)."""
        cfg = self.cfg
        step_c, step_f = np.deg2rad(cfg.dense_coarse_step_deg), np.deg2rad(cfg.dense_fine_step_deg)
        L_mid = 1  # half resolution (2) was measured less accurate in angle (0.4 deg) on the test pairs
        ncc_mid = self._correlator(fs, L_mid, tl0, 2 * fs.F)
        # angle: five samples over +-1 coarse step, a parabola; then three at +-fine step, a parabola
        phi, hphi = phi_c, 0.0
        for span, n in ((step_c, 2), (step_f, 1)):
            grid = phi + np.arange(-n, n + 1) * (span / n)
            vals = [_subpixel_max(ncc_mid(float(a))[0]) for a in grid]
            k = int(np.argmax(vals))
            if 0 < k < len(grid) - 1:
                dphi, hphi = _parabola(vals[k - 1], vals[k], vals[k + 1])
                hphi /= (span / n / step_f) ** 2  # curvature per fine step^2
                phi = float(grid[k] + dphi * span / n)
            else:
                phi, hphi = float(grid[k]), 0.0
        # the position at the refined angle, full resolution (an angle error turns the far BEV content about the
        # camera point, so the angle is settled first)
        r, _, (a0, b0) = ncc_mid(phi)
        jv, ju = np.unravel_index(int(np.argmax(r)), r.shape)
        ncc_full = self._correlator(fs, 1, np.array([(a0 + ju) * L_mid, (b0 + jv) * L_mid]), 2 * L_mid)
        r, support, (u0, v0) = ncc_full(phi)
        score = float(r.max())
        jv, ju = np.unravel_index(int(np.argmax(r)), r.shape)
        n_support = int(support[jv, ju]) if isinstance(support, np.ndarray) else int(support)
        du = dv = 0.0
        huu = hvv = huv = 0.0
        if 0 < ju < r.shape[1] - 1:
            du, huu = _parabola(r[jv, ju - 1], r[jv, ju], r[jv, ju + 1])
        if 0 < jv < r.shape[0] - 1:
            dv, hvv = _parabola(r[jv - 1, ju], r[jv, ju], r[jv + 1, ju])
        if 0 < ju < r.shape[1] - 1 and 0 < jv < r.shape[0] - 1:
            huv = 0.25 * (r[jv + 1, ju + 1] - r[jv + 1, ju - 1] - r[jv - 1, ju + 1] + r[jv - 1, ju - 1])
        cam = np.array([u0 + ju + du, v0 + jv + dv]) + fs.o_c
        # covariance: curvature at the peak (information ~ -H * N_eff * snr); the caller adds the aliasing spread
        Hs = -np.array([[huu, huv], [huv, hvv]])
        snr = max(score, 1e-3) / max(1.0 - score, 1e-3)
        n_eff = max(n_support / 9.0, 1.0)  # ~3x3 px correlation cells after the gradient blur
        ev, evec = np.linalg.eigh(Hs)
        ev = np.maximum(ev, 1e-4)  # a flat direction -> a large but finite variance
        cov_curv = (evec / ev) @ evec.T / (n_eff * snr) * cfg.dense_cov_scale
        sig_phi = float(step_f / np.sqrt(max(-hphi, 1e-6) * n_eff * snr)) if hphi < 0 else float(step_c)
        return cam, phi, cov_curv, sig_phi, score, n_support
