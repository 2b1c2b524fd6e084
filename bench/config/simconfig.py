"""Sim config: the physics and faults of the simulated bench (paper-like defaults)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from bench.core.errors import InputError, Place
from bench.core.schema import MAX_CAMPAIGN_S, MAX_STEP_S, F, ListOf, Schema, load_validated, load_yaml, validate
from bench.physics.effects import EFFECTS
from bench.physics.model import PAPER_LIKE_D, GyroParams, TableParams, ThermalParams
from bench.physics.plant import PlantConfig, check_plant, plant_config_from_dict, plant_schema
from drivers.ratetable.commandmap import DEFAULT_MAP as DEFAULT_TABLE_MAP
from drivers.ratetable.commandmap import builtin_maps

# Effect parameters: a shape that divides (a time constant, a rail) must be positive; every other
# parameter is an amplitude bounded only so the simulated output stays finite (docs/effects.md).
AMPLITUDE_RANGE = (-1e6, 1e6)
EFFECT_PARAM_RANGES = {
    ("warmup_transient", "tau_s"): (1.0, 1e6),
    ("thermal_lag", "tau_s"): (-3600.0, 3600.0),
    ("sf_asymmetry", "asymmetry"): (-1.0, 1.0),
    ("saturation", "rail_mv"): (1.0, 1e5),
    ("saturation", "sharpness"): (0.1, 100.0),
    ("bias_instability", "sigma_mv"): (0.0, 1e4),
    ("bias_instability", "tau_s"): (0.01, 1e7),
}


# What each effect parameter means in its effect's form (the forms: docs/effects.md).
EFFECT_PARAM_DOCS = {
    ("bias_temperature", "b1_mv_per_c"): "b1 of b1·ΔT + b2·ΔT² + b3·ΔT³ added to the output (ΔT from 25 °C)",
    ("bias_temperature", "b2_mv_per_c2"): "b2, the quadratic term",
    ("bias_temperature", "b3_mv_per_c3"): "b3, the cubic term",
    ("warmup_transient", "amplitude_mv"): "A₁ of Σ A_i·exp(−t_p/τ_i) after each DUT power-on (t_p: time since it)",
    ("warmup_transient", "tau_s"): "τ₁, its time constant",
    ("warmup_transient", "amplitude2_mv"): "A₂, a second exponential (0: none)",
    ("warmup_transient", "tau2_s"): "τ₂",
    ("warmup_transient", "amplitude3_mv"): "A₃, a third exponential (0: none)",
    ("warmup_transient", "tau3_s"): "τ₃",
    ("thermal_lag", "tau_s"): "time constant of the sense element's lag behind the measured temperature",
    ("thermal_lag", "initial_offset_c"): "the sense element's offset from the measured temperature at each power-on",
    ("temperature_rate_bias", "coeff_mv_per_c_per_min"): "c of c·dT/dt added to the output",
    ("sf_asymmetry", "asymmetry"): "a of ½·a·|Ω|·k: the relative scale-factor difference between + and − rates",
    ("saturation", "rail_mv"): "the output's swing about V0 at which it is clipped (hard) or compressed (soft)",
    ("saturation", "sharpness"): "how sharply the soft clip bends (≥ 100: a hard clip)",
    ("saturation", "rail_high_mv"): "the supply's upper rail, an absolute output",
    ("saturation", "rail_low_mv"): "the supply's lower rail, an absolute output",
    ("saturation", "knee_mv"): "the swing about V0 beyond which the output stage compresses (1e9: no knee)",
    ("saturation", "knee_quadratic_mv"): "q of the compression −(q·e² + c·e³), e the swing beyond the knee per 100 mV",
    ("saturation", "knee_cubic_mv"): "c, the cubic compression",
    ("saturation", "knee_tc_per_10c"): "t of the compression's temperature term t·e²·ΔT/10",
    ("bias_instability", "sigma_mv"): "1σ of the first-order Gauss–Markov bias noise",
    ("bias_instability", "tau_s"): "its correlation time",
    ("time_drift", "bias_mv_per_h"): "bias drift per hour of campaign time",
    ("time_drift", "sf_ppm_per_h"): "scale-factor drift per hour of campaign time",
    ("time_drift", "settle_mv"): "A of a settling drift A·exp(−t_h/τ_h)",
    ("time_drift", "settle_tau_h"): "τ_h, its time constant",
    ("thermal_hysteresis", "bias_mv"): "bias difference between the heating and the cooling branch",
    ("thermal_hysteresis", "sf_ppm"): "scale-factor difference between the branches",
    (
        "thermal_hysteresis",
        "step_scale_c",
    ): "w of g = 1 − exp(−|ΔT_s|/w): how the hysteresis grows with the temperature step (0: not at all)",
    ("rate_high_order", "c3"): "c3 of c3·Ω⁴ + c4·Ω⁵ added to the output",
    ("rate_high_order", "c4"): "c4",
    ("temperature_high_order", "e3"): "e3 of (e3·ΔT³ + e4·ΔT⁴)·Ω added to the output",
    ("temperature_high_order", "e4"): "e4",
    ("table_periodic", "once_mv"): "A₁ of A₁·cos(θ − φ₁): a ripple once per table revolution",
    ("table_periodic", "once_phase_deg"): "φ₁, its phase",
    ("table_periodic", "twice_mv"): "A₂ of A₂·cos(2θ − φ₂): a ripple twice per revolution",
    ("table_periodic", "twice_phase_deg"): "φ₂, its phase",
    ("step_change", "bias_mv"): "the bias step",
    ("step_change", "sf_ppm"): "the scale-factor step",
    ("step_change", "t_h"): "when it happens, in hours of campaign time",
}


def effect_param_range(effect: str, param: str) -> tuple[float, float]:
    """The allowed [min, max] of one effect parameter in a sim config."""
    return EFFECT_PARAM_RANGES.get((effect, param), AMPLITUDE_RANGE)


_effect_fields = {
    name: F(
        Schema(
            {
                p.name: F(
                    "float",
                    min=effect_param_range(name, p.name)[0],
                    max=effect_param_range(name, p.name)[1],
                    unit=p.unit,
                    doc=EFFECT_PARAM_DOCS[name, p.name],
                    filled=p.default,
                )
                for p in e.params
            },
            name=f"{name} parameters",
        ),
        doc=e.physics,
    )
    for name, e in EFFECTS.items()
}

from drivers.faults import FAULT_KINDS, NAMED_SETUPS  # noqa: E402  (the doubles' fault names)

FAULT_SCHEMA = Schema(
    {
        "setups": F(
            ListOf(F("str", choices=tuple(NAMED_SETUPS)), unique=True),
            default=list,
            doc="named fault setups (`bench run --fault list` says what each does; docs/faults.md)",
        ),
        "random_rate_per_h": F(
            "float",
            default=0.0,
            min=0.0,
            max=1000.0,
            unit="1/h",
            doc="mean rate of random faults (Poisson in bench time), each of a random kind; 0: none",
        ),
        "seed": F(
            "int", default=None, min=0, max=2**32 - 1, doc="seed of the random faults (unset: the sim config's seed)"
        ),
        "events": F(
            ListOf(
                F(
                    Schema(
                        {
                            "at": F(
                                "duration",
                                required=True,
                                max=MAX_CAMPAIGN_S,
                                doc="bench time since the run started when the fault begins",
                            ),
                            "kind": F("str", required=True, choices=tuple(FAULT_KINDS), doc="what fails"),
                            "duration": F(
                                "duration",
                                default=None,
                                max=MAX_STEP_S,
                                doc="how long it lasts (unset: a one-off, such as one lost frame)",
                            ),
                            "count": F("int", default=1, min=1, max=100000, doc="how many times it happens in a row"),
                        },
                        name="fault event",
                    )
                )
            ),
            default=list,
            doc="faults at given times, one mapping each",
        ),
    },
    name="faults",
)

SIM_SCHEMA = Schema(
    {
        "seed": F(
            "int", default=1, min=0, max=2**32 - 1, doc="seed of every random draw: noise, the lot, faults (`--seed`)"
        ),
        "gyro": F(
            Schema(
                {
                    "d": F(
                        ListOf(F(ListOf(F("float", min=-1e6, max=1e6), 3, 3)), 3, 3),
                        default=None,
                        unit="mV/(°/s)^(i+1)/°C^j",
                        doc="3×3 matrix d_ij of eq. (13): output − V0 = Σ d_ij·Ω^(i+1)·ΔT^j (unset: a paper-like "
                        "DUT, about 24 mV/(°/s) and −0.06 %/°C)",
                    ),
                    "v0_mv": F(
                        "float",
                        default=2500.0,
                        min=0.0,
                        max=5000.0,
                        unit="mV",
                        doc="zero-rate output V0 of eq. (13)",
                    ),
                    "noise_mv": F(
                        "float",
                        default=2.0,
                        min=0.0,
                        max=500.0,
                        unit="mV",
                        doc="white noise of the output, 1σ per sample",
                    ),
                    "effects": F(
                        Schema(_effect_fields, name="effects"),
                        default=None,
                        doc="the effects beyond eq. (13); an effect is on when any of its parameters is given",
                    ),
                    "plant": F(plant_schema(), default=None, doc="the high-fidelity DUT plant (docs/effects.md)"),
                },
                name="gyro",
            ),
            doc="channel 1's DUT: eq. (13) of the paper, its effects and its plant",
        ),
        "gyro2_scale": F(
            "float",
            default=1.0,
            min=0.1,
            max=10.0,
            unit="×",
            doc="channel 2 DUT's d matrix relative to its lot draw (legacy)",
        ),
        "lot": F(
            Schema(
                {
                    "scale_factor_sd": F(
                        "float",
                        default=0.003,
                        min=0.0,
                        max=0.5,
                        unit="1 (1σ)",
                        doc="relative spread of the scale factor (all of d)",
                    ),
                    "bias_sd_mv": F(
                        "float",
                        default=5.0,
                        min=0.0,
                        max=1000.0,
                        unit="mV (1σ)",
                        doc="spread of the zero-rate output V0",
                    ),
                    "tempco_sd": F(
                        "float",
                        default=0.05,
                        min=0.0,
                        max=1.0,
                        unit="1 (1σ)",
                        doc="relative spread of d's temperature columns",
                    ),
                    "outlier": F(
                        Schema(
                            {
                                "channel": F("int", required=True, min=1, max=16, doc="the DUT that is off the lot"),
                                "scale_factor": F(
                                    "float", default=1.0, min=0.1, max=10.0, unit="×", doc="× its d matrix"
                                ),
                                "bias_mv": F("float", default=0.0, min=-2500.0, max=2500.0, unit="mV", doc="+ its V0"),
                                "tempco": F(
                                    "float", default=1.0, min=-10.0, max=10.0, unit="×", doc="× d's temperature columns"
                                ),
                            },
                            name="lot outlier",
                        ),
                        default=None,
                        doc="one DUT off the lot's distribution",
                    ),
                },
                name="lot",
            ),
            doc="channel 1 is the gyro above; every other DUT is drawn around it from the seed",
        ),
        "thermal": F(
            Schema(
                {
                    "ambient_c": F(
                        "float", default=23.0, min=-40, max=60, unit="°C", doc="room temperature: the chamber's start"
                    ),
                    "chamber_tau_s": F(
                        "float",
                        default=240.0,
                        min=1,
                        max=1e5,
                        unit="s",
                        doc="time constant of the chamber air towards its setpoint",
                    ),
                    "heat_rate_c_per_min": F(
                        "float", default=3.0, min=0.01, max=100, unit="°C/min", doc="fastest the chamber air heats"
                    ),
                    "cool_rate_c_per_min": F(
                        "float", default=2.0, min=0.01, max=100, unit="°C/min", doc="fastest the chamber air cools"
                    ),
                    "die_tau_s": F(
                        "float",
                        default=600.0,
                        min=1,
                        max=1e5,
                        unit="s",
                        doc="time constant of the DUT die towards the chamber air",
                    ),
                    "self_heating_c": F(
                        "float", default=1.5, min=0, max=50, unit="°C", doc="die rise above the air while powered"
                    ),
                    "self_heating_tau_s": F(
                        "float", default=180.0, min=1, max=1e5, unit="s", doc="time constant of that rise"
                    ),
                },
                name="thermal",
            ),
            doc="the chamber and the DUT's die temperature",
        ),
        "table": F(
            Schema(
                {
                    "max_rate_dps": F(
                        "float", default=300.0, min=1, max=10000, unit="°/s", doc="highest rate the table accepts"
                    ),
                    "max_accel_dps2": F(
                        "float", default=100.0, min=0.1, max=10000, unit="°/s²", doc="highest acceleration it accepts"
                    ),
                    "rate_noise_dps": F(
                        "float", default=0.002, min=0, max=10, unit="°/s", doc="noise of the table's rate, 1σ"
                    ),
                    "map": F(
                        "str",
                        default=DEFAULT_TABLE_MAP,
                        choices=tuple(builtin_maps()),
                        doc="the command map the simulated table speaks (drivers/ratetable/maps)",
                    ),
                },
                name="table",
            ),
            doc="the simulated rate table's mechanics and command set",
        ),
        "daq": F(
            Schema(
                {
                    "temp_noise_c": F(
                        "float", default=0.03, min=0, max=10, unit="°C", doc="noise of the DUT temperature reading, 1σ"
                    ),
                    "channels": F(
                        "int",
                        default=None,
                        min=1,
                        max=16,
                        doc="DUT channels of the simulated DAQ box "
                        "(unset: a dry run's box has the procedure's highest channel, at least 2; `bench sim`'s 16)",
                    ),
                },
                name="daq",
            ),
            doc="the simulated DAQ box",
        ),
        "faults": F(FAULT_SCHEMA, doc="faults the simulated instruments inject (docs/faults.md)"),
    },
    name="sim config",
)


@dataclass
class LotOutlier:
    """One DUT off the lot's distribution (``lot.outlier``)."""

    channel: int
    scale_factor: float = 1.0
    bias_mv: float = 0.0
    tempco: float = 1.0


@dataclass
class LotSpread:
    """How the DUTs of a simulated lot differ from the nominal gyro (docs/bench-config.md, "Lots")."""

    scale_factor_sd: float = 0.003
    bias_sd_mv: float = 5.0
    tempco_sd: float = 0.05
    outlier: LotOutlier | None = None

    def to_dict(self) -> dict:
        out = {"scale_factor_sd": self.scale_factor_sd, "bias_sd_mv": self.bias_sd_mv, "tempco_sd": self.tempco_sd}
        if self.outlier is not None:
            out["outlier"] = dict(vars(self.outlier))
        return out

    def draw(self, nominal: GyroParams, channel: int, seed: int) -> GyroParams:
        """The DUT on ``channel``: channel 1 is ``nominal``; the others are drawn from their own stream of
        ``seed`` (the same DUT whatever else is on the fixture); the outlier then departs from its draw."""
        d = np.array(nominal.d, dtype=float)
        v0 = nominal.v0_mv
        if channel > 1:
            rng = np.random.default_rng(np.random.SeedSequence([seed, 0x107, channel]))
            sf, bias, tc = rng.standard_normal(3)
            d = d * (1.0 + self.scale_factor_sd * sf)
            d[:, 1:] *= 1.0 + self.tempco_sd * tc
            v0 = v0 + self.bias_sd_mv * bias
        o = self.outlier
        if o is not None and o.channel == channel:
            d = d * o.scale_factor
            d[:, 1:] *= o.tempco
            v0 = v0 + o.bias_mv
        return GyroParams(d=d, v0_mv=float(v0), noise_mv=nominal.noise_mv, effects=copy.deepcopy(nominal.effects))


@dataclass
class SimConfig:
    seed: int = 1
    gyro: GyroParams = field(default_factory=GyroParams)
    gyro2_scale: float = 1.0
    lot: LotSpread = field(default_factory=LotSpread)
    daq_channels: int | None = None  # None: sized by the dry run's procedure (at least 2), `bench sim`: 16
    thermal: ThermalParams = field(default_factory=ThermalParams)
    table: TableParams = field(default_factory=TableParams)
    table_map: str = DEFAULT_TABLE_MAP
    temp_noise_c: float = 0.03
    plant: PlantConfig = field(default_factory=PlantConfig)
    faults: dict = field(default_factory=lambda: {"setups": [], "random_rate_per_h": 0.0, "seed": None, "events": []})
    source: str = "<defaults>"

    def to_dict(self) -> dict:
        t = self.thermal
        gyro = self.gyro.to_dict()
        if self.plant.enabled:
            gyro["plant"] = self.plant.to_dict()
        return {
            "seed": self.seed,
            "gyro": gyro,
            "gyro2_scale": self.gyro2_scale,
            "lot": self.lot.to_dict(),
            "thermal": {
                k: getattr(t, k)
                for k in (
                    "ambient_c",
                    "chamber_tau_s",
                    "heat_rate_c_per_min",
                    "cool_rate_c_per_min",
                    "die_tau_s",
                    "self_heating_c",
                    "self_heating_tau_s",
                )
            },
            "table": {
                "max_rate_dps": self.table.max_rate_dps,
                "max_accel_dps2": self.table.max_accel_dps2,
                "rate_noise_dps": self.table.rate_noise_dps,
                "map": self.table_map,
            },
            "daq": {"temp_noise_c": self.temp_noise_c, "channels": self.daq_channels},
            "faults": self.faults,
        }


def sim_config_from_dict(data: dict, source: str = "<dict>") -> SimConfig:
    gyro = data.get("gyro") or {}
    # an effect is on only when the config gives at least one of its parameters
    effects = {
        k: v
        for k, v in (gyro.get("effects") or {}).items()
        if isinstance(v, dict) and any(x is not None for x in v.values())
    }
    for name, params in effects.items():
        full = EFFECTS[name].defaults()
        full.update({k: v for k, v in params.items() if v is not None})
        effects[name] = full
    th = {k: v for k, v in (data.get("thermal") or {}).items() if v is not None}
    tb = {k: v for k, v in (data.get("table") or {}).items() if v is not None}
    table_map = tb.pop("map", DEFAULT_TABLE_MAP)
    plant = plant_config_from_dict(gyro.get("plant"))
    problem = check_plant(plant)
    if problem:
        key, _, rest = problem.partition(" must ")
        raise InputError(Place(source), f"gyro.plant.{key}", "inconsistent values", f"{key} {rest}")
    return SimConfig(
        seed=int(data.get("seed") if data.get("seed") is not None else 1),
        gyro=GyroParams(
            d=np.array(gyro["d"], dtype=float) if gyro.get("d") is not None else PAPER_LIKE_D.copy(),
            v0_mv=float(gyro.get("v0_mv") if gyro.get("v0_mv") is not None else 2500.0),
            noise_mv=float(gyro.get("noise_mv") if gyro.get("noise_mv") is not None else 2.0),
            effects=effects,
        ),
        gyro2_scale=float(data.get("gyro2_scale") or 1.0),
        lot=_lot_from_dict(data.get("lot") or {}),
        daq_channels=(data.get("daq") or {}).get("channels"),
        thermal=ThermalParams(**th),
        table=TableParams(**tb),
        table_map=table_map,
        plant=plant,
        temp_noise_c=float(
            ((data.get("daq") or {}).get("temp_noise_c"))
            if (data.get("daq") or {}).get("temp_noise_c") is not None
            else 0.03
        ),
        faults=data.get("faults") or {"setups": [], "random_rate_per_h": 0.0, "seed": None, "events": []},
        source=source,
    )


def _lot_from_dict(lot: dict) -> LotSpread:
    given = {k: float(v) for k, v in lot.items() if k != "outlier" and v is not None}
    o = lot.get("outlier")
    outlier = (
        LotOutlier(int(o["channel"]), **{k: float(v) for k, v in o.items() if k != "channel" and v is not None})
        if o and o.get("channel") is not None
        else None
    )
    return LotSpread(**given, outlier=outlier)


def load_sim_config(path: str | Path | None) -> SimConfig:
    """Load and validate a sim config file (None: the paper-like defaults)."""
    if path is None:
        doc = load_yaml("{}", "<defaults>")
        return sim_config_from_dict(validate(doc, SIM_SCHEMA), "<defaults>")
    data, _ = load_validated(path, SIM_SCHEMA, "sim config")
    return sim_config_from_dict(data, str(path))


def validate_sim_dict(data: dict, source: str) -> SimConfig:
    """Validate a sim config already in memory (e.g. written by diagnosis)."""
    doc = load_yaml(yaml.safe_dump(data), source)
    try:
        return sim_config_from_dict(validate(doc, SIM_SCHEMA), source)
    except InputError:
        raise


def bench_limits(config: SimConfig) -> dict:
    """What a bench config would say about this simulated bench's chamber and DUT mount.

    The dry run's ETA and `bench plan --sim-config` then estimate from the simulator's own thermal
    constants, as a real bench's config would from its measured ones.
    """
    t = config.thermal
    return {
        "chamber": {
            "limits": {
                "heat_rate_c_per_min": t.heat_rate_c_per_min,
                "cool_rate_c_per_min": t.cool_rate_c_per_min,
                "settle_tau_s": t.chamber_tau_s,
            }
        },
        "daq": {"channels": config.daq_channels or 16},
        "engine": {
            "dut_thermal_tau_s": t.die_tau_s,
            "dut_self_heating_c": t.self_heating_c,
            "dut_self_heating_tau_s": t.self_heating_tau_s,
        },
    }
