"""The plant's coloured noise processes, carried across sample blocks: Gauss–Markov banks (the flicker
as a log-spaced sum) and a bias random walk."""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

# ---------------------------------------------------------------------------------------------
# Noise processes carried across sample blocks
# ---------------------------------------------------------------------------------------------


class GaussMarkovBank:
    """Independent first-order Gauss–Markov processes (std ``q``, times ``taus``) summed."""

    def __init__(self, taus: np.ndarray, q: np.ndarray, rng: np.random.Generator):
        self.taus, self.q, self.rng = taus, q, rng
        self.x = rng.normal(0.0, 1.0, len(taus)) * q  # start stationary
        self.t: float | None = None

    def sample(self, times: np.ndarray) -> np.ndarray:
        """The sum at ``times`` (sorted, after the last call's; evenly spaced within a call).

        The driving noise is drawn sample-major, one row of all processes per sample, so the result
        depends only on the sample times, not on how they are split into calls.
        """
        n = len(times)
        w = self.rng.normal(0.0, 1.0, (n, len(self.taus)))
        gap = 0.0 if self.t is None else max(float(times[0]) - self.t, 0.0)
        dt = (float(times[-1]) - float(times[0])) / (n - 1) if n > 1 else 0.0
        out = np.zeros(n)
        for i, (tau, q) in enumerate(zip(self.taus, self.q, strict=True)):
            ag = math.exp(-gap / tau)
            x0 = ag * self.x[i] + math.sqrt(max(1 - ag * ag, 0.0)) * q * w[0, i]
            y = np.empty(n)
            y[0] = x0
            if n > 1:
                a = math.exp(-dt / tau)
                y[1:], _ = lfilter([1.0], [1.0, -a], q * math.sqrt(1 - a * a) * w[1:, i], zi=[a * x0])
            self.x[i] = y[-1]
            out += y
        self.t = float(times[-1])
        return out


class RandomWalk:
    """Bias random walk: increments N(0, K²·Δt)."""

    def __init__(self, k_mv_per_sqrt_s: float, rng: np.random.Generator):
        self.k, self.rng, self.x, self.t = k_mv_per_sqrt_s, rng, 0.0, None

    def sample(self, times: np.ndarray) -> np.ndarray:
        prev = np.concatenate([[times[0] if self.t is None else self.t], times[:-1]])
        steps = self.rng.normal(0.0, 1.0, len(times)) * self.k * np.sqrt(np.maximum(times - prev, 0.0))
        y = self.x + np.cumsum(steps)
        self.x, self.t = float(y[-1]), float(times[-1])
        return y


def flicker_bank(p: dict[str, float], rng: np.random.Generator) -> GaussMarkovBank:
    """Two Gauss–Markov processes per decade between τ_min and τ_max, for a 1/f PSD between the corners.

    With log spacing ratio r and per-process variance q², the sum's one-sided PSD is q²/(ln r · f),
    i.e. h₋₁ = q²/ln r, and the Allan floor is √(2 ln 2 · h₋₁).
    """
    decades = math.log10(p["tau_max_s"] / p["tau_min_s"])
    n = max(round(2 * decades) + 1, 2)
    taus = np.geomspace(p["tau_min_s"], p["tau_max_s"], n)
    ln_r = math.log(taus[1] / taus[0])
    q = p["sigma_mv"] * math.sqrt(ln_r / (2 * math.log(2)))
    return GaussMarkovBank(taus, np.full(n, q), rng)
