"""The vehicle's motion along the world's drive path, and the camera's attitude on its mount.

:func:`drive_profile` simulates arclength s(t) at a fine time step: cruise speed with slow random
variation, slowing for curves and turns, full stops at some stop lines (a few seconds). Poses are
the drive path's points (local metres) and headings (rad, CCW from east) at s(t), plus a small
lateral weave. :func:`attitude` gives pitch (positive down), roll, head yaw and height per time
from Ornstein-Uhlenbeck processes that depend on the platform.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from fusion.sim.world import World

DT_S = 0.02


@dataclass
class Motion:
    """Fine-grained truth: ``t`` (s from the start), ``s`` (m), ``xy`` (N, 2) local metres of the
    camera's ground point, ``yaw`` (rad, camera heading), ``speed`` (m/s)."""

    t: np.ndarray
    s: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray

    def interp(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) local xy and (N,) yaw at times ``t`` (s from the start), linearly interpolated."""
        x = np.interp(t, self.t, self.xy[:, 0])
        y = np.interp(t, self.t, self.xy[:, 1])
        yaw_u = np.unwrap(self.yaw)
        yaw = np.interp(t, self.t, yaw_u)
        return np.stack([x, y], 1), (yaw + np.pi) % (2 * np.pi) - np.pi


def _ou(rng: np.random.Generator, n: int, dt: float, sigma: float, tau: float, x0: float | None = None) -> np.ndarray:
    """A stationary Ornstein-Uhlenbeck process (std ``sigma``, time constant ``tau`` s) on n steps."""
    a = np.exp(-dt / tau)
    q = sigma * np.sqrt(1 - a * a)
    w = rng.standard_normal(n) * q
    w[0] = rng.normal(0, sigma) if x0 is None else x0
    return lfilter([1.0], [1.0, -a], w)


def drive_profile(world: World, duration_s: float, cruise_mps: float, stop_prob: float,
                  rng: np.random.Generator) -> Motion:
    """Simulate the drive for ``duration_s`` seconds (or until the path ends)."""
    path = world.drive
    L = path.length
    # speed limit along s: cruise with slow variation, slower in curves and near turns
    s_grid = np.arange(0.0, L + 1.0, 1.0)
    h = np.unwrap(path.heading(s_grid, 2.0))
    curv = np.abs(np.gradient(h, s_grid))
    k_sm = np.ones(9) / 9
    curv = np.convolve(np.pad(curv, 4, mode="edge"), k_sm, mode="valid")
    a_lat = 1.2 if cruise_mps < 6 else 2.0
    v_curve = np.sqrt(a_lat / np.maximum(curv, 1e-4))
    var = 1.0 + 0.1 * _ou(rng, len(s_grid), 1.0, 1.0, 60.0)
    v_lim = np.minimum(cruise_mps * np.clip(var, 0.75, 1.25), v_curve)
    v_lim = np.maximum(v_lim, 1.0)
    stops = [s for s in world.stop_s if rng.random() < stop_prob]
    a_acc, a_brk = (0.8, 1.5) if cruise_mps < 6 else (1.5, 2.5)
    n_max = int(duration_s / DT_S) + 2
    t = np.zeros(n_max)
    s = np.zeros(n_max)
    v = np.zeros(n_max)
    s_cur = 25.0 + float(rng.uniform(0, 10))  # start on the straight lead-in
    v_cur = float(cruise_mps * rng.uniform(0.6, 1.0))
    hold = 0.0
    pending = sorted(x for x in stops if x > s_cur + 10)
    n = n_max
    for k in range(n_max):
        t[k] = k * DT_S
        s[k] = s_cur
        v[k] = v_cur
        if s_cur >= L - 1.0:
            n = k + 1
            break
        if hold > 0:
            hold -= DT_S
            if hold <= 0:
                pending.pop(0)
            continue
        lim = float(np.interp(s_cur, s_grid, v_lim))
        # braking envelope for the speed limit ahead and the next stop
        ahead = s_cur + np.arange(0.0, 40.0, 2.0)
        lim_ahead = np.interp(ahead, s_grid, v_lim)
        lim = min(lim, float(np.min(np.sqrt(lim_ahead ** 2 + 2 * a_brk * (ahead - s_cur)))))
        if pending:
            d = pending[0] - s_cur
            lim = min(lim, float(np.sqrt(max(2 * a_brk * 0.8 * max(d - 0.2, 0.0), 0.0))))
            if d < 0.5 and v_cur < 0.3:
                v_cur = 0.0
                hold = float(rng.uniform(2.0, 5.0))
                continue
        dv = np.clip(lim - v_cur, -a_brk * DT_S, a_acc * DT_S)
        v_cur = max(v_cur + dv, 0.0)
        s_cur += v_cur * DT_S
    t, s, v = t[:n], s[:n], v[:n]
    xy = path.at(s)
    yaw = path.heading(s, 1.0)
    # lateral weave (riders and drivers do not follow a line exactly)
    weave = 0.15 * _ou(rng, n, DT_S, 1.0, 3.0)
    nrm = np.stack([-np.sin(yaw), np.cos(yaw)], 1)
    xy = xy + nrm * weave[:, None]
    return Motion(t, s, xy, yaw, v)


@dataclass
class Attitude:
    """Per-time camera attitude on its mount: pitch (rad, positive down), roll (rad, positive when
    the image content appears rotated clockwise), head yaw offset (rad, added to the path heading),
    height (m)."""

    pitch: np.ndarray
    roll: np.ndarray
    yaw_off: np.ndarray
    height: np.ndarray


def attitude(platform: str, t: np.ndarray, motion: Motion, rng: np.random.Generator,
             car_pitch_deg: tuple[float, float] = (5.0, 7.0)) -> Attitude:
    """Attitude at the fine motion times ``t`` (uniform step DT_S); a car's steady pitch is drawn from
    ``car_pitch_deg``."""
    n = len(t)
    if platform == "helmet":
        base = float(rng.uniform(10.0, 12.5))
        pitch_deg = base + 1.8 * _ou(rng, n, DT_S, 1.0, 20.0) + 0.3 * np.sin(2 * np.pi * 1.7 * t + rng.uniform(0, 6))
        pitch_deg = 11.5 + 3.5 * np.tanh((pitch_deg - 11.5) / 3.5)  # soft limits: stays inside (8, 15) deg
        # head roll: fast jitter plus a share of the lean into curves (v^2 / (g R))
        yaw_rate = np.gradient(np.unwrap(motion.yaw), t)
        lean = np.rad2deg(np.arctan(motion.speed * yaw_rate / 9.81))
        roll_deg = 2.4 * _ou(rng, n, DT_S, 1.0, 1.2) + 0.8 * _ou(rng, n, DT_S, 1.0, 15.0) - 0.3 * lean
        yaw_off_deg = 1.5 * _ou(rng, n, DT_S, 1.0, 2.0)
        height = 2.0 + 0.03 * _ou(rng, n, DT_S, 1.0, 5.0)
    elif platform == "car":
        base = float(rng.uniform(*car_pitch_deg))
        acc = np.gradient(motion.speed, t)
        pitch_deg = base + 0.2 * _ou(rng, n, DT_S, 1.0, 30.0) + 0.15 * acc + 0.1 * _ou(rng, n, DT_S, 1.0, 0.3)
        roll_deg = 0.3 + 0.25 * _ou(rng, n, DT_S, 1.0, 10.0) + 0.1 * _ou(rng, n, DT_S, 1.0, 0.3)
        yaw_off_deg = 0.0 * t
        height = 1.65 + 0.01 * _ou(rng, n, DT_S, 1.0, 2.0)
    else:
        raise ValueError(f"unknown platform {platform!r}; expected 'helmet' or 'car'")
    return Attitude(np.deg2rad(pitch_deg), np.deg2rad(roll_deg), np.deg2rad(yaw_off_deg), height)
