"""The paper's scale-factor models, fitted by weighted least squares, and their comparison.

* k(T) per direction, eq. (12), (14), (15): per temperature and direction a scale factor (slope
  of V against Ω over that direction's rates and zero), then k = b0 + b1·T + b2·T².
* k(Ω), eq. (11), (16): k_i = (V_i − V0(T_i))/Ω_i per dwell, then k = a0 + a1·Ω + a2·Ω².
* combined k(Ω,T), eq. (13)/(17): V = c(T) + Ω·[1 Ω Ω²]·d·[1 T T²]ᵀ fitted directly on the dwell
  means (bias c(T) quadratic), so the 3×3 d matrix carries uncertainties from the voltages.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from bench.analysis.dwells import DwellStats
from bench.analysis.lsq import LsqResult, fit, poly_basis
from bench.physics.model import combined_design_row

D_NAMES = [f"d{i}{j}" for i in range(3) for j in range(3)]
D_UNITS = [
    f"mV/(°/s){'' if i == 0 else '/(°/s)' if i == 1 else '/(°/s)²'}{'' if j == 0 else '/°C' if j == 1 else '/°C²'}"
    for i in range(3)
    for j in range(3)
]


@dataclass
class DwellTable:
    """Per-dwell arrays for one DUT."""

    temp: np.ndarray
    rate: np.ndarray
    v: np.ndarray
    se: np.ndarray
    sp: np.ndarray

    @classmethod
    def from_stats(cls, stats: list[DwellStats]) -> DwellTable:
        return cls(
            np.array([s.temp_c for s in stats]),
            np.array([s.rate_dps for s in stats]),
            np.array([s.mean_mv for s in stats]),
            np.array([s.se_mv for s in stats]),
            np.array([s.temperature_sp_c for s in stats]),
        )

    def subset(self, mask: np.ndarray) -> DwellTable:
        return DwellTable(self.temp[mask], self.rate[mask], self.v[mask], self.se[mask], self.sp[mask])


# ---------------------------------------------------------------------------------------------
# combined model on voltages
# ---------------------------------------------------------------------------------------------


def _scaled(temp, rate, t_ref, t_scale, r_scale):
    return (np.asarray(temp) - t_ref) / t_scale, np.asarray(rate) / r_scale


def combined_design(temp, rate, bias_degree: int = 2):
    """Columns: bias T^0..T^bias_degree, then Ω·Ω^i·T^j (paper order d00..d22)."""
    temp = np.asarray(temp, dtype=float)
    rate = np.asarray(rate, dtype=float)
    bias = [temp**j for j in range(bias_degree + 1)]
    sf = [rate * c for c in combined_design_row(rate, temp).T]
    return np.column_stack(bias + sf)


def fit_combined(tab: DwellTable, bias_degree: int = 2) -> LsqResult:
    X = combined_design(tab.temp, tab.rate, bias_degree)
    t_ref, t_scale = float(np.mean(tab.temp)), float(np.ptp(tab.temp) / 2 or 1.0)
    r_scale = float(np.max(np.abs(tab.rate)) or 1.0)
    u, v = _scaled(tab.temp, tab.rate, t_ref, t_scale, r_scale)
    Z = np.column_stack([u**j for j in range(bias_degree + 1)] + [v * v**i * u**j for i in range(3) for j in range(3)])
    names = [f"bias_t{j}" for j in range(bias_degree + 1)] + D_NAMES
    units = ["mV" if j == 0 else f"mV/°C{'' if j == 1 else '²'}" for j in range(bias_degree + 1)] + D_UNITS
    return fit(X, tab.v, tab.se, Z, names, units)


def d_matrix(res: LsqResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(d, standard errors, covariance) of the 3×3 d block of a combined fit."""
    idx = [res.names.index(n) for n in D_NAMES]
    d = res.coef[idx].reshape(3, 3)
    se = res.se[idx].reshape(3, 3)
    return d, se, res.cov[np.ix_(idx, idx)]


# ---------------------------------------------------------------------------------------------
# k(T) per direction and k(Ω)
# ---------------------------------------------------------------------------------------------


@dataclass
class SFPoint:
    temp: float
    value: float
    se: float
    direction: str


def sf_per_temperature(tab: DwellTable) -> list[SFPoint]:
    """Scale factor (slope of V vs Ω) per temperature setpoint and direction."""
    points = []
    for sp in np.unique(tab.sp):
        at = tab.sp == sp
        for direction, sel in (("forward", tab.rate >= 0), ("opposite", tab.rate <= 0)):
            m = at & sel
            if m.sum() < 3 or np.count_nonzero(tab.rate[m]) < 2:
                continue
            X = np.column_stack([np.ones(m.sum()), tab.rate[m]])
            r = fit(X, tab.v[m], tab.se[m])
            points.append(SFPoint(float(np.mean(tab.temp[m])), float(r.coef[1]), float(r.se[1]), direction))
    return points


def fit_k_of_t(points: list[SFPoint], direction: str) -> LsqResult | None:
    pts = [p for p in points if p.direction == direction]
    if len(pts) < 3:
        return None
    t = np.array([p.temp for p in pts])
    X, Z = poly_basis(t, 2)
    se = np.array([p.se for p in pts])
    return fit(
        X,
        np.array([p.value for p in pts]),
        se if np.all(se > 0) else None,
        Z,
        ["b0", "b1", "b2"],
        ["mV/(°/s)", "mV/(°/s)/°C", "mV/(°/s)/°C²"],
        scale_by_chi2=True,
    )


def sf_per_dwell(tab: DwellTable) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(rate, temp, k, se_k) for every non-zero-rate dwell, V0 from the zero-rate dwell at its setpoint."""
    rates, temps, ks, ses = [], [], [], []
    for sp in np.unique(tab.sp):
        at = tab.sp == sp
        zero = at & (tab.rate == 0)
        if not zero.any():
            continue
        v0 = float(np.mean(tab.v[zero]))
        v0_se = float(np.sqrt(np.sum(tab.se[zero] ** 2)) / zero.sum())
        for i in np.flatnonzero(at & (tab.rate != 0)):
            rates.append(tab.rate[i])
            temps.append(tab.temp[i])
            ks.append((tab.v[i] - v0) / tab.rate[i])
            ses.append(np.hypot(tab.se[i], v0_se) / abs(tab.rate[i]))
    return np.array(rates), np.array(temps), np.array(ks), np.array(ses)


def fit_k_of_omega(rate: np.ndarray, k: np.ndarray, se: np.ndarray | None) -> LsqResult:
    X, Z = poly_basis(rate, 2)
    return fit(X, k, se, Z, ["a0", "a1", "a2"], ["mV/(°/s)", "mV/(°/s)²", "mV/(°/s)³"])


def fit_k_of_omega_t(rate: np.ndarray, temp: np.ndarray, k: np.ndarray, se: np.ndarray | None) -> LsqResult:
    """The d matrix fitted on scale factors directly (summary tables with T, Ω, k)."""
    X = combined_design_row(rate, temp)
    t_ref, t_scale = float(np.mean(temp)), float(np.ptp(temp) / 2 or 1.0)
    r_scale = float(np.max(np.abs(rate)) or 1.0)
    u, v = _scaled(temp, rate, t_ref, t_scale, r_scale)
    Z = np.column_stack([v**i * u**j for i in range(3) for j in range(3)])
    return fit(X, k, se, Z, D_NAMES, D_UNITS)


# ---------------------------------------------------------------------------------------------
# compensation comparison (leave one temperature out)
# ---------------------------------------------------------------------------------------------


class Compensator:
    """Predicts V(Ω, T) from a fitted model and inverts it for Ω."""

    def __init__(self, kind: str, tab: DwellTable):
        if kind not in ("none", "temperature", "rate", "combined"):
            raise ValueError(kind)
        self.kind = kind
        self.res = fit(self._design(tab.temp, tab.rate), tab.v, tab.se, None, scale_by_chi2=False)

    def _design(self, t, r):
        if self.kind == "none":
            return np.column_stack([np.ones_like(r), r])
        if self.kind == "temperature":
            return np.column_stack([np.ones_like(t), t, t * t, r, r * t, r * t * t])
        if self.kind == "rate":
            return np.column_stack([np.ones_like(r), r, r * r, r**3])
        return combined_design(t, r)

    def predict(self, t, r) -> np.ndarray:
        return self._design(np.asarray(t, float), np.asarray(r, float)) @ self.res.coef

    def invert(self, v: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Ω such that predict(T, Ω) = V (Newton iterations from the linear estimate)."""
        omega = np.zeros_like(v)
        for _ in range(8):
            f = self.predict(t, omega) - v
            h = 1e-3
            df = (self.predict(t, omega + h) - self.predict(t, omega - h)) / (2 * h)
            omega = omega - f / df
        return omega


METHODS = [
    ("none", "no compensation (one scale factor and bias)"),
    ("temperature", "T-only k(T), eq. (12)"),
    ("rate", "Ω-only k(Ω), eq. (11)"),
    ("combined", "combined k(Ω,T), eq. (13)"),
]


def compare_compensation(tab: DwellTable) -> list[dict]:
    """Leave-one-temperature-out rate error of each compensation method."""
    rows = []
    setpoints = np.unique(tab.sp)
    for kind, label in METHODS:
        errs, rel = [], []
        for sp in setpoints:
            train, test = tab.sp != sp, tab.sp == sp
            if train.sum() < 15 or len(np.unique(tab.sp[train])) < 3:
                continue
            comp = Compensator(kind, tab.subset(train))
            est = comp.invert(tab.v[test], tab.temp[test])
            e = est - tab.rate[test]
            errs.append(e)
            nz = tab.rate[test] != 0
            rel.append(100 * e[nz] / np.abs(tab.rate[test][nz]))
        if not errs:
            continue
        e = np.concatenate(errs)
        r = np.concatenate(rel)
        rows.append(
            {
                "method": kind,
                "label": label,
                "rms_dps": float(np.sqrt(np.mean(e**2))),
                "max_dps": float(np.max(np.abs(e))),
                "rms_pct": float(np.sqrt(np.mean(r**2))),
                "max_pct": float(np.max(np.abs(r))),
                "n": len(e),
            }
        )
    return rows


# ---------------------------------------------------------------------------------------------
# IEEE 1431-style figures
# ---------------------------------------------------------------------------------------------


def ieee_figures(tab: DwellTable) -> list[dict]:
    rows = []
    for sp in np.unique(tab.sp):
        m = tab.sp == sp
        r, v, se = tab.rate[m], tab.v[m], tab.se[m]
        if np.count_nonzero(r) < 3:
            continue
        lin = fit(np.column_stack([np.ones_like(r), r]), v, se)
        k = float(lin.coef[1])
        fs_out = k * float(np.max(np.abs(r)))
        nonlin_ppm = float(np.max(np.abs(lin.residuals)) / abs(fs_out) * 1e6)
        pos, neg = r > 0, r < 0
        kp = (
            fit(
                np.column_stack([np.ones(pos.sum() + 1), np.append(r[pos], 0)]),
                np.append(v[pos], v[r == 0].mean() if (r == 0).any() else lin.coef[0]),
                None,
            ).coef[1]
            if pos.sum() > 1
            else np.nan
        )
        kn = (
            fit(
                np.column_stack([np.ones(neg.sum() + 1), np.append(r[neg], 0)]),
                np.append(v[neg], v[r == 0].mean() if (r == 0).any() else lin.coef[0]),
                None,
            ).coef[1]
            if neg.sum() > 1
            else np.nan
        )
        rows.append(
            {
                "setpoint_c": float(sp),
                "temp_c": float(np.mean(tab.temp[m])),
                "scale_factor_mv_per_dps": k,
                "scale_factor_se": float(lin.se[1]),
                "bias_mv": float(v[r == 0].mean()) if (r == 0).any() else float(lin.coef[0]),
                "bias_se_mv": float(np.sqrt(np.sum(se[r == 0] ** 2)) / (r == 0).sum())
                if (r == 0).any()
                else float(lin.se[0]),
                "nonlinearity_ppm_fs": nonlin_ppm,
                "asymmetry_ppm": float((kp - kn) / ((kp + kn) / 2) * 1e6),
            }
        )
    _temperature_sensitivity(rows)
    return rows


def _temperature_sensitivity(rows: list[dict]) -> None:
    """Per temperature, the local (dK/dT)/K in ppm/°C: from the quadratic K(T) through the per-temperature
    scale factors with three or more temperatures, from their straight line with two (the same in every row;
    ``temperature_sensitivity_basis`` says which; the line's slope is over the mean K)."""
    if len(rows) < 2:
        return
    t = np.array([x["temp_c"] for x in rows])
    k = np.array([x["scale_factor_mv_per_dps"] for x in rows])
    degree = 2 if len(rows) >= 3 else 1
    coef = np.polyfit(t, k, degree)
    slope = np.polyval(np.polyder(coef), t)
    norm = np.polyval(coef, t) if degree == 2 else np.full_like(t, np.mean(k))  # a line: one figure, over the mean K
    for x, s, kk in zip(rows, slope, norm, strict=True):
        x["temperature_sensitivity_ppm_per_c"] = float(s / kk * 1e6)
        x["temperature_sensitivity_basis"] = (
            "quadratic K(T), local slope" if degree == 2 else "line through two temperatures"
        )
