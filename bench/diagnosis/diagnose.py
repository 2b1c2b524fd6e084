"""`bench diagnose`: locate a mismatch between the model and a recording, name it, model it.

Order of work (docs/effects.md):
1. prepare the recording (settled samples, context, 10-s blocks);
2. test the noise spectrum against white noise (model-free, within dwells);
3. calibrate the baseline (the paper's model, or a given sim model) and locate its residuals;
4. forward-select effects from the library by BIC and held-out error, noting confounded pairs;
5. test correlated bias noise against the chosen deterministic model;
6. locate again: what remains significant is reported as unexplained.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.analysis.dwells import dwells_from_recording
from bench.analysis.pipeline import data_sufficiency
from bench.config.simconfig import load_sim_config
from bench.core.errors import InputError, Place
from bench.data.fixture import ALL, duts_recording
from bench.data.recording import Recording, split_by_dut
from bench.diagnosis.data import DiagnosisData, prepare
from bench.diagnosis.gls import HOUR_S
from bench.diagnosis.locate import bin_variables, locate, where_text
from bench.diagnosis.noise import (
    Z_CRIT,
    NoiseModel,
    block_innovations,
    fit_noise,
    m_grid_for,
    pooled_avar,
    quantisation_allowance,
    test_lengths,
    white_ratio_test,
)
from bench.diagnosis.selection import (
    CONFOUND_MARGIN,
    DELTA_BIC,
    DETERMINISTIC,
    MATERIAL_GAIN,
    Candidate,
    Confounded,
    Fit,
    Problem,
    amplitude_names,
    effect_block_cols,
    eliminate,
    forward_select,
    gyro_from_baseline,
    make_candidate,
    rms,
    shape_uncertainty,
    swap_and_confound,
    verdict,
)
from bench.diagnosis.userterms import add_user_terms
from bench.physics.effects import EFFECTS

WARM_EXCLUDE_S = 1200.0  # dwells this soon after power-on are left out of the noise test

SEPARATING_CHANGE = {
    frozenset(
        {"bias_temperature", "time_drift"}
    ): "Visit the temperatures in a non-monotonic order (e.g. −20, 50, 0, 30, 10, 40, 20, −10 °C) or repeat the "
    "first temperature at the end, so that temperature and campaign time no longer rise together.",
    frozenset(
        {"temperature_high_order", "time_drift"}
    ): "Visit the temperatures in a non-monotonic order or repeat one at the end, so that temperature and "
    "campaign time no longer rise together.",
    frozenset(
        {"thermal_hysteresis", "time_drift"}
    ): "Interleave heating and cooling visits (up, down, up again) so that the thermal branch is not tied to "
    "campaign time.",
    frozenset(
        {"thermal_hysteresis", "bias_temperature"}
    ): "Visit each temperature on both branches (an up-and-down ladder) so that branch and temperature vary "
    "independently.",
    frozenset(
        {"warmup_transient", "temperature_rate_bias"}
    ): "Separate power-on from temperature change: power the DUT before a short soak (soak.power_dut), so that "
    "dT/dt occurs away from power-on (procedures/paper-2014-separating.yaml).",
    frozenset(
        {"warmup_transient", "thermal_lag"}
    ): "Power the DUT before a short soak (soak.power_dut), so that the sense element's lag shows in dT/dt away from "
    "power-on, and start sweeps at zero rate or alternate their direction, so the transient after power-on meets "
    "both signs and all sizes of rate (procedures/paper-2014-separating.yaml).",
    frozenset(
        {"thermal_lag", "temperature_rate_bias"}
    ): "Sweep in both directions (alternate between temperatures) so the early, transient dwells cover both signs "
    "of rate; the lag is odd in rate, a dT/dt bias is not.",
    frozenset(
        {"saturation", "rate_high_order"}
    ): "Add dwells near full scale at several temperatures, and beyond the calibrated range if the table allows, so "
    "compression tied to the output voltage separates from a pure rate polynomial.",
    frozenset(
        {"warmup_transient", "time_drift"}
    ): "Repeat dwells late in a power-on at the start's rate, so a transient after power-on separates from slow drift.",
    frozenset(
        {"warmup_transient", "bias_temperature"}
    ): "Power the DUT before the soak, so the warm-up is over before the sweep, and visit the temperatures in a "
    "non-monotonic order, so that a bias changing from stage to stage is not also changing with campaign time.",
    frozenset(
        {"step_change", "bias_temperature"}
    ): "Visit the temperatures in a non-monotonic order or repeat one at the end: a step in campaign time then no "
    "longer lines up with a temperature boundary.",
    frozenset(
        {"step_change", "time_drift"}
    ): "Repeat the first temperature at the end of the campaign, so an abrupt change and a slow drift predict "
    "different values there.",
}


def separating_change(a: str, b: str) -> str:
    return SEPARATING_CHANGE.get(
        frozenset({a, b}), f"Vary what {a} and {b} depend on independently in the procedure (see docs/effects.md)."
    )


def _separating(group: list[str]) -> list[dict]:
    first = group[0]
    return [{"effects": [first, other], "procedure_change": separating_change(first, other)} for other in group[1:]]


def _noise_analysis(data: DiagnosisData, select: np.ndarray | None):
    grid = m_grid_for(data.rate_hz)
    avar, count = pooled_avar(data.v, data.dwell, m_grid=grid, select=select)
    step = np.abs(np.diff(data.v))
    step = step[step > 1e-3]  # the CSV's 4 decimals: smaller differences are rounding, not the ADC
    lsb = float(step.min()) if len(step) else 0.0  # the ADC step: the smallest change of a quantised output
    test = white_ratio_test(avar, count, grid, test_lengths(data.rate_hz), lsb_mv=lsb)
    test["lsb_mv"] = lsb
    test["ratios"] = {m: dict(v, tau_s=m / data.rate_hz) for m, v in test["ratios"].items()}
    return avar, count, test


def _with_quantisation(noise: NoiseModel, data: DiagnosisData, lsb_mv: float) -> NoiseModel:
    """The noise model plus the ADC step's error when the noise does not dither it: that error follows
    the slow signal, so it does not average down within a dwell (a Gauss–Markov term of about a dwell's
    length, variance q²/12 scaled by the dither factor). Nil for a DUT noisier than about half a step."""
    q2 = quantisation_allowance(data.white_sigma_mv, lsb_mv) / 2.0
    if q2 <= 1e-6 * data.white_sigma_mv**2:
        return noise
    dwell_s = float(np.median(np.bincount(data.dwell))) / data.rate_hz
    terms = noise.bank or (((noise.bi_sigma_mv, noise.bi_tau_s),) if noise.correlated else ())
    return replace(noise, bank=terms + ((float(np.sqrt(q2)), dwell_s),))


def _fixed_terms(problem: Problem, model: dict | None) -> list[Candidate]:
    """A given sim model's effects, as terms always in the baseline (amplitudes refitted, shapes as given).

    The form is the first whose amplitudes cover every amplitude the model sets."""
    out = []
    for name, params in ((model or {}).get("gyro", {}).get("effects") or {}).items():
        eff = EFFECTS[name]
        if eff.columns is None:
            continue
        given = {k for k, v in params.items() if v and any(p.name == k and p.linear for p in eff.params)}
        for form in eff.forms:
            shape = {**form.fixed, **{s: float(params.get(s, eff.defaults().get(s, 0.0))) for s in form.shapes}}
            cols = effect_block_cols(problem, name, shape)
            names = amplitude_names(form, cols)
            if not given <= set(names):
                continue
            c = make_candidate(name, form, tuple(a for a in names if a in given), shape, cols)
            if c is not None:
                out.append(c)
            break
    return out


def require_determined_baseline(rec: Recording, dut: int | None = None) -> None:
    """Refuse (InputError, exit 2) a recording whose design cannot determine the baseline model.

    The checks are `bench fit`'s (`data_sufficiency`): a diagnosis on an undetermined baseline would
    print meaningless d_ij and claim (or deny) mismatches it cannot support."""
    duts = rec.duts()
    which = duts[0] if dut is None and duts else dut
    if which not in duts:
        return  # prepare() names the missing DUT
    stats = [s for s in dwells_from_recording(rec) if s.dut == which]
    problems = data_sufficiency(stats) if stats else ["no complete dwell of that DUT"]
    if problems:
        raise InputError(
            Place(rec.source),
            None,
            "; ".join(problems),
            "a recording that determines the baseline model (the checks of `bench fit`: "
            "at least 3 temperatures, at least 3 distinct rates in each direction)",
            "the baseline d_ij cannot be determined from this design, so nothing is diagnosed",
        )


def diagnose_recording(rec: Recording, model: dict | None = None, dut: int | None = None) -> dict:
    """Diagnose one DUT of a recording; returns the JSON-ready result and what the plots need.

    Refuses a recording that cannot determine the baseline (`require_determined_baseline`)."""
    require_determined_baseline(rec, dut)
    data = prepare(rec, dut)
    problem = Problem.build(data)
    fs = data.rate_hz

    # 2. noise spectrum, model-free
    first_since = np.full(data.dwell.max() + 1, np.inf)
    np.minimum.at(first_since, data.dwell, data.since_power)
    select = first_since >= WARM_EXCLUDE_S
    if select.sum() < 10:
        select = None
    avar, count, noise_test = _noise_analysis(data, select)
    white = NoiseModel(data.white_sigma_mv, dt_s=1.0 / fs)
    correlated = noise_test["z"] > Z_CRIT
    noise = fit_noise(avar, count, 1.0 / fs, m_grid_for(fs)) if correlated else white
    white, noise = (_with_quantisation(x, data, noise_test["lsb_mv"]) for x in (white, noise))
    problem.set_noise(noise)  # the one noise model every likelihood below is computed under

    # 3. baseline
    base0 = problem.fit([], with_cv=False)
    problem.gyro = gyro_from_baseline(base0.coef, data.white_sigma_mv)
    given = set((model or {}).get("gyro", {}).get("effects") or {})
    problem.fixed = _fixed_terms(problem, model)
    base = problem.fit([], with_cov=True)
    problem.gyro = gyro_from_baseline(base.coef, data.white_sigma_mv)
    bins = bin_variables(data)
    located_before = locate(base.resid, data, noise, noise_test if "bias_instability" not in given else None, bins)

    # 4. deterministic effects, under the noise model (its walk profiled in every fit)
    pool = [e for e in DETERMINISTIC if e not in given]
    supported, steps, rivals = _select_with_walk(problem, pool)
    supported, groups = swap_and_confound(problem, supported, rivals)
    walk = _walk_test(problem, supported)  # the noise model's walk, with every supported term in
    final = problem.fit(supported, with_cov=True)
    terms, _ = eliminate(problem, supported, claims=True)  # what is claimed: supported and material
    immaterial = [_immaterial(problem, c, supported, final) for c in supported if all(c is not t for t in terms)]
    groups = [g for g in groups if any(t.effect == g.effects[0] for t in terms)]
    findings = []
    for c in terms:
        others = [t for t in supported if t is not c]
        without = problem.fit(others)
        findings.append(_finding(problem, c, supported, final, without, located_before))

    # 5. correlated bias noise: the noise model's own terms, reported when the likelihood needs them
    noise_finding = None
    if "bias_instability" not in given:
        if correlated:
            noise_finding = _noise_finding(problem, data, final, noise, select, located_before, fs)
        if walk["named"]:
            noise_finding = _with_walk(noise_finding, problem, final, walk, located_before)
        if noise_finding is not None:
            findings.append(noise_finding)
    findings.sort(key=lambda f: f["heldout_rms_before"] - f["heldout_rms_after"], reverse=True)

    # 6. what is left
    after_noise = noise if noise_finding is not None or "bias_instability" in given else white
    claimed = problem.fit(terms, with_cv=False) if len(terms) < len(supported) else final
    located_after = locate(
        claimed.resid,
        data,
        after_noise,
        None if (noise_finding is not None or "bias_instability" in given) else noise_test,
        bins,
    )
    unexplained = [r for r in located_after if r["significant"]]

    baseline = _baseline_summary(problem, data, base, model)
    result = {
        "mismatch": bool(findings or unexplained),
        "source": data.source,
        "dut": data.dut,
        "baseline": baseline,
        "findings": [{k: v for k, v in f.items() if not k.startswith("_")} for f in findings],
        "confounded": [list(g.effects) for g in groups],
        "confounded_weights": [
            {
                "effects": list(g.effects),
                "bic": [float(b) for b in g.bic],
                "weights": dict(zip(g.effects, g.weights, strict=True)),
            }
            for g in groups
        ],
        "separating_changes": [s for g in groups for s in _separating(g.effects)],
        "alternatives": [alternative_text(g) for g in groups],
        "below_materiality": immaterial,
        "unexplained": {
            "present": bool(unexplained),
            "note": (
                "nothing in the effect library explains these; shown where they are, nothing claimed"
                if unexplained
                else "nothing significant is left"
            ),
            "where": [
                {
                    "variable": r["variable"],
                    "where": where_text(r),
                    "p_adjusted": r["p_adjusted"],
                    "size_mv": r["size_mv"],
                    "range": r["range"],
                }
                for r in unexplained
            ],
        },
        "augmented": {
            "d": np.asarray(final.coef[:9]).reshape(3, 3).tolist(),
            "v0_mv": float(final.coef[9]),
            "note": "baseline coefficients refitted jointly with the findings (what --save-model writes)",
        },
        "located": [_located_public(r) for r in located_before],
        "walk_check": walk,
        "model_selection": [
            {
                "step": i + 1,
                "chosen": s.chosen.effect,
                "form": s.chosen.form,
                "delta_bic": s.delta_bic,
                "heldout_gain": s.z,
                "dropped": s.dropped,
                "passing": [
                    {"effect": c.effect, "form": c.form, "delta_bic": db, "heldout_gain": z} for c, db, z in s.qualified
                ],
            }
            for i, s in enumerate(steps)
        ],
        "thresholds": {
            "delta_bic": DELTA_BIC,
            "material_gain": MATERIAL_GAIN,
            "confound_margin": CONFOUND_MARGIN,
            "alpha": 0.01,
            "noise_z": Z_CRIT,
        },
    }
    plot = {
        "data": data,
        "problem": problem,
        "base": base,
        "final": final,
        "bins": bins,
        "findings": findings,
        "terms": terms,
        "located_before": located_before,
        "located_after": located_after,
        "avar": avar,
        "avar_count": count,
        "avar_m": m_grid_for(fs),
        "noise": noise,
        "white": white,
    }
    # add_user_terms: °/s beside mV, where texts with units, the summary
    return add_user_terms({"json": result, "augmented_sim_config": augmented_sim_config(result, model), "_plot": plot})


def _located_public(r: dict) -> dict:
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


def _param_table(problem: Problem, c: Candidate, final: Fit, terms: list[Candidate], others: list[Candidate]) -> dict:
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


def _finding(
    problem: Problem, c: Candidate, terms: list[Candidate], final: Fit, without: Fit, located: list[dict]
) -> dict:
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
        "located": _located_public(row),
        "physics": EFFECTS[c.effect].physics,
        "params": _param_table(problem, c, final, terms, others),
        "rms_before": rms(without.resid, w),
        "rms_after": rms(final.resid, w),
        "heldout_rms_before": rms(without.cv_resid, problem.heldout_w[0]),
        "heldout_rms_after": rms(final.cv_resid, problem.heldout_w[0]),
        "heldout_gain": min(problem.heldout_gains(without, final)),
        "delta_bic": float(final.bic - without.bic),
        "_candidate": c,
    }


def _noise_finding(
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
        "located": _located_public(row),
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


WALK_ROUNDS = 3  # the walk and the findings estimated in turn; they agree within a factor 1.5 after two here


def _select_with_walk(problem: Problem, pool: list[str]):
    """The deterministic findings under the noise model's random walk. Every fit maximises its own
    walk (``Problem.fit``), so every decision compares models each with its walk, in one likelihood;
    the screening of shapes and forms uses one walk at a time, which the selected model's own then
    replaces, until it no longer changes (a factor 1.5 in variance is within its own uncertainty);
    the best of the selected models by BIC is kept.
    The first screening is without a walk: a deterministic drift is a mean, and its shape is found
    before any walk can take it for a wander (a walk the model does not need then goes back to 0)."""
    lam = 0.0
    found = []
    for _ in range(WALK_ROUNDS):
        problem.set_walk(lam)
        terms, steps, rivals = forward_select(problem, pool)
        fit = problem.fit(terms, with_cv=False)
        found.append((fit.bic, lam, terms, steps, rivals))
        new = fit.walk
        if new == lam or (lam > 0 and new > 0 and abs(np.log(new / lam)) < np.log(1.5)):
            break
        lam = new
    # the rounds are steps towards one maximum of one likelihood: of the models they selected, the
    # best by that likelihood (each with its own walk) is the answer, not merely the last
    _, lam, terms, steps, rivals = min(found, key=lambda x: x[0])
    problem.set_walk(lam)
    return terms, steps, rivals


def _immaterial(problem: Problem, c: Candidate, terms: list[Candidate], final: Fit) -> dict:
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


def _walk_test(problem: Problem, terms: list[Candidate]) -> dict:
    """The noise model's random walk, with every supported term in: named when the likelihood needs it
    against independent dwell offsets (a nugget: a deterministic leftover at single dwells), the walk
    continuing through the stands between power-ons as the physics does."""
    fit = problem.fit(terms, with_cv=False)
    problem.set_walk(fit.walk)  # the screening walk of what follows is the final model's own
    lam, delta = problem.estimate_walk(terms, per_power_on=False)
    k = float(np.sqrt(max(fit.walk, 0.0)))
    return {
        "replaced": [],
        "confounded": [],
        "named": bool(fit.walk > 0 and lam > 0 and delta < DELTA_BIC),
        "walk_mv_per_sqrt_h": k,
        "delta_bic": delta,
        "note": "the random walk is part of the noise model: its variance is fitted with every model, and it "
        "never replaces a deterministic finding",
    }


def _with_walk(noise_finding: dict | None, problem: Problem, final: Fit, walk: dict, located) -> dict:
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
        "located": _located_public(row),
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


def alternative_text(g: Confounded) -> str:
    """A confounded set in words: the modelled effect, the rivals with their BIC weights, and the procedure
    change that would separate them."""
    others = ", ".join(f"{e} (weight {w:.2f})" for e, w in zip(g.effects[1:], g.weights[1:], strict=True))
    return (
        f"{g.effects[0]} (weight {g.weights[0]:.2f}) was modelled; {others} fit{'s' if len(g.effects) == 2 else ''} "
        f"this recording equally well (within {CONFOUND_MARGIN:g} in BIC; confounded on its design): "
        f"{_separating(g.effects)[0]['procedure_change']}"
    )


def _least_squares_resid(problem: Problem) -> np.ndarray:
    """The paper model's block residuals by least squares with no walk: the R² the paper and the R² design
    target mean. The baseline's own fit maximises its walk, whose realisation is noise, not model error."""
    X, y = problem.design([]), problem.target([])
    zw = problem.cov.within(X)
    norms = np.linalg.norm(zw, axis=0)
    norms[norms == 0] = 1.0
    lik = problem.cov.profile(zw / norms, problem.cov.within(y), walk=0.0)
    return y - X @ (lik.beta / norms)


def _baseline_summary(problem: Problem, data: DiagnosisData, base: Fit, model: dict | None) -> dict:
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


def augmented_sim_config(result: dict, model: dict | None) -> dict:
    """A sim config with the calibrated baseline and the found effects (for `bench run --sim-config`)."""
    cfg = {k: v for k, v in (model or {}).items() if k not in ("gyro", "faults")}
    base = result["baseline"]
    effects = dict((model or {}).get("gyro", {}).get("effects") or {})
    for f in result["findings"]:
        names = {q.name for q in EFFECTS[f["effect"]].params}
        params = {name: float(p["value"]) for name, p in f["params"].items() if name in names}
        per_power_on = [p["value"] for name, p in f["params"].items() if name.startswith("initial_offset_c[")]
        if per_power_on and "initial_offset_c" in names:
            params["initial_offset_c"] = float(np.mean(per_power_on))
        effects[f["effect"]] = params
    cfg["seed"] = int(cfg.get("seed", 1))
    joint = result["augmented"]
    cfg["gyro"] = {"d": joint["d"], "v0_mv": joint["v0_mv"], "noise_mv": round(float(base["white_noise_mv"]), 4)}
    if effects:
        cfg["gyro"]["effects"] = effects
    return cfg


def load_model(path: str | Path) -> dict:
    """A sim config (the baseline physics for ``--model``) as a plain mapping."""
    return load_sim_config(path).to_dict()


def save_model_text(result: dict, source: str) -> str:
    """The ``--save-model`` file: the augmented sim config, and in its header which alternatives fit
    the recording equally well (so whoever runs it knows what it could not tell apart)."""
    import yaml  # lazy: start-up time (with the rest of diagnose_path's inputs)

    head = [
        "# Sim config written by `bench diagnose` from " + source + ":",
        "# the calibrated baseline plus every effect it found (docs/effects.md).",
    ]
    for line in result["json"].get("alternatives") or []:
        head.append("# " + line)
    return "\n".join(head) + "\n" + yaml.safe_dump(result["augmented_sim_config"], sort_keys=False)


def diagnose_path(path: str | Path, model: str | Path | None = None, dut: int | str | None = None) -> dict | list[dict]:
    """Diagnose a run store or recording CSV against the paper model or the sim config ``model``.

    ``dut``: a channel or serial (None: the only DUT; several are refused, exit 2), or ``"all"`` for a list
    of every DUT's result. The input is read once (`bench.data.fixture.duts_recording`) and split by DUT once."""
    model_dict = load_model(model) if model is not None else None
    rec, slots = duts_recording(path, dut)
    parts = split_by_dut(rec, [s.channel for s in slots])
    results = [diagnose_recording(parts[s.channel], model_dict, s.channel) for s in slots]
    return results if dut == ALL else results[0]
