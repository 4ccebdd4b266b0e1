"""The geometry and statistics behind the integrity screen (backend.screen): odometry dead-reckoned per
connected stretch, fitted rigidly onto GPS fixes with a Gauss-Markov GPS error model, and the GPS noise that
the odometry cannot explain, measured from the run itself."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from fusion.core.types import OdometryDelta

#: length (s) of the windows in which odometry is fitted to GPS
WINDOW_S = 10.0
#: fewest GPS fixes a window needs
MIN_WINDOW_FIXES = 5
#: bounds (m) of the estimated short-term GPS noise
GPS_SIGMA_BOUNDS_M = (0.25, 10.0)
#: the lag (s) at which the GPS's random walk is measured against its white noise
WALK_LAG_S = 4.0
#: bounds (s) of the GPS bias's estimated time constant: the wrong pairs that the step test misses inflate
#: the differences at longer lags, and a bias that seems to wander fast hides the drifts the test looks for
TAU_BOUNDS_S = (30.0, 600.0)


def dead_reckon(chain: list[OdometryDelta | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses by chaining the odometry per connected stretch (a missing pair starts a new one at the
    origin): xy (N, 2), yaw (N,) and the stretch id per frame (N,)."""
    n = len(chain)
    brk = np.array([i == 0 or chain[i] is None for i in range(n)])
    d = np.array([[c.dx, c.dy, c.dyaw] if c is not None else [0.0, 0.0, 0.0] for c in chain]).reshape(n, 3)
    d[brk] = 0.0
    seg = np.cumsum(brk) - 1
    start = np.maximum.accumulate(np.where(brk, np.arange(n), 0))
    yc = np.cumsum(d[:, 2])
    yaw = yc - yc[start]
    yprev = np.concatenate([[0.0], yaw[:-1]])
    inc = np.column_stack([np.cos(yprev) * d[:, 0] - np.sin(yprev) * d[:, 1],
                           np.sin(yprev) * d[:, 0] + np.cos(yprev) * d[:, 1]])
    pc = np.cumsum(inc, axis=0)
    return pc - pc[start], yaw, seg


# ---------------------------------------------------------------------------------------------------
# GPS point outliers


@dataclass
class GpsNoise:
    """The GPS error the odometry cannot explain, per axis: white noise of ``white_m`` (m) on a first-order
    Gauss-Markov bias of ``bias_m`` (m) and time constant ``tau_s`` (s). The bias's level comes from the
    receiver's reported accuracy (or the configured prior); the white part and the time constant from the
    run itself (:func:`gps_noise`)."""

    white_m: float
    bias_m: float
    tau_s: float

    def covariance(self, t: np.ndarray) -> np.ndarray:
        """(n, n) per-axis covariance of the errors at times ``t`` (s)."""
        dt = np.abs(t[:, None] - t[None, :])
        return self.white_m**2 * np.eye(len(t)) + self.bias_m**2 * np.exp(-dt / self.tau_s)

    def difference_variance(self, lag_s: float) -> float:
        """Per-axis variance (m^2) of the difference of two errors ``lag_s`` apart."""
        return 2.0 * self.white_m**2 + 2.0 * self.bias_m**2 * (1.0 - math.exp(-lag_s / self.tau_s))


@dataclass
class Window:
    gi: np.ndarray  # GPS indices
    a: int  # first and last frame index spanned
    b: int
    stat: float = 0.0
    scale: float = 0.0
    dof: int = 0


class Track:
    """The odometry's dead reckoning and the GPS fixes it is tested against.

    The odometry's position variance of frame k relative to frame c is, to first order, the sum over the
    pairs m between them of the pair's own position variance and its heading variance times the squared
    lever |p_k - p_m|: with cumulative sums over the pairs it is a few array operations per query."""

    def __init__(self, t: np.ndarray, chain: list[OdometryDelta | None], tg: np.ndarray, zg: np.ndarray,
                 usable: np.ndarray) -> None:
        self.t, self.chain, self.tg, self.zg = t, chain, tg, zg
        self.xy, self.yaw, self.seg = dead_reckon(chain)
        k = np.searchsorted(t, tg, side="right") - 1  # the frame at or before each fix
        kk = np.clip(k, 0, len(t) - 2)
        # between two frames of one stretch
        self._between = (k >= 0) & (k < len(t) - 1) & (self.seg[kk] == self.seg[kk + 1])
        self.k = kk
        self.inside = self._between & usable
        self.alpha = np.clip((tg - t[kk]) / np.maximum(t[kk + 1] - t[kk], 1e-9), 0.0, 1.0)
        self._variances(chain)

    def _variances(self, chain: list[OdometryDelta | None]) -> None:
        cov = np.array([np.asarray(d.cov) if d is not None else np.zeros((3, 3)) for d in chain]).reshape(-1, 3, 3)
        sxy, sth = 0.5 * (cov[:, 0, 0] + cov[:, 1, 1]), cov[:, 2, 2]
        self._a = np.cumsum(sxy)
        self._b = np.cumsum(sth)
        self._bx = np.cumsum(sth[:, None] * self.xy, axis=0)
        self._b2 = np.cumsum(sth * np.sum(self.xy**2, axis=1))

    def with_usable(self, usable: np.ndarray) -> Track:
        """This track with other GPS fixes usable (the dead reckoning is not chained again)."""
        out = copy.copy(self)
        out.inside = self._between & usable
        return out

    def with_covariances(self, chain: list[OdometryDelta | None]) -> Track:
        """This track with the covariances of ``chain``, the same pairs otherwise (a stretch's pairs
        down-weighted: the positions are unchanged)."""
        out = copy.copy(self)
        out.chain = chain
        out._variances(chain)
        return out

    def frame_variance(self, k: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Position variance (m^2 per axis) of frames ``k`` relative to frames ``c`` (same shapes, one
        stretch each), from the pairs between them (class docstring)."""
        lo, hi = np.minimum(k, c), np.maximum(k, c)
        p = self.xy[k]
        db = self._b[hi] - self._b[lo]
        dbx = self._bx[hi] - self._bx[lo]
        lever = np.sum(p**2, axis=-1) * db - 2.0 * np.sum(p * dbx, axis=-1) + (self._b2[hi] - self._b2[lo])
        return (self._a[hi] - self._a[lo]) + 0.5 * np.maximum(lever, 0.0)

    def fix_variance(self, gi: np.ndarray, c: np.ndarray) -> np.ndarray:
        """The odometry's position variance at fixes ``gi`` relative to frames ``c`` (broadcast)."""
        k, al = self.k[gi], self.alpha[gi]
        return (1 - al) * self.frame_variance(k, c) + al * self.frame_variance(k + 1, c)

    def positions(self, gi: np.ndarray) -> np.ndarray:
        """Dead-reckoned positions at the times of GPS fixes ``gi`` (linear between frames)."""
        k, a = self.k[gi], self.alpha[gi]
        return (1 - a)[..., None] * self.xy[k] + a[..., None] * self.xy[k + 1]

    def variances(self, gi: np.ndarray) -> np.ndarray:
        """The odometry's position variance (m^2 per axis) at fixes ``gi`` relative to their middle one."""
        c = np.full(len(gi), (int(self.k[gi[0]]) + int(self.k[gi[-1]]) + 1) // 2)
        return self.fix_variance(gi, c)

    def stat(self, gi: np.ndarray, noise: GpsNoise) -> tuple[float, float, np.ndarray]:
        """The generalised least-squares rigid fit of the dead reckoning onto GPS fixes ``gi``
        (:func:`fit_windows` for one window): chi-square (2n - 3 dof), scale score (1 dof), residuals."""
        chi, sc, r = fit_windows(self, [gi], noise)
        return float(chi[0]), float(sc[0]), r[0]


#: Gauss-Newton steps of the windows' rigid fit from the weighted Procrustes start (against six steps, the
#: chi-square moved by at most 1.3e-4 of itself on the 76 windows of the four regimes' seed 1)
GN_PASSES = 2


def fit_windows(track: Track, groups: list[np.ndarray], noise: GpsNoise) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each group of GPS fixes (one odometry stretch each), the generalised least-squares rigid fit of
    the dead reckoning onto them, with the errors' covariance ``noise`` plus the odometry's own variance
    relative to the group's middle frame: its chi-square (2n - 3 dof), the score test of a scale (chi-square,
    1 dof: a stretched or shrunk dead reckoning, which the rigid fit cannot absorb and a long window shows
    best) and the residuals (W, n_max, 2; zero past a group's end). All groups at once, padded."""
    W = len(groups)
    n = max(len(g) for g in groups)
    idx = np.array([np.concatenate([g, np.full(n - len(g), g[-1])]) for g in groups])
    real = np.arange(n)[None, :] < np.array([len(g) for g in groups])[:, None]
    mid = np.array([(int(track.k[g[0]]) + int(track.k[g[-1]]) + 1) // 2 for g in groups])
    p = track.positions(idx)
    q = track.zg[idx]
    tt = track.tg[idx]
    S = noise.white_m**2 * np.eye(n)[None] + noise.bias_m**2 * np.exp(-np.abs(tt[:, :, None] - tt[:, None, :])
                                                                      / noise.tau_s)
    S += np.eye(n)[None] * track.fix_variance(idx, mid[:, None])[:, :, None]
    both = real[:, :, None] & real[:, None, :]
    S = np.where(both, S, 0.0) + np.where(real, 0.0, 1.0)[:, :, None] * np.eye(n)[None]  # pads: decoupled
    Si = np.linalg.inv(S) * both
    w = np.einsum("wii->wi", Si)
    pc = np.sum(w[:, :, None] * p, axis=1) / np.maximum(w.sum(axis=1), 1e-12)[:, None]
    p = (p - pc[:, None, :]) * real[:, :, None]
    th, tr = _procrustes_batch(p, q, np.maximum(w, 1e-12) * real)
    eye3 = 1e-12 * np.eye(3)[None]
    for it in range(GN_PASSES + 1):  # Gauss-Newton on (theta, tx, ty) with the full covariance; the last pass scores
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        pr = np.stack([c * p[:, :, 0] - s * p[:, :, 1], s * p[:, :, 0] + c * p[:, :, 1]], axis=-1)
        r = (q - pr - tr[:, None, :]) * real[:, :, None]
        A = np.zeros((W, 3, 3))
        g = np.zeros((W, 3))
        a_s = np.zeros((W, 3))
        i_ss = np.zeros(W)
        g_s = np.zeros(W)
        for ax in (0, 1):
            J = np.zeros((W, n, 3))
            J[:, :, 0] = -pr[:, :, 1] if ax == 0 else pr[:, :, 0]
            J[:, :, 1 + ax] = 1.0
            SJ = Si @ J
            A += J.transpose(0, 2, 1) @ SJ
            g += np.einsum("wni,wn->wi", SJ, r[:, :, ax])
            js = pr[:, :, ax]  # d(s R p)/ds at s = 1
            a_s += np.einsum("wni,wn->wi", SJ, js)
            Sjs = (Si @ js[:, :, None])[:, :, 0]
            i_ss += np.einsum("wi,wi->w", js, Sjs)
            g_s += np.einsum("wi,wi->w", Sjs, r[:, :, ax])
        if it == GN_PASSES:
            break
        d = np.linalg.solve(A + eye3, g[:, :, None])[:, :, 0]
        th, tr = th + d[:, 0], tr + d[:, 1:]
    chi = np.einsum("wi,wij,wj->w", r[:, :, 0], Si, r[:, :, 0]) + np.einsum("wi,wij,wj->w", r[:, :, 1], Si, r[:, :, 1])
    info = i_ss - np.einsum("wi,wi->w", a_s, np.linalg.solve(A + eye3, a_s[:, :, None])[:, :, 0])
    score = np.where(info > 1e-12, g_s * g_s / np.maximum(info, 1e-12), 0.0)
    return chi, score, r


def _procrustes_batch(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per point set w of (W, n, 2): the rotation angle (rad) and translation minimising
    sum_n w |R p + t - q|^2 (2-D, no scale)."""
    wn = w / w.sum(axis=1, keepdims=True)
    pc, qc = np.einsum("wn,wni->wi", wn, p), np.einsum("wn,wni->wi", wn, q)
    a, b = p - pc[:, None, :], q - qc[:, None, :]
    h00 = np.sum(wn * (a[:, :, 0] * b[:, :, 0] + a[:, :, 1] * b[:, :, 1]), axis=1)
    h01 = np.sum(wn * (a[:, :, 0] * b[:, :, 1] - a[:, :, 1] * b[:, :, 0]), axis=1)
    th = np.arctan2(h01, h00)
    c, s = np.cos(th), np.sin(th)
    return th, qc - np.stack([c * pc[:, 0] - s * pc[:, 1], s * pc[:, 0] + c * pc[:, 1]], axis=-1)


def windows(track: Track, length_s: float = 0.0) -> list[Window]:
    """Half-overlapping windows of ``length_s`` (default WINDOW_S) over the usable GPS fixes, each within
    one odometry stretch."""
    length_s = length_s or WINDOW_S
    out: list[Window] = []
    tg = track.tg
    m = 0
    n = len(tg)
    while m < n:
        if not track.inside[m]:
            m += 1
            continue
        hi = int(np.searchsorted(tg, tg[m] + length_s, side="right"))
        gi = np.arange(m, hi)
        gi = gi[track.inside[gi]]
        gi = gi[track.seg[track.k[gi]] == track.seg[track.k[m]]]
        if len(gi) >= MIN_WINDOW_FIXES:
            out.append(Window(gi, int(track.k[gi[0]]), int(track.k[gi[-1]]) + 1))
        m = max(m + 1, int(np.searchsorted(tg, tg[m] + 0.5 * length_s, side="left")))
    return out


@dataclass
class Steps:
    """Between consecutive usable GPS fixes ``m`` and ``m + 1`` of one odometry stretch: the GPS displacement
    less the odometry's (rotated onto the GPS by the nearest window's rigid fit), per interval."""

    m: np.ndarray  # (K,) index of the first fix
    d: np.ndarray  # (K, 2) m
    lag: np.ndarray  # (K,) s
    var: np.ndarray  # (K,) the odometry's variance over the interval, m^2 per axis


def differences(track: Track, windows: list[Window], lag_fixes: int = 1) -> Steps:
    """GPS minus odometry displacement between usable fixes ``lag_fixes`` apart, consecutive among the
    fixes and in one stretch, rotated by the rigid fit (unweighted) of the window whose middle is nearest
    and that holds both."""
    empty = Steps(np.zeros(0, dtype=int), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    if not windows:
        return empty
    groups = [w.gi for w in windows]
    n = max(len(g) for g in groups)
    idx = np.array([np.concatenate([g, np.full(n - len(g), g[-1])]) for g in groups])
    real = (np.arange(n)[None, :] < np.array([len(g) for g in groups])[:, None]).astype(float)
    th, _ = _procrustes_batch(track.positions(idx), track.zg[idx], np.maximum(real, 1e-12))
    m = np.arange(len(track.tg) - lag_fixes)
    m2 = m + lag_fixes
    ok = track.inside[m] & track.inside[m2] & (track.seg[track.k[m]] == track.seg[track.k[m2]])
    m, m2 = m[ok], m2[ok]
    first = np.array([g[0] for g in groups])
    last = np.array([g[-1] for g in groups])
    centre = 0.5 * (track.tg[first] + track.tg[last])
    tm = 0.5 * (track.tg[m] + track.tg[m2])
    # the nearest window's middle, then its neighbours, until one holds both fixes
    order = np.argsort(centre)
    pos = np.clip(np.searchsorted(centre[order], tm), 0, len(order) - 1)
    pick = np.full(len(m), -1)
    for off in (0, -1, 1, -2, 2):
        cand = order[np.clip(pos + off, 0, len(order) - 1)]
        holds = (first[cand] <= m) & (last[cand] >= m2)
        better = holds & ((pick < 0) | (np.abs(centre[cand] - tm) < np.abs(centre[np.maximum(pick, 0)] - tm)))
        pick = np.where(better, cand, pick)
    keep = pick >= 0
    m, m2, pick = m[keep], m2[keep], pick[keep]
    if not len(m):
        return empty
    c, s = np.cos(th[pick]), np.sin(th[pick])
    dp = track.positions(m2) - track.positions(m)
    d = (track.zg[m2] - track.zg[m]) - np.column_stack([c * dp[:, 0] - s * dp[:, 1], s * dp[:, 0] + c * dp[:, 1]])
    var = track.fix_variance(m2, track.k[m])
    return Steps(m, d, track.tg[m2] - track.tg[m], var)


#: the median of a chi-square with 2 dof (the squared norm of a 2-D difference, per unit variance per axis)
_CHI2_2_MEDIAN = 2.0 * math.log(2.0)


def per_axis_variance(st: Steps, keep: np.ndarray) -> float:
    """Robust variance per axis of the differences ``keep`` beyond the odometry's own (median based)."""
    if keep.sum() < 3:
        return float("nan")
    return float(np.median(np.sum(st.d[keep] ** 2, axis=1)) / _CHI2_2_MEDIAN - np.median(st.var[keep]))


def gps_noise(lag1: Steps, lagl: Steps, clean1: np.ndarray, cleanl: np.ndarray, bias_m: float,
              tau_prior_s: float) -> GpsNoise:
    """The GPS noise about the odometry's shape (:class:`GpsNoise`) for a bias level ``bias_m``: the
    differences one fix apart and about ``WALK_LAG_S`` apart, robustly (medians over the intervals the step
    test did not flag, the odometry's own variance taken off), give the white part and the time constant
    (``tau_prior_s`` where the lags cannot tell it)."""
    v1 = per_axis_variance(lag1, clean1)
    if not math.isfinite(v1):
        return GpsNoise(GPS_SIGMA_BOUNDS_M[1], bias_m, tau_prior_s)
    lag_1 = float(np.median(lag1.lag[clean1]))
    vl = per_axis_variance(lagl, cleanl)
    tau = tau_prior_s
    if math.isfinite(vl):
        lag_l = float(np.median(lagl.lag[cleanl]))
        grow = vl - v1  # = 2 bias^2 (exp(-lag_1 / tau) - exp(-lag_l / tau))
        lo, hi = TAU_BOUNDS_S
        f = lambda tau_: 2 * bias_m**2 * (math.exp(-lag_1 / tau_) - math.exp(-lag_l / tau_)) - grow  # noqa: E731
        if grow <= f(hi) + grow:
            tau = hi
        elif grow >= f(lo) + grow:
            tau = lo
        else:  # the growth falls as tau rises: bisect
            for _ in range(40):
                mid = math.sqrt(lo * hi)
                lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
            tau = math.sqrt(lo * hi)
    noise = GpsNoise(0.0, bias_m, tau)
    white2 = max(0.5 * (v1 - noise.difference_variance(lag_1)), GPS_SIGMA_BOUNDS_M[0] ** 2)
    noise.white_m = float(np.clip(math.sqrt(white2), *GPS_SIGMA_BOUNDS_M))
    return noise
