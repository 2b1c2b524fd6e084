"""The plant's parts: each physical mechanism of the DUT or bench, its parameters, and its truth.

``PARTS`` is the catalogue a sim config's ``gyro.plant`` switches parts on from (``NETWORK``, the
thermal network, is always there); ``truth_of`` says which library effects a correct diagnosis
names for a set of parts switched on together.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PlantParam:
    """One parameter of a plant part: name, unit, default, allowed range."""

    name: str
    unit: str
    default: float
    min: float
    max: float
    doc: str = ""


@dataclass(frozen=True)
class PlantPart:
    """A physical mechanism of the DUT or bench, its parameters, and the library names it shows as.

    ``truth`` is what a correct diagnosis names for this part alone: the library effect (or the
    located out-of-library kind) whose approximate form describes it. ``why`` says why.
    """

    name: str
    physics: str
    params: tuple[PlantParam, ...]
    truth: frozenset[str]
    why: str

    def defaults(self) -> dict[str, float]:
        return {p.name: p.default for p in self.params}


P = PlantParam
NETWORK = PlantPart(
    "network",
    "The DUT sits on a fixture/package heated and cooled by the chamber air; the ASIC die (with the "
    "temperature sensor the DAQ reads) sits on the package and dissipates its power there from power-on; "
    "the MEMS sense element hangs off the die.",
    (
        P("package_tau_s", "s", 600.0, 1.0, 1e5, "air→package time constant R_ap·C_p"),
        P("die_tau_s", "s", 120.0, 1.0, 1e5, "package→die time constant R_pd·C_d"),
        P("die_capacity_ratio", "1", 0.1, 1e-3, 10.0, "C_d / C_p"),
        P("self_heating_c", "°C", 1.5, 0.0, 50.0, "steady rise of the die above the air when powered"),
    ),
    frozenset(),
    "infrastructure: with the sense element tied to the die it adds nothing the model misses",
)

PARTS: dict[str, PlantPart] = {
    p.name: p
    for p in [
        PlantPart(
            "sense_lag",
            "The sense element is a third thermal node behind a thermal resistance from the die, so after "
            "power-on and during chamber transients it is at an earlier temperature than the sensor reads, "
            "and bias and scale factor follow the sense element.",
            (
                P("tau_s", "s", 900.0, 1.0, 1e5, "die→sense time constant R_ds·C_s"),
                P("capacity_ratio", "1", 0.2, 1e-3, 10.0, "C_s / C_d"),
            ),
            frozenset({"thermal_lag"}),
            "the library's thermal_lag is this node's first-order approximation, T_sense ≈ T − τ·dT/dt",
        ),
        PlantPart(
            "bias_arrhenius",
            "Junction leakage into the charge amplifier grows as exp(−Eₐ/k_B·T), so the zero-rate output "
            "rises exponentially with the sense-element temperature.",
            (
                P("amplitude_mv", "mV", 0.5, -500.0, 500.0, "leakage bias at 25 °C"),
                P("activation_ev", "eV", 0.3, 0.01, 2.0, "activation energy Eₐ"),
            ),
            frozenset({"bias_temperature"}),
            "over −20…50 °C an exponential is mostly linear + quadratic in T, which bias_temperature fits",
        ),
        PlantPart(
            "sf_mode_split",
            "The scale factor of a mode-matched resonator goes as 1/Δf, and the drive/sense frequency split "
            "Δf moves linearly with temperature through Young's modulus, so k(T) is a rational law.",
            (
                P("split_hz", "Hz", 200.0, 1.0, 1e5, "drive/sense frequency split at 25 °C"),
                P("split_tc_hz_per_c", "Hz/°C", 0.5, -1e3, 1e3, "its temperature coefficient"),
            ),
            frozenset({"temperature_high_order"}),
            "the paper's d0j absorbs the linear and quadratic part; the T³, T⁴… rest is temperature_high_order",
        ),
        PlantPart(
            "warmup",
            "After power-on the charge amplifier's reference settles electrically within a minute, and the "
            "drive loop's amplitude control settles as the resonator anchor warms over several minutes.",
            (
                P("electrical_mv", "mV", 2.0, -500.0, 500.0, "electrical settling amplitude"),
                P("electrical_tau_s", "s", 40.0, 1.0, 1e5, "its time constant"),
                P("drive_mv", "mV", 1.5, -500.0, 500.0, "drive-loop settling amplitude"),
                P("drive_tau_s", "s", 600.0, 1.0, 1e5, "its time constant"),
            ),
            frozenset({"warmup_transient"}),
            "a decaying transient in time since power-on is warmup_transient, whatever its number of exponentials",
        ),
        PlantPart(
            "output_stage",
            "The output buffer compresses the signal smoothly beyond a knee (its gain falls as the output "
            "transistors leave their linear region) and cannot swing past its supply rails.",
            (
                P("knee_mv", "mV", 1000.0, 1.0, 5000.0, "|V − V0| where compression starts"),
                P("soft_limit_mv", "mV", 1500.0, 1.0, 5000.0, "asymptote of the soft compression, from V0"),
                P("rail_low_mv", "mV", 20.0, 0.0, 5000.0, "lower supply rail (absolute)"),
                P("rail_high_mv", "mV", 4980.0, 0.0, 5000.0, "upper supply rail (absolute)"),
            ),
            frozenset({"saturation"}),
            "compression and clipping near the rails is saturation",
        ),
        PlantPart(
            "flicker",
            "Charge trapping in the front-end transistors gives 1/f bias noise, built here as a sum of "
            "Gauss–Markov processes with log-spaced correlation times (two per decade).",
            (
                P("sigma_mv", "mV", 0.1, 0.0, 100.0, "Allan-deviation floor of the flicker"),
                P("tau_min_s", "s", 1.0, 0.01, 1e5, "shortest correlation time (upper corner 1/(2π τ_min))"),
                P("tau_max_s", "s", 1e4, 0.1, 1e7, "longest correlation time (lower corner)"),
            ),
            frozenset({"bias_instability"}),
            "correlated bias noise above the white floor is bias_instability",
        ),
        PlantPart(
            "random_walk",
            "Slow charging of dielectric surfaces integrates white current noise into a bias random walk "
            "(rate random walk, Allan slope +½).",
            (P("mv_per_sqrt_h", "mV/√h", 0.5, 0.0, 1000.0, "random-walk coefficient K"),),
            frozenset({"bias_instability"}),
            "correlated bias noise above the white floor is bias_instability",
        ),
        PlantPart(
            "aging",
            "Stress relaxation in the die attach and outgassing in the cavity change bias and scale factor "
            "logarithmically in time: fast at first, then ever slower.",
            (
                P("bias_mv", "mV", 1.0, -500.0, 500.0, "bias change per e-fold of (1 + t/τ)"),
                P("sf_ppm", "ppm", 0.0, -1e5, 1e5, "scale-factor change per e-fold"),
                P("tau_s", "s", 36000.0, 1.0, 1e8, "onset time τ of the logarithmic law"),
            ),
            frozenset({"time_drift"}),
            "a slow monotonic change over campaign time is time_drift",
        ),
        PlantPart(
            "sf_asymmetry",
            "Mismatched pick-off electrode gaps give a different scale factor for positive and negative "
            "rates; the force-rebalance loop makes the change through zero rate smooth, not a step.",
            (
                P("asymmetry", "1", 1e-3, -0.5, 0.5, "(k₊ − k₋)/k at large rates"),
                P("transition_dps", "°/s", 2.0, 0.01, 100.0, "rate over which it turns on, tanh(Ω/Ω_c)"),
            ),
            frozenset({"sf_asymmetry"}),
            "a scale factor that depends on the sign of rate is sf_asymmetry",
        ),
        PlantPart(
            "pickoff_gap",
            "The capacitive pick-off measures the Coriolis displacement x through C ∝ 1/(g₀ − x) − "
            "1/(g₀ + x), so the output grows as Ω/(1 − (Ω/Ω_g)²) with odd terms beyond Ω³.",
            (P("gap_rate_dps", "°/s", 400.0, 60.0, 1e6, "rate whose displacement equals the gap"),),
            frozenset({"rate_high_order"}),
            "the Ω⁵, Ω⁷… rest after the paper's Ω² scale factor is rate_high_order",
        ),
        PlantPart(
            "hysteresis",
            "Die-attach stress follows temperature through friction-like slip, so the output depends on "
            "where the last temperature reversal was and on the size of the step since (a sum of play "
            "operators of widths ½w, w and 2w).",
            (
                P("bias_mv", "mV", 0.5, -500.0, 500.0, "bias offset between the branches after a large step (half)"),
                P("sf_ppm", "ppm", 0.0, -1e5, 1e5, "scale-factor offset between the branches (half)"),
                P("width_c", "°C", 3.0, 0.01, 100.0, "play half-width w: steps much larger saturate the offset"),
            ),
            frozenset({"thermal_hysteresis"}),
            "an offset that depends on the thermal branch is thermal_hysteresis",
        ),
        PlantPart(
            "gradient_stress",
            "A temperature difference between die and package bends the package and stresses the "
            "suspension, adding bias while the DUT heats or cools (and at power-on as the die self-heats).",
            (P("mv_per_c", "mV/°C", 1.0, -1e4, 1e4, "bias per °C of die − package difference"),),
            frozenset({"temperature_rate_bias"}),
            "die − package ≈ const − τ_d·dT_die/dt, so the stress is a bias proportional to dT/dt",
        ),
        PlantPart(
            "table_wobble",
            "A tilted or wobbling table axis turns gravity through the sense axis once per revolution and "
            "mount imbalance twice, and the DUT's g-sensitivity turns that into bias periodic in table angle.",
            (
                P("once_mv", "mV", 0.5, -500.0, 500.0, "once-per-revolution amplitude (tilt × g-sensitivity)"),
                P("twice_mv", "mV", 0.0, -500.0, 500.0, "twice-per-revolution amplitude"),
                P("phase_deg", "°", 30.0, -360.0, 360.0, "phase of the once-per-rev term"),
            ),
            frozenset({"table_periodic"}),
            "a residual periodic in the table angle is table_periodic",
        ),
        PlantPart(
            "mount_slip",
            "The DUT's mount slips (or a connector or solder joint shifts) once during the campaign, "
            "stepping its bias and scale factor from that moment on.",
            (
                P("at_h", "h", 20.0, 0.0, 1e4, "campaign time of the slip"),
                P("bias_mv", "mV", 1.0, -500.0, 500.0, "bias step"),
                P("sf_ppm", "ppm", 0.0, -1e5, 1e5, "scale-factor step"),
            ),
            frozenset({"step_change"}),
            "an abrupt change at one campaign time is step_change",
        ),
    ]
}


def truth_of(parts: list[str] | set[str]) -> frozenset[str]:
    """The library names a correct diagnosis gives for these plant parts switched on together."""
    out: set[str] = set()
    for name in parts:
        out |= PARTS[name].truth
    return frozenset(out)
