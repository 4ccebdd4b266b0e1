"""The geometry and statistics behind the integrity screen (backend.screen): odometry dead-reckoned per
connected stretch, fitted rigidly onto GPS fixes with a Gauss-Markov GPS error model, and the GPS noise that
the odometry cannot explain, measured from the run itself."""

from __future__ import annotations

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


def procrustes_2d(p: np.ndarray, q: np.ndarray, w: np.ndarray) -> tuple[float, np.ndarray]:
    """Rotation angle (rad) and translation minimising sum w |R p + t - q|^2 (2-D, no scale)."""
    wn = w / w.sum()
    pc, qc = wn @ p, wn @ q
    a, b = p - pc, q - qc
    h00 = np.sum(wn * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    h01 = np.sum(wn * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    th = math.atan2(h01, h00)
    c, s = math.cos(th), math.sin(th)
    return th, qc - np.array([[c, -s], [s, c]]) @ pc


def apply_rigid(th: float, tr: np.ndarray, p: np.ndarray) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([c * p[:, 0] - s * p[:, 1] + tr[0], s * p[:, 0] + c * p[:, 1] + tr[1]])


def dead_reckon(chain: list[OdometryDelta | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses by chaining the odometry per connected stretch (a missing pair starts a new one at the
    origin): xy (N, 2), yaw (N,) and the stretch id per frame (N,)."""
    n = len(chain)
    xy = np.zeros((n, 2))
    yaw = np.zeros(n)
    seg = np.zeros(n, dtype=int)
    for i in range(1, n):
        d = chain[i]
        if d is None:
            seg[i] = seg[i - 1] + 1
            continue
        seg[i] = seg[i - 1]
        c, s = math.cos(yaw[i - 1]), math.sin(yaw[i - 1])
        xy[i] = xy[i - 1] + (c * d.dx - s * d.dy, s * d.dx + c * d.dy)
        yaw[i] = yaw[i - 1] + d.dyaw
    return xy, yaw, seg


def relative_variance(chain: list[OdometryDelta | None], xy: np.ndarray, yaw: np.ndarray, a: int, b: int,
                      c: int) -> np.ndarray:
    """Per frame a..b of one stretch: the position variance (m^2, the mean of the two axes) of its
    dead-reckoned pose relative to frame c's, from the pairs' covariances (first order, propagated
    outward from c in the dead-reckoning frame)."""
    out = np.zeros(b - a + 1)
    for direction in (1, -1):
        P = np.zeros((3, 3))
        k = c
        while a <= k + direction <= b:
            j = k + direction
            pair = j if direction == 1 else k  # chain[m] is the pair m-1 -> m
            d = chain[pair]
            assert d is not None
            y0 = yaw[pair - 1]
            dw = xy[pair] - xy[pair - 1]  # the pair's displacement in the dead-reckoning frame
            R = np.array([[math.cos(y0), -math.sin(y0), 0.0], [math.sin(y0), math.cos(y0), 0.0], [0.0, 0.0, 1.0]])
            sgn = 1.0 if direction == 1 else -1.0
            J = np.array([[1.0, 0.0, -sgn * dw[1]], [0.0, 1.0, sgn * dw[0]], [0.0, 0.0, 1.0]])
            P = J @ P @ J.T + R @ np.asarray(d.cov) @ R.T
            out[j - a] = 0.5 * (P[0, 0] + P[1, 1])
            k = j
    return out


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
    """The odometry's dead reckoning and the GPS fixes it is tested against."""

    def __init__(self, t: np.ndarray, chain: list[OdometryDelta | None], tg: np.ndarray, zg: np.ndarray,
                 usable: np.ndarray) -> None:
        self.t, self.chain, self.tg, self.zg = t, chain, tg, zg
        self.xy, self.yaw, self.seg = dead_reckon(chain)
        k = np.searchsorted(t, tg, side="right") - 1  # the frame at or before each fix
        inside = (k >= 0) & (k < len(t) - 1) & usable
        kk = np.clip(k, 0, len(t) - 2)
        inside &= self.seg[kk] == self.seg[kk + 1]  # between two frames of one stretch
        self.k = kk
        self.inside = inside
        self.alpha = np.clip((tg - t[kk]) / np.maximum(t[kk + 1] - t[kk], 1e-9), 0.0, 1.0)

    def positions(self, gi: np.ndarray) -> np.ndarray:
        """Dead-reckoned positions at the times of GPS fixes ``gi`` (linear between frames)."""
        k, a = self.k[gi], self.alpha[gi]
        return (1 - a)[:, None] * self.xy[k] + a[:, None] * self.xy[k + 1]

    def variances(self, gi: np.ndarray) -> np.ndarray:
        """The odometry's position variance (m^2 per axis) at fixes ``gi`` relative to their middle one."""
        a, b = int(self.k[gi[0]]), int(self.k[gi[-1]]) + 1
        v = relative_variance(self.chain, self.xy, self.yaw, a, b, (a + b) // 2)
        k, al = self.k[gi] - a, self.alpha[gi]
        return (1 - al) * v[k] + al * v[np.minimum(k + 1, b - a)]

    def stat(self, gi: np.ndarray, noise: GpsNoise) -> tuple[float, float, np.ndarray]:
        """The generalised least-squares rigid fit of the dead reckoning onto GPS fixes ``gi`` (errors:
        ``noise`` plus the odometry's own variance): its chi-square (2n - 3 dof), the score test of a scale
        (chi-square, 1 dof: a stretched or shrunk dead reckoning, which the rigid fit cannot absorb and a
        long window shows best) and the residuals (n, 2)."""
        p, q = self.positions(gi), self.zg[gi]
        S = noise.covariance(self.tg[gi]) + np.diag(self.variances(gi))
        Si = np.linalg.inv(S)
        p = p - p.mean(axis=0)
        th, tr = procrustes_2d(p, q, np.maximum(np.diag(Si), 1e-12))
        for it in range(4):  # Gauss-Newton on (theta, tx, ty) with the full covariance; the last pass scores
            pr = apply_rigid(th, np.zeros(2), p)
            r = q - pr - tr
            A = np.zeros((3, 3))
            g = np.zeros(3)
            a_s = np.zeros(3)
            i_ss = g_s = 0.0
            for ax in (0, 1):
                J = np.zeros((len(p), 3))
                J[:, 0] = -pr[:, 1] if ax == 0 else pr[:, 0]
                J[:, 1 + ax] = 1.0
                SJ = Si @ J
                A += J.T @ SJ
                g += SJ.T @ r[:, ax]
                js = pr[:, ax]  # d(s R p)/ds at s = 1
                a_s += SJ.T @ js
                i_ss += float(js @ Si @ js)
                g_s += float(js @ Si @ r[:, ax])
            if it == 3:
                break
            d = np.linalg.solve(A + 1e-12 * np.eye(3), g)
            th, tr = th + float(d[0]), tr + d[1:]
        chi = float(r[:, 0] @ Si @ r[:, 0] + r[:, 1] @ Si @ r[:, 1])
        info = i_ss - float(a_s @ np.linalg.solve(A + 1e-12 * np.eye(3), a_s))
        return chi, (g_s * g_s / info if info > 1e-12 else 0.0), r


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


def rotation(track: Track, gi: np.ndarray) -> float:
    th, _ = procrustes_2d(track.positions(gi), track.zg[gi], np.ones(len(gi)))
    return th


def differences(track: Track, windows: list[Window], lag_fixes: int = 1) -> Steps:
    """GPS minus odometry displacement between fixes ``lag_fixes`` apart in each window (the window whose
    middle is nearest decides the rotation)."""
    best: dict[int, tuple[float, np.ndarray, float, float]] = {}
    for w in windows:
        if len(w.gi) <= lag_fixes:
            continue
        th = rotation(track, w.gi)
        c, s = math.cos(th), math.sin(th)
        R = np.array([[c, -s], [s, c]])
        p = track.positions(w.gi)
        tmid = 0.5 * (track.tg[w.gi[0]] + track.tg[w.gi[-1]])
        for q in range(len(w.gi) - lag_fixes):
            m, m2 = int(w.gi[q]), int(w.gi[q + lag_fixes])
            if m2 - m != lag_fixes:
                continue  # a rejected fix in between
            dist = abs(0.5 * (track.tg[m] + track.tg[m2]) - tmid)
            if m in best and best[m][0] <= dist:
                continue
            d = (track.zg[m2] - track.zg[m]) - R @ (p[q + lag_fixes] - p[q])
            a, b = int(track.k[m]), int(track.k[m2]) + 1
            v = relative_variance(track.chain, track.xy, track.yaw, a, b, a)
            al = track.alpha[m2]
            var = float((1 - al) * v[b - 1 - a] + al * v[b - a])
            best[m] = (dist, d, float(track.tg[m2] - track.tg[m]), var)
    ms = np.array(sorted(best), dtype=int)
    if not len(ms):
        return Steps(ms, np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    return Steps(ms, np.array([best[m][1] for m in ms]), np.array([best[m][2] for m in ms]),
                  np.array([best[m][3] for m in ms]))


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
