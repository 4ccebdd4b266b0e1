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

Evidence and covariance: the peak's NCC (``score``), the ratio of the best peak to the best peak
more than ``dense_exclusion_m`` away (``peak_ratio``; repeated dashes alias along the road), the
curvature of the fine surface at the peak and the spread of the coarse surface's secondary peaks
(weighted by ``exp(-(p1 - p_i) / dense_spread_tau)``), which elongates the covariance along the
road where dashes alias.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from frontend.aerial import gradients
from frontend.matchers import DenseAlignment, eroded
from fusion.core.config import MatcherConfig

#: rows per block when a whole orthophoto's field is computed (bounds the temporaries to a few MiB)
_ROWS = 256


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
        valid = eroded(window.valid, 2) > 0
        base = window.base
        if base is None:
            return doubled_angle(window.grad, valid, self.cfg.dense_noise_k)
        key = f"dense:field:{self.cfg.dense_noise_k}"
        field_b = base.cached(key, lambda: doubled_angle(base.grad, eroded(base.valid, 2) > 0, self.cfg.dense_noise_k))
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
        # only the window region under the BEV at the coarse pose (plus the search margin) takes part
        h0, w0 = vb.shape
        corners = np.array([[0, 0], [w0 - 1, 0], [w0 - 1, h0 - 1], [0, h0 - 1]], np.float64)
        fp = (corners - o) @ R.T + cam0
        H, W = wvalid.shape
        pad = 3 * F + 8
        x0, y0 = max(int(fp[:, 0].min()) - pad, 0), max(int(fp[:, 1].min()) - pad, 0)
        x1, y1 = min(int(fp[:, 0].max()) + pad + 1, W), min(int(fp[:, 1].max()) + pad + 1, H)
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        sub = wf[y0:y1, x0:x1]
        Iw = np.sqrt((sub * sub).sum(axis=2)).astype(np.float32)
        Im = eroded(wvalid[y0:y1, x0:x1], 2)
        Tm = vb.astype(np.uint8)
        cam0 = cam0 - [x0, y0]
        W0 = np.hstack([R, (cam0 - R @ o)[:, None]]).astype(np.float32)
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
        F = int(cfg.dense_coarse_factor)
        tick = time.perf_counter()
        self.timings_ms: dict[str, float] = {}
        wf = self.window_field(window)
        H, W = wf.shape[:2]
        Hp, Wp = int(np.ceil(H / F) * F), int(np.ceil(W / F) * F)
        wf = _pad_to(wf, Hp, Wp)
        wf_c = _down(wf, F)
        vw = _pad_to(window.valid, Hp, Wp)
        e_full = cv2.norm(wf) ** 2 / max(int(np.count_nonzero(vw)), 1)  # mean window energy per valid pixel
        e_c = cv2.norm(wf_c) ** 2 / max(int(np.count_nonzero(_down(vw.astype(np.float32), F) > 0.5)), 1)
        sweep = float(getattr(window, "heading_sweep_rad", 0.0))
        step_c = np.deg2rad(cfg.dense_coarse_step_deg)
        step_f = np.deg2rad(cfg.dense_fine_step_deg)
        n_half = int(np.ceil(sweep / step_c - 1e-9))
        angles = np.arange(-n_half, n_half + 1) * step_c
        size, o_c = self._canvas(bev, float(np.abs(angles).max()) + step_c, F)
        if size[0] > Wp or size[1] > Hp:
            return None
        # the BEV's features, once; rotations act on the field
        gray = bev.image if bev.image.ndim == 2 else cv2.cvtColor(bev.image, cv2.COLOR_BGR2GRAY)
        vb = eroded(bev.valid, 3) > 0
        f0 = doubled_angle(gradients(gray.astype(np.float32)), vb, cfg.dense_noise_k)
        m0 = vb.astype(np.float32)
        o = np.asarray(bev.origin_px, dtype=np.float64)
        h0, w0 = vb.shape
        hc, wc = int(np.ceil(h0 / F) * F), int(np.ceil(w0 / F) * F)
        f0c, m0c = _down(_pad_to(f0, hc, wc), F), _down(_pad_to(m0, hc, wc), F)
        size_c = (size[0] // F, size[1] // F)
        oc_bev = (o - (F - 1) / 2.0) / F
        oc_can = (o_c - (F - 1) / 2.0) / F

        self.timings_ms["features"] = (time.perf_counter() - tick) * 1e3
        tick = time.perf_counter()
        # --- coarse: every angle at 1/F resolution ---------------------------------------------------
        surfaces = []
        for phi in angles:
            fc, mc = self._rotate_field(f0c, m0c, oc_bev, float(phi), size_c, oc_can)
            if mc.sum() < 16:
                return None
            if cfg.dense_norm == "local":
                r = cv2.matchTemplate(wf_c, fc, cv2.TM_CCORR_NORMED, mask=mc)
            else:
                r = cv2.matchTemplate(wf_c, fc, cv2.TM_CCORR) / (
                    float(np.linalg.norm(fc)) * np.sqrt(e_c * float(mc.sum())) + 1e-12)
            surfaces.append(np.nan_to_num(r, nan=-1.0, posinf=-1.0, neginf=-1.0))
        S = np.stack(surfaces)
        # log-posterior over (angle, cell): kappa * NCC + the prior on position (window.prior_px with
        # window.prior_cov_px) and on the angle (0 +- window.heading_sigma_rad). The prior only chooses among
        # near-equal modes (repeated dashes alias every 9 m along a road); the fix itself is the refined peak.
        logp = cfg.dense_kappa * S
        vv, uu = np.mgrid[0:S.shape[1], 0:S.shape[2]]
        cam_u, cam_v = uu * F + o_c[0], vv * F + o_c[1]  # camera point (full-res window px) of each cell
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
        phi_c = float(angles[ia])
        if 0 < ia < len(angles) - 1:
            phi_c += _parabola(S[ia - 1, iv, iu], S[ia, iv, iu], S[ia + 1, iv, iu])[0] * step_c

        self.timings_ms["coarse"] = (time.perf_counter() - tick) * 1e3
        tick = time.perf_counter()
        cam_c = np.array([iu * F, iv * F], dtype=np.float64) + o_c
        if cfg.dense_refine == "ecc":
            out = self._refine_ecc(f0, vb, o, wf, window.valid, phi_c, cam_c, F, step_c)
            self.timings_ms["fine"] = (time.perf_counter() - tick) * 1e3
            if out is not None:
                cam, phi, cov_fit, sig_phi, n_support = out
                return DenseAlignment((float(cam[0]), float(cam[1])), phi, cov_fit + cov_spread, sig_phi, p1,
                                      float(peak_ratio), (float(o[0]), float(o[1])), n_support, alias_prob, S)
            # ECC did not converge near the coarse peak: the coarse cell, with its own (coarse) uncertainty
            cov_c = np.eye(2) * (F * F / 12.0 + (np.linalg.norm(cam_c - o_c) * step_c) ** 2 / 12.0)
            return DenseAlignment((float(cam_c[0]), float(cam_c[1])), phi_c, cov_c + cov_spread, step_c, p1,
                                  float(peak_ratio), (float(o[0]), float(o[1])), int(vb.sum()), alias_prob, S)
        # --- refinement by NCC: the angle by two parabola stages, then the position at full resolution ---------
        def level(L: int, tl_full: np.ndarray, rad_full: int):  # noqa: ANN202
            """A correlator at resolution 1/L around the template top-left ``tl_full`` (full-res px)."""
            fL, mL = (f0, m0) if L == 1 else (_down(_pad_to(f0, hc, wc), L), _down(_pad_to(m0, hc, wc), L))
            wL = wf if L == 1 else _down(wf, L)
            oL, ocL = (o - (L - 1) / 2.0) / L, (o_c - (L - 1) / 2.0) / L
            sizeL = (size[0] // L, size[1] // L)
            tl = np.round(np.asarray(tl_full) / L).astype(int)
            rad = max(1, int(np.ceil(rad_full / L)))
            u0, v0 = max(tl[0] - rad, 0), max(tl[1] - rad, 0)
            u1, v1 = min(tl[0] + rad + sizeL[0], wL.shape[1]), min(tl[1] + rad + sizeL[1], wL.shape[0])
            crop = np.ascontiguousarray(wL[v0:v1, u0:u1])
            energy = np.ascontiguousarray((crop * crop).sum(axis=2))
            eL = e_full if L == 1 else e_c

            def ncc(phi: float) -> tuple[np.ndarray, int, tuple[int, int]]:
                f, m = self._rotate_field(fL, mL, oL, phi, sizeL, ocL)
                num = cv2.matchTemplate(crop, f, cv2.TM_CCORR)
                if cfg.dense_norm == "local":
                    den = np.sqrt(np.maximum(cv2.matchTemplate(energy, m, cv2.TM_CCORR), 1e-12)) * float(np.linalg.norm(f))
                else:
                    den = np.sqrt(eL * float(m.sum())) * float(np.linalg.norm(f))
                return num / np.maximum(den, 1e-12), int(m.sum()), (u0, v0)
            return ncc

        L_mid = 1  # half resolution (2) was measured less accurate in angle (0.4 deg) on the test pairs
        tl0 = np.array([iu * F, iv * F])  # the coarse peak as the template's top-left, full resolution
        ncc_mid = level(L_mid, tl0, 2 * F)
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
        ncc_full = level(1, np.array([(a0 + ju) * L_mid, (b0 + jv) * L_mid]), 2 * L_mid)
        r, n_support, (u0, v0) = ncc_full(phi)
        score = float(r.max())
        jv, ju = np.unravel_index(int(np.argmax(r)), r.shape)
        du = dv = 0.0
        huu = hvv = huv = 0.0
        if 0 < ju < r.shape[1] - 1:
            du, huu = _parabola(r[jv, ju - 1], r[jv, ju], r[jv, ju + 1])
        if 0 < jv < r.shape[0] - 1:
            dv, hvv = _parabola(r[jv - 1, ju], r[jv, ju], r[jv + 1, ju])
        if 0 < ju < r.shape[1] - 1 and 0 < jv < r.shape[0] - 1:
            huv = 0.25 * (r[jv + 1, ju + 1] - r[jv + 1, ju - 1] - r[jv - 1, ju + 1] + r[jv - 1, ju - 1])
        cam = np.array([u0 + ju + du, v0 + jv + dv]) + o_c

        self.timings_ms["fine"] = (time.perf_counter() - tick) * 1e3
        # --- covariance: curvature at the peak (information ~ -H * N_eff * snr) + aliasing spread ---
        Hs = -np.array([[huu, huv], [huv, hvv]])
        snr = max(score, 1e-3) / max(1.0 - score, 1e-3)
        n_eff = max(n_support / 9.0, 1.0)  # ~3x3 px correlation cells after the gradient blur
        ev, evec = np.linalg.eigh(Hs)
        ev = np.maximum(ev, 1e-4)  # a flat direction -> a large but finite variance
        cov_curv = (evec / ev) @ evec.T / (n_eff * snr) * cfg.dense_cov_scale
        cov = cov_curv + cov_spread
        sig_phi = float(step_f / np.sqrt(max(-hphi, 1e-6) * n_eff * snr)) if hphi < 0 else float(step_c)
        return DenseAlignment((float(cam[0]), float(cam[1])), phi, cov, sig_phi, score, float(peak_ratio),
                              (float(bev.origin_px[0]), float(bev.origin_px[1])), n_support, alias_prob, S)
