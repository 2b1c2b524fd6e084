"""The high-fidelity DUT plant: the "real gyro" that dry runs and the diagnosis proofs use.

`bench/physics/effects/` is the diagnosis' vocabulary: small parametric forms that can be fitted. This
module is deliberately *not* built from those forms. Each part below is its own physical law
(Arrhenius leakage, a mode-split scale factor, a capacitive gap, play-operator hysteresis, a
three-node thermal network, log-spaced Gauss–Markov flicker…), so a diagnosis that is right here
is right on physics it did not generate. Each part is switched on alone under ``gyro.plant`` in a
sim config (docs/effects.md, "The high-fidelity plant"); with no ``gyro.plant`` the simulator is
the paper's model exactly as before.

The plant is stepped by the chamber's thermal grid (``ThermalPlant`` listeners), so its thermal
state never depends on how often the DAQ is polled; the output is evaluated, vectorised, at the
sample times the DAQ asks for.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from bench.core.schema import F, Schema

T_REF_C = 25.0
HOUR_S = 3600.0
KELVIN = 273.15
K_BOLTZMANN_EV = 8.617333262e-5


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


@dataclass
class PlantConfig:
    """``gyro.plant`` of a sim config: which parts are on, with their parameters (defaults filled)."""

    enabled: bool = False
    network: dict[str, float] = field(default_factory=NETWORK.defaults)
    parts: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_dict(self) -> dict:
        out: dict = {"enabled": self.enabled, "network": dict(self.network)}
        out.update({k: dict(v) for k, v in self.parts.items()})
        return out


def plant_schema():
    """The schema of ``gyro.plant`` (each parameter with its range, so errors name key and range)."""

    def part_schema(part: PlantPart) -> Schema:
        return Schema(
            {
                p.name: F("float", min=p.min, max=p.max, doc=f"{p.unit}, {p.doc}" if p.doc else p.unit)
                for p in part.params
            },
            name=f"{part.name} parameters",
        )

    fields = {"enabled": F("bool", default=None, doc="on when any part or network parameter is given")}
    fields["network"] = F(part_schema(NETWORK), doc=NETWORK.physics)
    fields.update({name: F(part_schema(p), doc=p.physics) for name, p in PARTS.items()})
    return Schema(fields, name="gyro.plant")


def plant_config_from_dict(data: dict | None) -> PlantConfig:
    """A validated ``gyro.plant`` mapping → PlantConfig. A part is on when any parameter is given."""
    data = data or {}
    parts = {}
    for name, part in PARTS.items():
        given = {k: v for k, v in (data.get(name) or {}).items() if v is not None and not str(k).startswith("_")}
        if given:
            parts[name] = {**part.defaults(), **{k: float(v) for k, v in given.items()}}
    net_given = {k: float(v) for k, v in (data.get("network") or {}).items() if v is not None}
    enabled = data.get("enabled")
    on = bool(parts or net_given) if enabled is None else bool(enabled)
    return PlantConfig(on, {**NETWORK.defaults(), **net_given}, parts if on else {})


def check_plant(cfg: PlantConfig) -> str | None:
    """Cross-parameter checks the per-key ranges cannot express (None when fine)."""
    o = cfg.parts.get("output_stage")
    if o and not o["knee_mv"] < o["soft_limit_mv"]:
        return "output_stage.knee_mv must be below output_stage.soft_limit_mv"
    if o and not o["rail_low_mv"] < o["rail_high_mv"]:
        return "output_stage.rail_low_mv must be below output_stage.rail_high_mv"
    f = cfg.parts.get("flicker")
    if f and not f["tau_min_s"] * 10 <= f["tau_max_s"]:
        return "flicker.tau_max_s must be at least 10 × flicker.tau_min_s"
    return None


# ---------------------------------------------------------------------------------------------
# Thermal network: package, die (sensor), sense element, integrated exactly (ZOH) in modal form
# ---------------------------------------------------------------------------------------------


class ThermalNetwork:
    """Three nodes, air → package → die → sense; self-heating into the die while powered.

    Linear, so it is integrated exactly on the grid: the zero-order-hold discretisation is
    diagonalised and each mode is a first-order recursion run by ``lfilter`` over a chunk.
    """

    def __init__(
        self,
        net: dict[str, float],
        sense: dict[str, float] | None,
        start_c: float,
        start_t: float,
        dt: float,
        hysteresis: dict[str, float] | None = None,
    ):
        tp, td, rd = net["package_tau_s"], net["die_tau_s"], net["die_capacity_ratio"]
        cp, cd = 1.0, rd
        r_ap, r_pd = tp / cp, td / cd
        if sense is not None:
            cs = cd * sense["capacity_ratio"]
            r_ds = sense["tau_s"] / cs
        else:  # the sense element tied to the die: a tiny, fast node that follows it exactly
            cs, r_ds = cd * 1e-3, None
        g = np.zeros((3, 3))
        g[0, 0] = -(1 / r_ap + 1 / r_pd)
        g[0, 1] = 1 / r_pd
        g[1, 0] = 1 / r_pd
        g[1, 1] = -1 / r_pd
        if r_ds is not None:
            g[1, 1] -= 1 / r_ds
            g[1, 2] = 1 / r_ds
            g[2, 1] = 1 / r_ds
            g[2, 2] = -1 / r_ds
        c = np.array([cp, cd, cs])
        b = np.zeros((3, 2))
        b[0, 0] = 1 / r_ap
        b[1, 1] = 1.0  # power in °C·C_p/s
        self.tied = r_ds is None
        a = g / c[:, None]
        bm = b / c[:, None]
        if self.tied:  # integrate package + die only; sense := die
            a, bm = a[:2, :2], bm[:2]
        self.power = net["self_heating_c"] / (r_ap + r_pd)
        lam, v = np.linalg.eig(a)
        lam, v = lam.real, v.real
        vinv = np.linalg.inv(v)
        phi_diag = np.exp(lam * dt)
        # ZOH input matrix in modal coordinates: (e^{λdt} − 1)/λ · V⁻¹B
        gam = ((phi_diag - 1.0) / lam)[:, None] * (vinv @ bm)
        self.a_modal, self.g_modal, self.v, self.vinv = phi_diag, gam, v, vinv
        n = a.shape[0]
        self.x = np.full(n, float(start_c))
        self.t = float(start_t)
        self.power_events: list[tuple[float, bool]] = [(-math.inf, False)]
        self.hyst = hysteresis
        if hysteresis is not None:
            w = hysteresis["width_c"]
            self.widths = (0.5 * w, w, 2.0 * w)
            self.play = [float(start_c)] * 3
        self._lock = threading.Lock()  # the chamber's server thread steps it, the DAQ's clock thread reads it
        cap = 4096
        self._t = np.full(cap, np.nan)
        self._hist = np.zeros((cap, 4))  # package, die, sense, hysteresis state (−1…1)
        self._n = 0
        self._append(np.array([self.t]), self.x[None, :], np.array([0.0]))

    def _append(self, t: np.ndarray, x: np.ndarray, h: np.ndarray) -> None:
        rows = np.column_stack([x[:, 0], x[:, 1], x[:, 1] if self.tied else x[:, 2], h])
        need = self._n + len(t)
        if need > len(self._t):
            keep = min(self._n, 16384)  # samples are asked for soon after the grid reaches them (4.5 h kept)
            self._t[:keep] = self._t[self._n - keep : self._n]
            self._hist[:keep] = self._hist[self._n - keep : self._n]
            self._n = keep
            need = keep + len(t)
            if need > len(self._t):
                size = max(2 * need, 4096)
                t_new, h_new = np.full(size, np.nan), np.zeros((size, 4))
                t_new[:keep], h_new[:keep] = self._t[:keep], self._hist[:keep]
                self._t, self._hist = t_new, h_new
        self._t[self._n : need] = t
        self._hist[self._n : need] = rows
        self._n = need

    def set_power(self, t: float, on: bool) -> None:
        self.power_events.append((float(t), bool(on)))

    def _powered_at(self, times: np.ndarray) -> np.ndarray:
        ev_t = np.array([e[0] for e in self.power_events])
        ev_on = np.array([e[1] for e in self.power_events], dtype=float)
        return ev_on[np.searchsorted(ev_t, times, side="right") - 1]

    def step(self, grid_t: np.ndarray, air_c: np.ndarray) -> None:
        """Integrate over the chamber's new grid points (times ``grid_t``, air after each step)."""
        if len(grid_t) == 0:
            return
        with self._lock:
            self._step(grid_t, air_c)

    def _step(self, grid_t: np.ndarray, air_c: np.ndarray) -> None:
        prev_t = np.concatenate([[self.t], grid_t[:-1]])
        u = np.vstack([air_c, self.power * self._powered_at(prev_t)])
        drive = self.g_modal @ u
        z0 = self.vinv @ self.x
        z = np.empty_like(drive)
        for i, a in enumerate(self.a_modal):
            z[i], _ = lfilter([1.0], [1.0, -a], drive[i], zi=[a * z0[i]])
        x = (self.v @ z).T
        self.x = x[-1].copy()
        self.t = float(grid_t[-1])
        h = np.zeros(len(grid_t))
        if self.hyst is not None:
            sense = x[:, 1] if self.tied else x[:, 2]
            h = self._play(sense)
        self._append(grid_t, x, h)

    def _play(self, temp: np.ndarray) -> np.ndarray:
        """Sum of play (backlash) operators: (T − s_j)/w_j averaged, in −1…1."""
        out = np.zeros(len(temp))
        for j, w in enumerate(self.widths):
            s = self.play[j]
            col = np.empty(len(temp))
            for i, tc in enumerate(temp.tolist()):
                if tc - s > w:
                    s = tc - w
                elif s - tc > w:
                    s = tc + w
                col[i] = s
            self.play[j] = s
            out += (temp - col) / w
        return out / len(self.widths)

    def at(self, times: np.ndarray) -> np.ndarray:
        """(n, 4): package, die, sense temperature (°C) and hysteresis state at ``times``."""
        with self._lock:
            t = self._t[: self._n]
            return np.column_stack([np.interp(times, t, self._hist[: self._n, j]) for j in range(4)])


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


def truth_of(parts: list[str] | set[str]) -> frozenset[str]:
    """The library names a correct diagnosis gives for these plant parts switched on together."""
    out: set[str] = set()
    for name in parts:
        out |= PARTS[name].truth
    return frozenset(out)
