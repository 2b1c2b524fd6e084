"""Kalman preprocessing as in the paper (§4.1): a steady-state scalar filter, vectorised.

State: the rate signal as a random walk (process variance q per sample); measurement noise r.
The steady-state gain solves the scalar Riccati equation; the filter is then a first-order IIR
run by scipy.signal.lfilter over the whole dwell at once.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter


def steady_state_gain(q: float, r: float) -> float:
    p = (-q + np.sqrt(q * q + 4 * q * r)) / 2.0  # prior variance at steady state minus q
    return float((p + q) / (p + q + r))


def kalman_filter(z: np.ndarray, q_over_r: float = 1e-3) -> np.ndarray:
    """Filtered signal; ``q_over_r`` sets how fast the estimate may follow real changes."""
    z = np.asarray(z, dtype=float)
    if len(z) == 0:
        return z
    k = steady_state_gain(q_over_r, 1.0)
    y, _ = lfilter([k], [1.0, -(1.0 - k)], z, zi=np.array([(1.0 - k) * z[0]]))
    return y
