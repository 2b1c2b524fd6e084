"""One DUT of the plant: its thermal network, its noise processes and the parts that shape its output.

``PlantChannel`` gives the DAQ's double (``drivers.daq.sim``) the temperatures and what the parts add
to the paper model's output at a block of sample times, then the output stage's compression and rails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.physics.plant.config import PlantConfig
from bench.physics.plant.noise import RandomWalk, flicker_bank
from bench.physics.plant.thermal import ThermalNetwork

T_REF_C = 25.0
HOUR_S = 3600.0
KELVIN = 273.15
K_BOLTZMANN_EV = 8.617333262e-5


# ---------------------------------------------------------------------------------------------
# The DUT channel
# ---------------------------------------------------------------------------------------------


def soft_compress(x: np.ndarray, knee: float, limit: float) -> np.ndarray:
    """Linear inside ±knee, then knee + (limit − knee)·tanh(…) toward ±limit (slope 1 at the knee)."""
    ax = np.abs(x)
    span = limit - knee
    out = np.where(ax <= knee, ax, knee + span * np.tanh((ax - knee) / span))
    return np.sign(x) * out


@dataclass
class PlantOutput:
    """What the DAQ needs from one channel at a block of sample times."""

    die_c: np.ndarray
    sense_c: np.ndarray
    package_c: np.ndarray
    hysteresis: np.ndarray  # play-operator state, −1…1


class PlantChannel:
    """One DUT: its thermal network, its noise processes, and the parts that shape its output."""

    def __init__(self, cfg: PlantConfig, start_c: float, start_t: float, grid_s: float, rng: np.random.Generator):
        self.cfg = cfg
        self.parts = cfg.parts
        self.t0 = float(start_t)
        self.network = ThermalNetwork(
            cfg.network, self.parts.get("sense_lag"), start_c, start_t, grid_s, self.parts.get("hysteresis")
        )
        self.network_grid_s = float(grid_s)
        rng_flicker, rng_walk = (np.random.default_rng(s) for s in rng.bit_generator.seed_seq.spawn(2))
        self.flicker = flicker_bank(self.parts["flicker"], rng_flicker) if "flicker" in self.parts else None
        rw = self.parts.get("random_walk")
        self.walk = RandomWalk(rw["mv_per_sqrt_h"] / 60.0, rng_walk) if rw else None

    def temperatures(self, times: np.ndarray) -> PlantOutput:
        s = self.network.at(times)
        return PlantOutput(die_c=s[:, 1], sense_c=s[:, 2], package_c=s[:, 0], hysteresis=s[:, 3])

    def die_rate(self, times: np.ndarray) -> np.ndarray:
        """dT/dt of the die (°C/s) at ``times``: the slope of its temperature over the network's last grid
        step (the die temperature is linear between grid points)."""
        dt = self.network_grid_s
        t = np.asarray(times, dtype=float)
        return (self.network.at(t)[:, 1] - self.network.at(t - dt)[:, 1]) / dt

    def extra_mv(
        self,
        times: np.ndarray,
        temps: PlantOutput,
        omega: np.ndarray,
        k_omega: np.ndarray,
        since_power_s: np.ndarray,
        table_deg: np.ndarray | None,
    ) -> np.ndarray:
        """What the plant's parts add to k(Ω, T_sense)·Ω + V0 (deterministic and coloured noise), in mV.

        ``temps`` is ``temperatures(times)``; ``table_deg`` the table angle (needed by ``table_wobble``).
        """
        p = self.parts
        pkg, die, sense, hyst = temps.package_c, temps.die_c, temps.sense_c, temps.hysteresis
        n = len(times)
        sf = np.ones(n)  # multiplies k·Ω
        bias = np.zeros(n)
        camp = times - self.t0
        if "sf_mode_split" in p:
            q = p["sf_mode_split"]
            sf *= q["split_hz"] / (q["split_hz"] + q["split_tc_hz_per_c"] * (sense - T_REF_C))
        if "sf_asymmetry" in p:
            q = p["sf_asymmetry"]
            sf *= 1.0 + 0.5 * q["asymmetry"] * np.tanh(omega / q["transition_dps"])
        if "pickoff_gap" in p:
            sf *= 1.0 / (1.0 - (omega / p["pickoff_gap"]["gap_rate_dps"]) ** 2)
        if "bias_arrhenius" in p:
            q = p["bias_arrhenius"]
            e = q["activation_ev"] / K_BOLTZMANN_EV
            bias += q["amplitude_mv"] * (np.exp(e * (1 / (T_REF_C + KELVIN) - 1 / (sense + KELVIN))) - 1.0)
        if "warmup" in p:
            q = p["warmup"]
            tp = np.maximum(since_power_s, 0.0)
            bias += q["electrical_mv"] * np.exp(-tp / q["electrical_tau_s"]) + q["drive_mv"] * np.exp(
                -tp / q["drive_tau_s"]
            )
        if "aging" in p:
            q = p["aging"]
            law = np.log1p(np.maximum(camp, 0.0) / q["tau_s"])
            bias += q["bias_mv"] * law
            sf *= 1.0 + 1e-6 * q["sf_ppm"] * law
        if "hysteresis" in p:
            q = p["hysteresis"]
            bias += q["bias_mv"] * hyst
            sf *= 1.0 + 1e-6 * q["sf_ppm"] * hyst
        if "gradient_stress" in p:
            bias += p["gradient_stress"]["mv_per_c"] * (die - pkg)
        if "table_wobble" in p:
            q = p["table_wobble"]
            th = np.radians(table_deg)
            bias += q["once_mv"] * np.sin(th + math.radians(q["phase_deg"])) + q["twice_mv"] * np.sin(2 * th)
        if "mount_slip" in p:
            q = p["mount_slip"]
            after = (camp >= q["at_h"] * HOUR_S).astype(float)
            bias += q["bias_mv"] * after
            sf *= 1.0 + 1e-6 * q["sf_ppm"] * after
        if self.flicker is not None:
            bias += self.flicker.sample(times)
        if self.walk is not None:
            bias += self.walk.sample(times)
        return k_omega * (sf - 1.0) + bias

    def output_stage(self, mv: np.ndarray, v0_mv: float) -> np.ndarray:
        """Soft compression about V0 and hard supply rails (the ADC clips separately at its span)."""
        q = self.parts.get("output_stage")
        if q is None:
            return mv
        out = v0_mv + soft_compress(mv - v0_mv, q["knee_mv"], q["soft_limit_mv"])
        return np.clip(out, q["rail_low_mv"], q["rail_high_mv"])


def table_angle_deg(table, times: np.ndarray) -> np.ndarray:
    """Table angle at ``times``: the table's position at the first, then the integral of its rate."""
    rate = table.rate_at(times)
    start = table.position_at(float(times[0]))
    if len(times) < 2:
        return np.array([start])
    inc = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(times))])
    return start + inc
