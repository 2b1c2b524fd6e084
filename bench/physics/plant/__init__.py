"""The high-fidelity DUT plant: the "real gyro" that dry runs and the diagnosis proofs use.

`bench/physics/effects/` is the diagnosis' vocabulary: small parametric forms that can be fitted. This
package is deliberately *not* built from those forms. Each part (``parts``) is its own physical law
(Arrhenius leakage, a mode-split scale factor, a capacitive gap, play-operator hysteresis, a
three-node thermal network, log-spaced Gauss–Markov flicker…), so a diagnosis that is right here
is right on physics it did not generate. Each part is switched on alone under ``gyro.plant`` in a
sim config (docs/effects.md, "The high-fidelity plant"); with no ``gyro.plant`` the simulator is
the paper's model exactly as before.

The plant is stepped by the chamber's thermal grid (``ThermalPlant`` listeners), so its thermal
state never depends on how often the DAQ is polled; the output is evaluated, vectorised, at the
sample times the DAQ asks for.

The package: ``parts`` (the catalogue of physical mechanisms, their parameters and the library names
each shows as), ``config`` (``gyro.plant`` of a sim config, read and checked), ``thermal`` (the
three-node thermal network), ``noise`` (the coloured noise processes) and ``channel`` (one DUT's
output from them). This module names what the simulator, the sim config and the tests use.
"""

from __future__ import annotations

from bench.physics.plant.channel import PlantChannel, table_angle_deg
from bench.physics.plant.config import PlantConfig, check_plant, plant_config_from_dict, plant_schema
from bench.physics.plant.parts import PARTS, truth_of

__all__ = [
    "PARTS",
    "PlantChannel",
    "PlantConfig",
    "check_plant",
    "plant_config_from_dict",
    "plant_schema",
    "table_angle_deg",
    "truth_of",
]
