"""A consumer GNSS receiver's error, on its own clock.

The error of fix k (metres, east/north) is ``bias_k + white_k + multipath_k``:

- ``bias``: a first-order Gauss-Markov process per axis (time constant ``tau_s``). Over a short
  sequence one realisation of a Gauss-Markov process can by chance sit near zero or far out, so the
  realisation is scaled to the RMS magnitude ``bias_rms_m`` drawn for this sequence (the "urban
  canyon level" of the recording); its time structure is untouched. The level rises with the
  world's building density along the drive (urban stretches are worse, open sky better).
- ``white``: independent Gaussian noise per fix and axis (small: receivers smooth their output).
- ``multipath``: bursts (Poisson, ``per_min`` per minute, more in urban stretches) of 3-10 s in which
  the error is driven to 5-9 m (and at least 2.5 m beyond the bias, roughly along it), ramping in and out.

``sigma_h`` (the receiver's own 68 % radius) follows a smoothed version of its bias and white noise
with a multiplicative error and a lag, and barely reacts to multipath (optimistic in bursts), so it is
correlated with the true error but not equal to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter


@dataclass
class GnssError:
    """Errors at the GPS times: ``bias``, ``white``, ``multipath`` (N, 2) metres (east, north);
    ``sigma_h`` (N,) the reported 68 % radius; ``burst`` (N,) bool, inside a multipath burst."""

    bias: np.ndarray
    white: np.ndarray
    multipath: np.ndarray
    sigma_h: np.ndarray
    burst: np.ndarray

    @property
    def total(self) -> np.ndarray:
        return self.bias + self.white + self.multipath


def gauss_markov(rng: np.random.Generator, n: int, dt_s: float, sigma: float, tau_s: float) -> np.ndarray:
    """(n,) stationary first-order Gauss-Markov samples, std ``sigma``, time constant ``tau_s``."""
    a = np.exp(-dt_s / tau_s)
    w = rng.standard_normal(n) * sigma * np.sqrt(1 - a * a)
    w[0] = rng.normal(0, sigma)
    return lfilter([1.0], [1.0, -a], w)


def simulate_gnss_error(t_s: np.ndarray, urban: np.ndarray, rng: np.random.Generator, *, bias_rms_m: float,
                        tau_s: float, white_m: float, per_min: float, burst_m: tuple[float, float]) -> GnssError:
    """Errors at times ``t_s`` (N,) seconds (uniform 1/rate steps); ``urban`` (N,) in [0, 1] is the
    building density at each fix."""
    n = len(t_s)
    dt = float(np.median(np.diff(t_s))) if n > 1 else 1.0
    b = np.stack([gauss_markov(rng, n, dt, 1.0, tau_s), gauss_markov(rng, n, dt, 1.0, tau_s)], 1)
    level = 0.75 + 0.5 * np.clip(urban, 0, 1)  # open sky x0.75 .. urban canyon x1.25
    level = lfilter([1 - np.exp(-dt / 20.0)], [1, -np.exp(-dt / 20.0)], level, zi=[level[0] * np.exp(-dt / 20.0)])[0]
    b *= level[:, None]
    rms = float(np.sqrt((b ** 2).sum(1).mean())) if n else 1.0
    b *= bias_rms_m / max(rms, 1e-9)
    white = rng.normal(0, white_m, (n, 2))
    mp = np.zeros((n, 2))
    burst = np.zeros(n, bool)
    duration = float(t_s[-1] - t_s[0]) if n > 1 else 0.0
    rate = per_min / 60.0 * (0.5 + np.clip(urban, 0, 1).mean())
    n_b = rng.poisson(rate * duration)
    if duration > 30 and per_min > 0:
        n_b = max(n_b, 1)  # every sequence of more than half a minute shows at least one burst
    for _ in range(n_b):
        tc = float(rng.uniform(t_s[0] + 3, max(t_s[-1] - 3, t_s[0] + 3.01)))
        dur = float(rng.uniform(3.0, 10.0))
        mag = float(rng.uniform(*burst_m))
        # a smooth bump: flat top over the middle, cosine ramps at both ends
        x = np.abs(t_s - tc) / (dur / 2)
        env = np.where(x < 1, np.where(x < 0.6, 1.0, 0.5 * (1 + np.cos(np.pi * (x - 0.6) / 0.4))), 0.0)
        # the burst drives the error to `mag` metres (5-9 m, and at least 2.5 m beyond the bias), roughly
        # along the bias (reflected signals lengthen the ranges to the same satellites: the error
        # grows rather than turns)
        kc = int(np.argmin(np.abs(t_s - tc)))
        b_c = b[kc] + mp[kc]
        target = max(mag, float(np.hypot(*b_c)) + 2.5)
        ang = float(np.arctan2(b_c[1], b_c[0]) + rng.uniform(-0.6, 0.6))
        mp += env[:, None] * (target * np.array([np.cos(ang), np.sin(ang)]) - b_c)[None, :]
        burst |= env > 0.5
    # the receiver's own figure: smoothed, lagging, multiplicatively wrong, nearly blind to multipath
    e_seen = np.hypot(*(b + white).T) + 0.2 * np.hypot(*mp.T)
    a = np.exp(-dt / 8.0)
    seen = lfilter([1 - a], [1, -a], e_seen, zi=[e_seen[0] * a])[0] if n else e_seen
    sig = (0.8 * seen + 1.0) * np.exp(rng.normal(0, 0.08, n) + 0.15 * gauss_markov(rng, n, dt, 1.0, 30.0))
    sig = np.round(np.clip(sig, 1.0, 50.0), 1)
    return GnssError(b, white, mp, sig, burst)
