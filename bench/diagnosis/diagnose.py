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
from bench.diagnosis.advice import alternative_text, separating_pairs
from bench.diagnosis.data import DiagnosisData, prepare
from bench.diagnosis.findings import (
    baseline_summary,
    finding_of,
    immaterial_of,
    located_public,
    noise_finding_of,
    with_walk,
)
from bench.diagnosis.locate import bin_variables, locate, where_text
from bench.diagnosis.noise import (
    Z_CRIT,
    NoiseModel,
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
    Problem,
    amplitude_names,
    effect_block_cols,
    eliminate,
    gyro_from_baseline,
    make_candidate,
    swap_and_confound,
)
from bench.diagnosis.userterms import add_user_terms
from bench.diagnosis.walk import select_with_walk, walk_test
from bench.physics.effects import EFFECTS

WARM_EXCLUDE_S = 1200.0  # dwells this soon after power-on are left out of the noise test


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
    supported, steps, rivals = select_with_walk(problem, pool)
    supported, groups = swap_and_confound(problem, supported, rivals)
    walk = walk_test(problem, supported)  # the noise model's walk, with every supported term in
    final = problem.fit(supported, with_cov=True)
    terms, _ = eliminate(problem, supported, claims=True)  # what is claimed: supported and material
    immaterial = [immaterial_of(problem, c, supported, final) for c in supported if all(c is not t for t in terms)]
    groups = [g for g in groups if any(t.effect == g.effects[0] for t in terms)]
    findings = []
    for c in terms:
        others = [t for t in supported if t is not c]
        without = problem.fit(others)
        findings.append(finding_of(problem, c, supported, final, without, located_before))

    # 5. correlated bias noise: the noise model's own terms, reported when the likelihood needs them
    noise_finding = None
    if "bias_instability" not in given:
        if correlated:
            noise_finding = noise_finding_of(problem, data, final, noise, select, located_before, fs)
        if walk["named"]:
            noise_finding = with_walk(noise_finding, problem, final, walk, located_before)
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

    baseline = baseline_summary(problem, data, base, model)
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
        "separating_changes": [s for g in groups for s in separating_pairs(g.effects)],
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
        "located": [located_public(r) for r in located_before],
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
