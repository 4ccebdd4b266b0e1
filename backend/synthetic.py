"""Synthetic measurements from a truth trajectory, for the back end's tests and benchmarks.

A smooth planar drive (or a stationary vehicle, or a U-turn) is sampled densely; frames are taken at
``rate_hz``; GPS at 1 Hz on its own clock (offset from the frames) with a 2-D first-order Gauss-Markov
bias, white noise and multipath bursts; visual fixes on a fraction of frames with honest 2x2 covariances,
some replaced by wrong ones; odometry between consecutive frames with honest 3x3 covariances. Positions
are in a UTM-like working CRS (large eastings/northings on purpose), times on a Unix-like epoch.
Everything random comes from the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from fusion.core.types import AbsoluteFix, GpsFix, OdometryDelta, wrap_angle


@dataclass(frozen=True)
class SynthParams:
    """Knobs of :func:`make_sequence` (units in the names)."""

    n_frames: int = 150
    rate_hz: float = 1.6
    kind: str = "drive"  # drive | stationary | uturn
    speed_mps: float = 8.0
    turn_rate_sigma_rad_s: float = 0.08
    t0_s: float = 1.7e9
    origin_xy_m: tuple[float, float] = (690_000.0, 5_336_000.0)
    # GPS
    gps_rate_hz: float = 1.0
    gps_bias_sigma_m: float = 3.0
    gps_bias_tau_s: float = 60.0
    gps_white_sigma_m: float = 1.2
    gps_burst_prob: float = 0.01  # per fix, probability that a multipath burst starts
    gps_burst_len: tuple[int, int] = (3, 8)  # fixes
    gps_burst_m: tuple[float, float] = (8.0, 25.0)
    gps_gap_s: tuple[float, float] | None = None  # (start after t0, length): no GPS in it
    with_gps: bool = True
    # visual fixes
    fix_fraction: float = 0.6
    fix_sigma_m: tuple[float, float] = (0.15, 0.28)  # per-axis sigma range (anisotropic, random axes)
    wrong_fraction: float = 0.03  # share of the fixes replaced by wrong ones
    # fix errors correlated in time, corr * exp(-lag / tau) at every lag (in whitened units: a share corr
    # of the variance from a Gauss-Markov process of time constant tau, the rest white), as measured on
    # the pipeline's fixes (fusion.core.config BackendConfig)
    fix_error_corr: float = 0.5
    fix_error_corr_tau_s: float = 2.5
    wrong_m: tuple[float, float] = (5.0, 30.0)
    # odometry
    odo_frac: float = 0.015  # sigma per metre travelled, forward and lateral
    odo_floor_m: float = 0.01
    odo_yaw_sigma_rad: float = 0.003
    odo_missing_fraction: float = 0.0
    with_odometry: bool = True


@dataclass
class SyntheticSequence:
    """Measurements and truth. ``truth_xy`` (N, 2) m in the working CRS, ``truth_yaw`` (N,) rad."""

    params: SynthParams
    frame_ids: np.ndarray
    frame_t: np.ndarray
    truth_xy: np.ndarray
    truth_yaw: np.ndarray
    gps: list[GpsFix]
    fixes: list[AbsoluteFix]
    odometry: list[OdometryDelta]
    wrong_fix_frames: set[int] = field(default_factory=set)
    gps_truth_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def errors_m(self, xy: np.ndarray) -> np.ndarray:
        """Horizontal error (m) per frame of estimated positions ``xy`` (N, 2)."""
        return np.linalg.norm(np.asarray(xy) - self.truth_xy, axis=1)

    def gps_error_m(self) -> np.ndarray:
        """Horizontal error (m) of each GPS fix against the truth at its time."""
        if not self.gps:
            return np.zeros(0)
        z = np.array([[g.x, g.y] for g in self.gps])
        return np.linalg.norm(z - self.gps_truth_xy, axis=1)


def _dense_truth(
    p: SynthParams, rng: np.random.Generator, t_rel: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate a unicycle on the dense grid t_rel (s): returns xy (M, 2) local m and yaw (M,) rad."""
    dt = np.diff(t_rel, prepend=t_rel[0])
    n = t_rel.size
    yaw0 = rng.uniform(-np.pi, np.pi)
    if p.kind == "stationary":
        v = np.zeros(n)
        w = np.zeros(n)
    elif p.kind == "uturn":
        v = np.full(n, p.speed_mps * 0.6)
        w = np.zeros(n)
        t_mid = 0.5 * t_rel[-1]
        turn_s = 8.0
        w[(t_rel >= t_mid) & (t_rel < t_mid + turn_s)] = np.pi / turn_s
        v[(t_rel >= t_mid) & (t_rel < t_mid + turn_s)] = 2.5
    elif p.kind == "drive":
        # Ornstein-Uhlenbeck turn rate and speed, smooth at the dense rate
        w = np.zeros(n)
        v = np.zeros(n)
        wk, vk = 0.0, p.speed_mps
        for i in range(n):
            a = np.exp(-dt[i] / 8.0)
            wk = a * wk + np.sqrt(1 - a * a) * p.turn_rate_sigma_rad_s * rng.standard_normal()
            vk = (
                p.speed_mps
                + a * (vk - p.speed_mps)
                + np.sqrt(1 - a * a) * 0.25 * p.speed_mps * rng.standard_normal()
            )
            w[i] = wk
            v[i] = max(vk, 0.3 * p.speed_mps)
    else:
        raise ValueError(f"unknown trajectory kind {p.kind!r}; supported: drive, stationary, uturn")
    yaw = yaw0 + np.cumsum(w * dt)
    xy = np.cumsum(np.column_stack([v * np.cos(yaw) * dt, v * np.sin(yaw) * dt]), axis=0)
    return xy, yaw


def _interp_pose(
    t_rel: np.ndarray, xy: np.ndarray, yaw: np.ndarray, tq: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    x = np.interp(tq, t_rel, xy[:, 0])
    y = np.interp(tq, t_rel, xy[:, 1])
    th = np.interp(tq, t_rel, np.unwrap(yaw))
    return np.column_stack([x, y]), th


def _random_cov2(rng: np.random.Generator, lo: float, hi: float) -> np.ndarray:
    s = rng.uniform(lo, hi, size=2)
    a = rng.uniform(0, np.pi)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    return R @ np.diag(s**2) @ R.T


def make_sequence(
    rng: np.random.Generator, params: SynthParams | None = None, **overrides: object
) -> SyntheticSequence:
    """A synthetic sequence: truth, GPS, visual fixes and odometry (see the module docstring).

    ``overrides`` replace fields of ``params`` (``make_sequence(rng, n_frames=60, kind="uturn")``)."""
    p = replace(params or SynthParams(), **overrides)  # type: ignore[arg-type]
    if p.n_frames < 1:
        raise ValueError("n_frames must be >= 1")
    duration = (p.n_frames - 1) / p.rate_hz
    t_dense = np.arange(-3.0, duration + 3.0 + 1e-9, 0.05)
    xy_d, yaw_d = _dense_truth(p, rng, t_dense)
    origin = np.asarray(p.origin_xy_m)
    # frames: regular times with a little jitter
    t_rel = np.arange(p.n_frames) / p.rate_hz + rng.uniform(-0.01, 0.01, p.n_frames) / p.rate_hz
    t_rel = np.maximum.accumulate(t_rel + np.arange(p.n_frames) * 1e-6)
    frame_ids = np.arange(p.n_frames, dtype=np.int64) * 2 + 100  # ids with gaps on purpose
    txy, tyaw = _interp_pose(t_dense, xy_d, yaw_d, t_rel)
    truth_xy = txy + origin
    truth_yaw = np.asarray(wrap_angle(tyaw))

    gps, gps_truth = _synthetic_gps(p, rng, t_dense, xy_d, yaw_d, duration, origin)
    fixes, wrong = _synthetic_fixes(p, rng, t_rel, frame_ids, truth_xy)
    odo = _synthetic_odometry(p, rng, frame_ids, truth_xy, truth_yaw)

    return SyntheticSequence(
        params=p,
        frame_ids=frame_ids,
        frame_t=p.t0_s + t_rel,
        truth_xy=truth_xy,
        truth_yaw=truth_yaw,
        gps=gps,
        fixes=fixes,
        odometry=odo,
        wrong_fix_frames=wrong,
        gps_truth_xy=np.array(gps_truth).reshape(-1, 2),
    )


def _synthetic_gps(p: SynthParams, rng: np.random.Generator, t_dense: np.ndarray, xy_d: np.ndarray,
                   yaw_d: np.ndarray, duration: float, origin: np.ndarray) -> tuple[list[GpsFix], list[np.ndarray]]:
    """GPS: own clock, Gauss-Markov bias, white noise, multipath bursts, optional gap; and the true
    positions at the fixes."""
    gps: list[GpsFix] = []
    gps_truth = []
    if p.with_gps:
        g_t = np.arange(-0.5 + rng.uniform(0, 1.0 / p.gps_rate_hz), duration + 0.5, 1.0 / p.gps_rate_hz)
        gxy, _ = _interp_pose(t_dense, xy_d, yaw_d, g_t)
        b = rng.standard_normal(2) * p.gps_bias_sigma_m
        burst_left, burst_off = 0, np.zeros(2)
        sigma_total = float(np.hypot(p.gps_bias_sigma_m, p.gps_white_sigma_m))
        for i, tg in enumerate(g_t):
            if i > 0:
                phi = np.exp(-(tg - g_t[i - 1]) / p.gps_bias_tau_s)
                b = phi * b + np.sqrt(1 - phi * phi) * p.gps_bias_sigma_m * rng.standard_normal(2)
            if burst_left == 0 and rng.random() < p.gps_burst_prob:
                burst_left = int(rng.integers(p.gps_burst_len[0], p.gps_burst_len[1] + 1))
                a = rng.uniform(-np.pi, np.pi)
                burst_off = rng.uniform(*p.gps_burst_m) * np.array([np.cos(a), np.sin(a)])
            off = burst_off if burst_left > 0 else np.zeros(2)
            burst_left = max(burst_left - 1, 0)
            if p.gps_gap_s is not None and p.gps_gap_s[0] <= tg < p.gps_gap_s[0] + p.gps_gap_s[1]:
                continue
            z = gxy[i] + origin + b + off + rng.standard_normal(2) * p.gps_white_sigma_m
            gps.append(GpsFix(t=float(p.t0_s + tg), x=float(z[0]), y=float(z[1]), sigma_m=sigma_total))
            gps_truth.append(gxy[i] + origin)

    return gps, gps_truth


def _synthetic_fixes(p: SynthParams, rng: np.random.Generator, t_rel: np.ndarray, frame_ids: np.ndarray,
                     truth_xy: np.ndarray) -> tuple[list[AbsoluteFix], set[int]]:
    """Visual fixes on a share of the frames, their errors correlated in time, a share of them wrong
    (the wrong ones' frames)."""
    fixes: list[AbsoluteFix] = []
    wrong: set[int] = set()
    g = rng.standard_normal(2)  # the correlated part, whitened, at every frame
    for i in range(p.n_frames):
        if i > 0:
            a = np.exp(-(t_rel[i] - t_rel[i - 1]) / p.fix_error_corr_tau_s)
            g = a * g + np.sqrt(1.0 - a * a) * rng.standard_normal(2)
        if rng.random() >= p.fix_fraction:
            continue
        cov = _random_cov2(rng, *p.fix_sigma_m)
        z = np.sqrt(p.fix_error_corr) * g + np.sqrt(1.0 - p.fix_error_corr) * rng.standard_normal(2)
        e = np.linalg.cholesky(cov) @ z
        if rng.random() < p.wrong_fraction:
            a = rng.uniform(-np.pi, np.pi)
            e = rng.uniform(*p.wrong_m) * np.array([np.cos(a), np.sin(a)])
            wrong.add(int(frame_ids[i]))
        z = truth_xy[i] + e
        fixes.append(
            AbsoluteFix(
                frame=int(frame_ids[i]), t=float(p.t0_s + t_rel[i]), x=float(z[0]), y=float(z[1]), cov=cov
            )
        )
    return fixes, wrong


def _synthetic_odometry(p: SynthParams, rng: np.random.Generator, frame_ids: np.ndarray, truth_xy: np.ndarray,
                       truth_yaw: np.ndarray) -> list[OdometryDelta]:
    """Odometry between consecutive frames, in the body frame of the first."""
    odo: list[OdometryDelta] = []
    if p.with_odometry:
        for i in range(p.n_frames - 1):
            if rng.random() < p.odo_missing_fraction:
                continue
            d = truth_xy[i + 1] - truth_xy[i]
            c, s = np.cos(truth_yaw[i]), np.sin(truth_yaw[i])
            dx, dy = c * d[0] + s * d[1], -s * d[0] + c * d[1]
            dyaw = float(wrap_angle(truth_yaw[i + 1] - truth_yaw[i]))
            dist = float(np.hypot(dx, dy))
            sxy = max(p.odo_frac * dist, p.odo_floor_m)
            syaw = p.odo_yaw_sigma_rad + 0.02 * abs(dyaw)
            cov = np.diag([sxy**2, sxy**2, syaw**2])
            n = rng.standard_normal(3) * np.array([sxy, sxy, syaw])
            odo.append(
                OdometryDelta(
                    frame_i=int(frame_ids[i]),
                    frame_j=int(frame_ids[i + 1]),
                    dx=dx + n[0],
                    dy=dy + n[1],
                    dyaw=dyaw + n[2],
                    cov=cov,
                    source="sim",
                )
            )
    return odo


def replace_fixes_with_wrong(
    seq: SyntheticSequence,
    rng: np.random.Generator,
    fraction: float,
    wrong_m: tuple[float, float] = (5.0, 30.0),
) -> SyntheticSequence:
    """A copy of ``seq`` where ``fraction`` of the visual fixes are moved 5-30 m in a random direction
    (their covariance kept: the front end believes them)."""
    fixes = list(seq.fixes)
    n_wrong = int(round(fraction * len(fixes)))
    idx = rng.choice(len(fixes), size=n_wrong, replace=False) if n_wrong else np.zeros(0, dtype=int)
    wrong = set(seq.wrong_fix_frames)
    for i in idx:
        f = fixes[int(i)]
        a = rng.uniform(-np.pi, np.pi)
        e = rng.uniform(*wrong_m) * np.array([np.cos(a), np.sin(a)])
        fixes[int(i)] = AbsoluteFix(
            frame=f.frame, t=f.t, x=f.x + e[0], y=f.y + e[1], cov=f.cov, quality=f.quality
        )
        wrong.add(f.frame)
    return replace(seq, fixes=fixes, wrong_fix_frames=wrong)
