"""Physical effects beyond the paper's model (eq. 1 with eq. 13, constant V0, white noise).

This is the diagnosis vocabulary. Each effect has a fixed name, a one-sentence physical
explanation and parameters with units, and says everything the diagnosis needs to know about it:
- ``variable``: the variable of the locator (bench/diagnosis/locate.py) where its residual shows;
- ``forms``: the shapes it can take (a warm-up of one, two or three exponentials; drift linear
  or settling; ...). Each form names its linear amplitudes (fitted by least squares, every
  subset tried when ``subsets``), its shape parameters, and how to search them (``grid``, then
  refined; ``extends`` starts from the best of a simpler form);
- ``columns``: the partial derivatives of the output with respect to the linear amplitudes at
  given shape parameters, evaluated on the recording's 10-s blocks (``BlockContext``). A column
  whose name starts with ``_`` enters with a fixed amplitude of 1 (saturation: the compression
  follows from the rail alone);
- ``report``: how fitted amplitudes become the physical parameters (the periodic term's
  sine/cosine pair becomes an amplitude and a phase).
Adding an effect is one ``Effect`` in the module of its kind, listed in ``EFFECTS``; the selection code
has no per-effect branches.

``apply`` is the same physics for the simulator (``gyro.effects`` of a sim config, and the
model that ``bench diagnose --save-model`` writes). The simulator's "real gyro" is the richer
plant; these forms are approximations of it.

The package holds the types (``base``) and the effects by kind: ``thermal`` (temperature and its
history), ``saturation`` (the output stage), ``rate`` (the rate and the table's angle) and
``campaign`` (drift, steps and correlated noise over campaign time). This module is the library.
"""

from __future__ import annotations

from bench.physics.effects.base import Effect, Form
from bench.physics.effects.campaign import BIAS_INSTABILITY, STEP_CHANGE, TIME_DRIFT, correlated_noise
from bench.physics.effects.rate import RATE_HIGH_ORDER, SF_ASYMMETRY, TABLE_PERIODIC
from bench.physics.effects.saturation import SATURATION
from bench.physics.effects.thermal import (
    BIAS_TEMPERATURE,
    LAG_TAU_GRID,
    TEMPERATURE_HIGH_ORDER,
    TEMPERATURE_RATE_BIAS,
    THERMAL_HYSTERESIS,
    THERMAL_LAG,
    WARMUP_TRANSIENT,
)

__all__ = ["EFFECTS", "LAG_TAU_GRID", "Effect", "Form", "correlated_noise"]

EFFECTS: dict[str, Effect] = {
    e.name: e
    for e in [
        BIAS_TEMPERATURE,
        WARMUP_TRANSIENT,
        THERMAL_LAG,
        TEMPERATURE_RATE_BIAS,
        SF_ASYMMETRY,
        SATURATION,
        BIAS_INSTABILITY,
        TIME_DRIFT,
        THERMAL_HYSTERESIS,
        RATE_HIGH_ORDER,
        TEMPERATURE_HIGH_ORDER,
        TABLE_PERIODIC,
        STEP_CHANGE,
    ]
}
