"""The diagnosis' JSON parts: each finding with its parameter table, the noise model's bias_instability,
the terms below materiality and the baseline's summary (docs/effects.md)."""

from __future__ import annotations

import numpy as np

from bench.diagnosis.data import DiagnosisData
from bench.diagnosis.gls import HOUR_S
from bench.diagnosis.locate import where_text
from bench.diagnosis.noise import (
    NoiseModel,
    block_innovations,
    fit_noise,
    m_grid_for,
    pooled_avar,
)
from bench.diagnosis.selection import (
    DELTA_BIC,
    MATERIAL_GAIN,
    Candidate,
    Fit,
    Problem,
    rms,
    shape_uncertainty,
    verdict,
)
from bench.physics.effects import EFFECTS


def located_public(r: dict) -> dict:
    """A located row as the JSON gives it: its public fields and its where text."""
    return {
        k: r[k]
        for k in (
            "variable",
            "description",
            "p",
            "p_adjusted",
            "significant",
            "worst_bin",
            "range",
            "size_mv",
            "se_mv",
            "z",
            "bins",
        )
        if k in r
    } | {"where": where_text(r)}


def param_table(problem: Problem, c: Candidate, final: Fit, terms: list[Candidate], others: list[Candidate]) -> dict:
    """The fitted parameters of ``c`` in the final model, with standard errors and units."""
    eff = EFFECTS[c.effect]
    form = eff.form(c.form)
    cols = problem.columns_of(terms, c)
    coef = final.coef[cols]
    cov = final.cov[cols, cols]
    se = np.sqrt(np.diag(cov))
    out = {}
    if eff.report is not None:
        for name, (v, s) in eff.report(coef, cov, c.params).items():
            out[name] = {"value": v, "se": s, "unit": eff.unit(name)}
    else:
        for name, v, s in zip(c.params, coef, se, strict=True):
            out[name] = {"value": float(v), "se": float(s), "unit": eff.unit(name.split("[")[0])}
        for a in form.amplitudes:
            if not a.endswith("[*]") and a not in c.params:
                out[a] = {"value": 0.0, "se": None, "unit": eff.unit(a), "note": "not significant; fixed at 0"}
    if form.shapes:
        su = shape_uncertainty(problem, c, others, final)
        for name in form.shapes:
            out[name] = {"value": float(c.shape[name]), "se": su.get(name), "unit": eff.unit(name)}
    for name, v in form.fixed.items():
        if any(p.name == name for p in eff.params):
            out[name] = {
                "value": float(v),
                "se": None,
                "unit": eff.unit(name),
                "note": f"fixed by the form ({form.name})",
            }
    return out


def finding_of(
    problem: Problem, c: Candidate, terms: list[Candidate], final: Fit, without: Fit, located: list[dict]
) -> dict:
    """The finding ``c`` in the final model: where it is, its parameters, and what it gains (in and held out)."""
    others = [t for t in terms if t is not c]
    var = EFFECTS[c.effect].variable
    row = next((r for r in located if r["variable"] == var), None)
    if row is None:
        row = located[0]
    w = problem.w
    return {
        "effect": c.effect,
        "form": c.form,
        "where": where_text(row),
        "located": located_public(row),
        "physics": EFFECTS[c.effect].physics,
        "params": param_table(problem, c, final, terms, others),
        "rms_before": rms(without.resid, w),
        "rms_after": rms(final.resid, w),
        "heldout_rms_before": rms(without.cv_resid, problem.heldout_w[0]),
        "heldout_rms_after": rms(final.cv_resid, problem.heldout_w[0]),
        "heldout_gain": min(gains) if (gains := problem.heldout_gains(without, final)) else None,
        "delta_bic": float(final.bic - without.bic),
        "_candidate": c,
    }


def noise_finding_of(
    problem: Problem, data: DiagnosisData, final: Fit, noise: NoiseModel, select, located, fs
) -> dict | None:
    """bias_instability: correlated noise fitted to the Allan variance; its gain is one-step prediction."""
    w = problem.w
    nu, s = block_innovations(final.resid, data.block_dwell, data.block_n, noise)
    white_var = float(np.sum(w * final.resid**2) / np.sum(w)) * np.mean(data.block_n) / data.block_n
    ll_white = -0.5 * float(np.sum(np.log(2 * np.pi * white_var) + final.resid**2 / white_var))
    ll_gm = -0.5 * float(np.sum(np.log(2 * np.pi * s) + nu**2 / s))
    n = data.n_blocks
    delta_bic = -2 * (ll_gm - ll_white) + 2 * np.log(n)
    # held out: noise fitted on the other folds' dwells, applied to the held-out prediction errors
    cv_nu = np.empty(n)
    n_dw = data.dwell.max() + 1
    fold_of_dwell = np.arange(n_dw) % 5
    for f in range(5):
        train = fold_of_dwell != f
        sel = train & select if select is not None else train
        av, ct = pooled_avar(data.v, data.dwell, m_grid=m_grid_for(fs), select=sel)
        nm = fit_noise(av, ct, 1.0 / fs, m_grid_for(fs))
        test = problem.folds == f
        nu_f, _ = block_innovations(final.resid[test], data.block_dwell[test], data.block_n[test], nm)
        cv_nu[test] = nu_f
    z, _ = problem.heldout_gain(final.resid, cv_nu)
    if not (delta_bic < DELTA_BIC and z > 0):
        return None
    row = next((r for r in located if r["variable"] == "noise_spectrum"), located[0])
    return {
        "effect": "bias_instability",
        "form": "flicker bank" if noise.bank else "Gauss–Markov",
        "where": where_text(row),
        "located": located_public(row),
        "physics": EFFECTS["bias_instability"].physics,
        "params": {
            "sigma_mv": {"value": noise.bi_sigma_mv, "se": None, "unit": "mV"},
            "tau_s": {"value": noise.bi_tau_s, "se": None, "unit": "s"},
            "white_noise_mv": {"value": noise.white_mv, "se": None, "unit": "mV"},
        },
        "rms_before": rms(final.resid, w),
        "rms_after": rms(nu, w),
        "heldout_rms_before": rms(final.resid, w),
        "heldout_rms_after": rms(cv_nu, w),
        "delta_bic": float(delta_bic),
    }


def immaterial_of(problem: Problem, c: Candidate, terms: list[Candidate], final: Fit) -> dict:
    """A term the likelihood supports but too small to claim (docs/effects.md, "Materiality")."""
    without = problem.fit([t for t in terms if t is not c])
    v = verdict(problem, c, without, final)
    return {
        "effect": c.effect,
        "form": c.form,
        "delta_bic": float(v.delta_bic),
        "heldout_gain": float(min(v.gains)) if v.gains else 0.0,
        "largest_in_dwell_noise": float(v.size),
        "note": f"supported by the likelihood, but it improves the held-out prediction by less than "
        f"{100 * MATERIAL_GAIN:g} % or changes no block by a dwell mean's noise: not claimed",
    }


def with_walk(noise_finding: dict | None, problem: Problem, final: Fit, walk: dict, located) -> dict:
    """bias_instability with the noise model's random walk (and its within-dwell terms, when named)."""
    q = walk["walk_mv_per_sqrt_h"]
    span_s = float(np.ptp(problem.data.block_ctx().t_s)) or HOUR_S
    tau_s = 10.0 * span_s  # the sim config's Gauss–Markov noise with a correlation time far beyond the campaign
    sigma = q * np.sqrt(tau_s / HOUR_S / 2.0)
    walk_params = {"random_walk_mv_per_sqrt_h": {"value": q, "se": None, "unit": "mV/√h"}}
    if noise_finding is not None:
        noise_finding["params"].update(walk_params)
        noise_finding["form"] = "Gauss–Markov + random walk"
        noise_finding["delta_bic"] = float(noise_finding["delta_bic"] + walk["delta_bic"])
        return noise_finding
    row = next((r for r in located if r["variable"] == "campaign_time"), located[0])
    white = problem.dwell_mean(final.resid)
    return {
        "effect": "bias_instability",
        "form": "random walk",
        "where": where_text(row),
        "located": located_public(row),
        "physics": EFFECTS["bias_instability"].physics,
        "params": {
            **walk_params,
            "sigma_mv": {"value": float(sigma), "se": None, "unit": "mV"},
            "tau_s": {"value": tau_s, "se": None, "unit": "s"},
        },
        "replaces": [],
        "rms_before": rms(final.resid, problem.w),
        "rms_after": rms(final.resid, problem.w),
        "heldout_rms_before": float(np.sqrt(np.mean(white**2))),
        "heldout_rms_after": float(np.sqrt(np.mean(white**2))),
        "delta_bic": walk["delta_bic"],
    }


def _least_squares_resid(problem: Problem) -> np.ndarray:
    """The paper model's block residuals by least squares with no walk: the R² the paper and the R² design
    target mean. The baseline's own fit maximises its walk, whose realisation is noise, not model error."""
    X, y = problem.design([]), problem.target([])
    zw = problem.cov.within(X)
    norms = np.linalg.norm(zw, axis=0)
    norms[norms == 0] = 1.0
    lik = problem.cov.profile(zw / norms, problem.cov.within(y), walk=0.0)
    return y - X @ (lik.beta / norms)


def baseline_summary(problem: Problem, data: DiagnosisData, base: Fit, model: dict | None) -> dict:
    w = problem.w
    y_sample_mean = float(np.mean(data.v))
    ss_tot = float(np.sum((data.v - y_sample_mean) ** 2))
    within = float(np.sum((data.v - data.block_of(problem.y)) ** 2))
    ss_res = float(np.sum(data.block_n * _least_squares_resid(problem) ** 2)) + within
    # dwell-level residuals relative to the reading (the output's departure from zero-rate)
    g = data.block_dwell
    n_g = np.bincount(g, weights=data.block_n)
    r_g = np.bincount(g, weights=data.block_n * base.resid) / n_g
    reading = np.abs(np.bincount(g, weights=data.block_n * problem.y) / n_g - base.coef[9])
    big = reading > 20.0
    pct = float(np.max(np.abs(r_g[big]) / reading[big]) * 100) if big.any() else 0.0
    se = np.sqrt(np.diag(base.cov)) if base.cov is not None else np.full(len(base.coef), np.nan)
    return {
        "model": "paper eq. (1) with (13): V = Σ d_ij Ω^(i+1) T^j + V0, constant V0, white noise"
        + (
            " + " + ", ".join(sorted((model or {}).get("gyro", {}).get("effects") or {}))
            if model and (model.get("gyro", {}).get("effects"))
            else ""
        ),
        "d": np.asarray(base.coef[:9]).reshape(3, 3).tolist(),
        "d_se": np.asarray(se[:9]).reshape(3, 3).tolist(),
        "v0_mv": float(base.coef[9]),
        "v0_se_mv": float(se[9]),
        "white_noise_mv": data.white_sigma_mv,
        "r2": 1.0 - ss_res / ss_tot if ss_tot > 0 else 0.0,
        "residual_rms_sample_mv": float(np.sqrt(ss_res / len(data.v))),
        "max_residual_percent_of_reading": pct,
        "rms": rms(base.resid, w),
        "heldout_rms": rms(base.cv_resid, problem.heldout_w[0]),
        "bic": float(base.bic),
        "n_samples": len(data.v),
        "n_blocks": int(data.n_blocks),
        "n_dwells": int(data.dwell.max() + 1),
        "rms_unit": "mV, RMS of 10-s block-mean residuals",
    }
