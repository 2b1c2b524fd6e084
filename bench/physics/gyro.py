"""The gyro's output.

The paper's model (``bench.physics.model``) with the effects beyond it (``bench.physics.effects``).
"""

from __future__ import annotations

import numpy as np

from bench.physics import effects as fx
from bench.physics.model import GyroContext, GyroParams, ideal_mean_mv


def gyro_mean_mv(params: GyroParams, ctx: GyroContext) -> np.ndarray:
    """Noise-free rate output in mV: V = k(Ω,T)·Ω + V0 + Σ effects (eq. 1 with eq. 13)."""
    v = ideal_mean_mv(params, ctx)
    for name, p in params.effects.items():
        v = fx.EFFECTS[name].apply(v, ctx, p, params)
    return v


def gyro_noise_mv(params: GyroParams, rng: np.random.Generator, n: int, sample_period_s: float) -> np.ndarray:
    """White noise plus, if configured, correlated bias noise (bias_instability) on samples
    ``sample_period_s`` apart."""
    noise = rng.normal(0.0, params.noise_mv, n)
    extra = params.effects.get("bias_instability")
    if extra:
        noise = noise + fx.correlated_noise(rng, n, extra, sample_period_s)
    return noise
