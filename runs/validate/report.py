"""The validation's tables, findings and figures (:mod:`runs.validate` writes the numbers).

``validation.md``: the parameters of each source, the DEM's observables with their seed
scatter, one table per scene (a row per model and source, a column per observable: the
model's value and its distance to the grains), the headline (which model predicts which
scene within the scatter) and the findings, each with the numbers behind it.
``matrix.png``: the distances as a map; ``drum.png``: 𝓡(X) of every seed and of every
model (drum calibration); ``observables.png``: every value observable, the DEM's band
against each model and source.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from runs.validate.common import (ENGINE_NAMES, OBSERVABLES, SEED_AGREEMENT, Z_WITHIN, sources_of)


def model_label(model):
    """A model's name in tables and figures (its module's LABEL; the key itself for a model
    no longer registered, as in an older validation.json)."""
    from continuum import MODELS

    return MODELS[model].label if model in MODELS else model


def _models(result):
    """The models of a validation: its provenance's, else those of its matrix."""
    return list((result.get("provenance") or {}).get("models")
                or dict.fromkeys(r["model"] for r in result["matrix"]))


def _sources(result, model):
    """The sources of ``model`` in a validation: those of its matrix rows, in order."""
    got = list(dict.fromkeys(r["source"] for r in result["matrix"] if r["model"] == model))
    return got or list(sources_of(model))


def rows_of(result):
    """The matrix's rows: every model of the validation with each of its sources."""
    return [(m, s) for m in _models(result) for s in _sources(result, m)]


def reference_model():
    """The model the findings hold the others against: the continuum's default."""
    from continuum import DEFAULT_MODEL

    return DEFAULT_MODEL


def _f(v, spec=".3g"):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def _pm(p, scale=1.0, spec=".3g"):
    if p.get("value") is None:
        return "—"
    s = f"{_f(p['value'] * scale, spec)} ± {_f((p.get('uncertainty') or 0) * scale, '.2g')}"
    if p.get("seed_sd") is not None:
        s += f" (s.d. {_f(p['seed_sd'] * scale, '.2g')})"
    return s


def cell_text(row):
    """A matrix cell: the model's value, its distance and a mark (✓ within, ✗ outside);
    a cell that is not scored says why (not steady, not measured, cannot flow, ...)."""
    if row["status"] == "not steady":
        return f"not steady ({_f(row['value'])})" if row.get("value") is not None else "not steady"
    if row["status"] != "ok":
        return row["status"]
    if row["score"] is None:
        note = row["note"] or ""
        return f"{_f(row['value'])} ({'not measured' if note.startswith('not measured') else note})"
    mark = "✓" if row["within"] else "✗"
    if row["note"] == "z >":   # a lower bound: the model still flows at the record's end
        return f"> {_f(row.get('lower'))} (z > {row['score']:+.1f} ✗)"
    what = "z" if row["note"] == "z" else "r"
    return f"{_f(row['value'])} ({what} = {row['score']:+.1f} {mark})" if what == "z" else \
        f"{_f(row['value'])} (r = {row['score']:.1f} {mark})"


def pair_score(rows):
    """(observables within, observables scored, cells in all) of one model and source on
    one scene; scored: a converged cell on a measured observable."""
    scored = [r for r in rows if r["within"] is not None]
    return sum(bool(r["within"]) for r in scored), len(scored), len(rows)


def headline(result, prediction=True):
    """Per scene, the (model, source) pairs whose every scored observable is within, among
    the predictions (``prediction``) or among the fits of the scene to itself; with every
    pair's score (:func:`pair_score`)."""
    out = {}
    for scene in ("drum", "heap", "avalanche"):
        rows = [r for r in result["matrix"] if r["scene"] == scene
                and bool(r.get("prediction", True)) == prediction]
        good, scores = [], {}
        for model, src in rows_of(result):
            rs = [r for r in rows if r["model"] == model and r["source"] == src]
            if not rs:
                continue
            within, scored, n = pair_score(rs)
            scores[f"{model_label(model)} ({src})"] = (within, scored, n)
            if scored and within == scored:
                good.append(f"{model_label(model)} ({src})")
        out[scene] = dict(within=good, scores=scores)
    return out


def _headline_lines(result):
    """The headline: predictions only; the fits apart, as consistency checks."""
    seeds = result["provenance"]["seeds"]
    if len(seeds) < 2:
        return ["- one seed: no seed scatter, no yardstick: nothing is judged"]
    lines = []
    for scene, h in headline(result).items():
        sc = h["scores"]
        best = sorted(sc.items(), key=lambda kv: (-kv[1][0] / max(kv[1][1], 1), -kv[1][1]))
        scored = sum(v[1] for v in sc.values())
        within = sum(v[0] for v in sc.values())
        text = (", ".join(h["within"]) + " within the scatter on every scored observable"
                if h["within"] else "no prediction within the scatter on every scored "
                "observable")
        detail = "; ".join(f"{k} {v[0]}/{v[1]}" for k, v in best if v[1])
        lines.append(f"- **{scene}** (predictions only): {text}; {within} of {scored} scored "
                     f"prediction cells within" + (f" ({detail})" if detail else ""))
    skipped = _not_scored(result)
    if skipped:
        lines.append("- not scored: " + "; ".join(skipped))
    fits = headline(result, prediction=False)
    parts = [f"{scene}: " + ", ".join(f"{k} {v[0]}/{v[1]}" for k, v in h["scores"].items()
                                      if v[1]) for scene, h in fits.items()
             if any(v[1] for v in h["scores"].values())]
    if parts:
        lines.append("- fits of a scene to itself (a source fitted on the scene's own runs: "
                     "consistency checks, not counted above): " + "; ".join(parts))
    return lines


def _not_scored(result):
    """The observables that are not measurements and the cells that did not converge."""
    out = [f"{name} ({st['measured_note']})" for name, st in result["dem"].items()
           if st.get("measured") is False]
    steady = sorted({f"{model_label(r['model'])} ({r['source']}) on the {r['scene']}"
                     for r in result["matrix"] if r["status"] == "not steady"})
    if steady:
        out.append("not steady: " + ", ".join(steady))
    return out


def _apart(a, b):
    """How many combined standard errors two parameters are apart (None without errors)."""
    if a.get("value") is None or b.get("value") is None:
        return None
    u = math.hypot(a.get("uncertainty") or 0.0, b.get("uncertainty") or 0.0)
    return abs(a["value"] - b["value"]) / u if u > 0 else None


def _dem_and_reference(result, name):
    """(the DEM's statistics, the reference model's value with the drum's calibration) of
    observable ``name``, or (None, None) when either is missing."""
    dem = result["dem"].get(name)
    sv = [r["value"] for r in result["matrix"] if r["observable"] == name
          and r["model"] == reference_model() and r["source"] == "drum"]
    if not dem or not dem.get("mean") or not sv or not sv[0]:
        return None, None
    return dem, sv[0]


def findings(result, by_kind):
    """Sentences, each with its numbers, on where the models and the grains part."""
    P, lines = result["parameters"], []
    d = by_kind["drum"][0]["d"]
    g = by_kind["drum"][0]["g"]
    sq, v = math.sqrt(d / g), 1 / math.sqrt(g * d)
    for key, label, scale, unit in (("gamma0", "Γ0·√(d/g)", sq, ""), ("theta_dyn", "θ_dyn", 1, "°"),
                                    ("v_d", "v_d/√(gd)", v, "")):
        a, b = P["drum"][key], P["heap"][key]
        n = _apart(a, b)
        if n is None:
            continue
        verdict_ = ("the drum and the heap do not agree: it is not one constant of the grains"
                    if n > 2 else "the drum and the heap agree within their errors")
        lines.append(f"**{label}**: drum {_pm(a, scale)}{unit}, heap {_pm(b, scale)}{unit}, "
                     f"{n:.1f} combined standard errors apart: {verdict_}.")
    ga = P["drum"].get("gamma") or {}
    if ga.get("value") is not None:
        res = [r for r in ga.get("residual_rms_per_seed") or [] if r is not None]
        per = ", ".join(_f(x * sq) for x in ga.get("per_seed") or [] if x is not None)
        lines.append(
            f"**BCRE's exchange E = γ·R·(θ − θ_n) on the avalanche**: γ·√(d/g) = {_pm(ga, sq)} "
            f"(θ_n of the drum; per seed {per}), residual {_f(np.mean(res) / d if res else None)} d "
            "in R; BCRE cannot start a flow from the pile at rest (R = 0) at all.")
    ref = model_label(reference_model())
    bend, sv = _dem_and_reference(result, "drum.bend")
    if bend is not None:
        lines.append(
            f"**The drum's interface bends {bend['mean'] / sv:.1f}× more than "
            f"θ_n + ω·X/v_up**: the DEM's dθ/dX = {_f(bend['mean'])} ± {_f(bend.get('sd'), '.2g')} "
            f"rad/m, {ref} with the drum's calibration {_f(sv)} rad/m "
            "(v_up = g/(Γ0 cos²θ_dyn) is large because Γ0 is small).")
    asym, sv = _dem_and_reference(result, "drum.asymmetry")
    if asym is not None:
        lines.append(
            f"**The drum's layer is not symmetric along the chord**: the mean 𝓡 of its uphill "
            f"part over that of its downhill part is {_f(asym['mean'])} ± "
            f"{_f(asym.get('sd'), '.2g')} in the DEM, {_f(sv)} for {ref} "
            "(every model's steady layer is even in X).")
    for model, twin in twins(result).items():
        lines.append(f"**{model_label(model)} gives {model_label(twin)}'s numbers** everywhere: "
                     "with their parameters from the same calibration the two are one model "
                     "(the review's section 4.1 relations make v_up = g/Γ and θ_n = θ_dyn); "
                     "only a separate fit of their parameters would tell them apart.")
    lines += _law_at_the_scenes(result, d, g)
    lines += _own_sources_against_reference(result)
    lines += _source_choices(result)
    lines += _fronts_finding(result, d, g)
    seen = set()
    for key, c in sorted(result["cells"].items()):
        scene, model, _ = key.split("/")
        if c["status"] != "ok" and (scene, model) not in seen:
            seen.add((scene, model))
            lines.append(f"{model_label(model)} on the {scene}: {c['status']} "
                         f"({c['message']}).")
    return lines


def layer_inertial_number(gamma0, R, theta, phi, d, g):
    """Depth-averaged I of a linear-profile layer: shear rate Γ0, thickness R, slope θ.

    P(Z) = φ·ρ·g·cos θ·(R − Z) and γ̇ = Γ0 give I(Z) = Γ0·d/√(φ g cos θ (R − Z)),
    whose mean over 0 <= Z <= R is 2·Γ0·d/√(φ·g·cos θ·R).
    """
    return 2.0 * gamma0 * d / math.sqrt(phi * g * math.cos(theta) * R)


#: the readings of the layer's inertial number (:func:`law_readings`)
READINGS = {"base": "the I at the base of the layer, Γ0·d/√(φ g cos θ 𝓡)",
            "depth_average": "the depth-averaged I of a linear profile, 2·Γ0·d/√(φ g cos θ 𝓡)",
            "bagnold_flux": "the I of the Bagnold layer of thickness 𝓡 that carries the "
                            "scene's flux q, q = (2/5)·I·√(φ g cos θ)·𝓡^(5/2)/d"}


def law_readings(law, *, gamma0, theta, R_perp, q, d, g):
    """The angle (deg) the incline's μ(I) gives a scene's layer, under each reading of its I.

    law: dict of mu_s, mu_2, I_0, phi_max; gamma0 (1/s), theta (rad: the scene's θ_dyn,
    whose cos θ enters P), R_perp (m: the grains' 𝓡), q (m²/s: the flux the layer
    carries; None skips the Bagnold reading). Returns {reading: (I, μ(I), angle in deg)}.
    The three differ by what "the layer's I" means: a linear profile's I varies with
    depth, and the Bagnold profile has the law's I at every depth but another shape.
    """
    mu_s, mu_2, I_0, phi = (law[k] for k in ("mu_s", "mu_2", "I_0", "phi_max"))
    P = phi * g * math.cos(theta)
    I = dict(base=gamma0 * d / math.sqrt(P * R_perp))
    I["depth_average"] = 2.0 * I["base"]
    if q is not None:
        I["bagnold_flux"] = q * d / (0.4 * math.sqrt(P) * R_perp ** 2.5)
    out = {}
    for k, i in I.items():
        mu = mu_s + (mu_2 - mu_s) / (1.0 + I_0 / i)
        out[k] = (i, mu, math.degrees(math.atan(mu)))
    return out


def _law_at_the_scenes(result, d, g):
    """The incline's μ(I) at the drum's and the heap's own state, under every reading of the
    layer's I, against their θ_dyn."""
    law = result["parameters"].get("incline")
    if not law or any(law[k]["value"] is None for k in ("mu_s", "mu_2", "I_0", "phi_max")):
        return []
    lawv = {k: law[k]["value"] for k in ("mu_s", "mu_2", "I_0", "phi_max")}
    geo = result.get("scene_geometry") or {}
    rows = []
    for src, obs in (("drum", "drum.R_perp_max_d"), ("heap", "heap.R_perp_mean_d")):
        p, R = result["parameters"].get(src, {}), (result["dem"].get(obs) or {}).get("mean")
        if not p or R is None or p["gamma0"]["value"] is None or p["theta_dyn"]["value"] is None:
            continue
        th = math.radians(p["theta_dyn"]["value"])
        q = (geo.get(src) or {}).get("q")
        rd = law_readings(lawv, gamma0=p["gamma0"]["value"], theta=th, R_perp=R * d, q=q, d=d, g=g)
        rows.append((src, p["theta_dyn"]["value"], p["theta_dyn"].get("seed_sd"), R, rd))
    if not rows:
        return []
    parts = []
    for src, th, sd, R, rd in rows:
        txt = ", ".join(f"{k.replace('_', ' ')} I = {v[0]:.3g} → {v[2]:.1f}°" for k, v in rd.items())
        parts.append(f"{src} (θ_dyn = {th:.1f}°" + (f", seed s.d. {sd:.2g}°" if sd else "")
                     + f", 𝓡 = {R:.3g} d): {txt}")
    holds = []
    for src, th, sd, R, rd in rows:
        tol = 2 * (sd or 0)
        ok = [k for k, v in rd.items() if abs(v[2] - th) <= tol]
        holds.append(f"{src}: within 2 seed s.d. of θ_dyn under "
                     + (", ".join(r.replace("_", " ") for r in ok) if ok else "no reading")
                     + f" of {len(rd)}")
    return ["**The incline's law at the scenes' own state, every reading of the layer's I** "
            "(" + "; ".join(f"{k.replace('_', ' ')}: {v}" for k, v in READINGS.items()) + "; "
            "q: the drum's flux through the middle of its chord ω·L²/2, the heap's feed Q): "
            + "; ".join(parts) + ". So: " + "; ".join(holds) + ". A statement that the law "
            "gives a scene's angle holds only under the readings named."]


def twins(result):
    """{model: an earlier model} for each model whose every cell has the earlier one's value
    (the same source, scene and observable): one model under two names here."""
    by = {}
    for r in result["matrix"]:
        by.setdefault(r["model"], {})[(r["source"], r["scene"], r["observable"])] = r["value"]
    out, models = {}, _models(result)
    for k, model in enumerate(models):
        if not any(v is not None for v in (by.get(model) or {}).values()):
            continue
        for other in models[:k]:
            if other not in out and by.get(model) == by.get(other):
                out[model] = other
                break
    return out


def _own_sources_against_reference(result):
    """Per scene, each model with sources of its own (its parameters from no scene it
    predicts: the μ(I) model's law from the incline) with its first source, against the
    reference model with each of its sources: observables within the scatter, and the
    median distance."""
    from continuum import MODELS

    def score(model, src, scene):
        rows = [r for r in result["matrix"] if r["scene"] == scene and r["model"] == model
                and r["source"] == src]
        if not rows or any(r["status"] != "ok" for r in rows):
            return None
        scored = [r for r in rows if r["score"] is not None]
        dist = [abs(r["score"]) / Z_WITHIN if r["note"] in ("z", "z >") else r["score"]
                for r in scored]
        return (sum(bool(r["within"]) for r in scored), len(scored),
                float(np.median(dist)) if dist else None)

    ref = reference_model()
    out = []
    for model in _models(result):
        if model not in MODELS or not MODELS[model].SOURCES or model == ref:
            continue
        own = _sources(result, model)[0]
        parts = []
        for scene in ("drum", "heap", "avalanche"):
            mu = score(model, own, scene)
            if mu is None:
                continue
            sv = {src: score(ref, src, scene) for src in _sources(result, ref)}
            text = ", ".join(f"{model_label(ref)} ({s}) {v[0]}/{v[1]}, {_f(v[2], '.2f')}"
                             for s, v in sv.items() if v is not None)
            parts.append(f"{scene}: {model_label(model)} {mu[0]}/{mu[1]} within, median "
                         f"distance {_f(mu[2], '.2f')}; {text}")
        if parts:
            runs = ", ".join(MODELS[model].SOURCE_RUNS) or own
            out.append(f"**The {model_label(model)} model (its parameters from the {runs} "
                       f"only) against {model_label(ref)}** (scored observables within the "
                       "scatter; the median of |z|/2 and r, 1 = the edge of the scatter): "
                       + "; ".join(parts) + ".")
    return out


def _source_choices(result):
    """How the verdicts of a model with several sources of its own move with the choice
    (the μ(I) model's three exchange thresholds)."""
    from continuum import MODELS

    out = []
    for model in _models(result):
        if model not in MODELS or not MODELS[model].SOURCES or len(MODELS[model].SOURCES) < 2:
            continue
        parts = []
        for src, opts in MODELS[model].SOURCES.items():
            per = []
            for scene in ("drum", "heap", "avalanche"):
                rows = [r for r in result["matrix"] if r["scene"] == scene
                        and r["model"] == model and r["source"] == src]
                if not rows:
                    continue
                w, n, _ = pair_score(rows)
                per.append(f"{scene} {w}/{n}" + (" (not steady)" if any(
                    r["status"] == "not steady" for r in rows) else ""))
            if per:
                what = ", ".join(f"{k} {v}" for k, v in opts.items())
                parts.append(f"{src} ({what}): " + ", ".join(per))
        if parts:
            out.append(f"**The {model_label(model)} model's choice of source moves its "
                       "verdicts** (scored observables within the scatter per scene): "
                       + "; ".join(parts) + ".")
    return out


def _fronts_finding(result, d, g):
    """What the threshold fronts say of the grains' avalanche, with their seed scatter."""
    dem = result["dem"]
    on, off, ts = (dem.get(f"avalanche.{k}") for k in ("onset_slowness", "stop_slowness",
                                                        "stop_time_tau"))
    if not on or on.get("mean") is None or not off or off.get("mean") is None:
        return []
    region = [x for x in (result.get("fronts") or {}).get("DEM", {})]
    txt = (f"**The grains' avalanche sets off everywhere at once and stops from the top "
           f"down**: the onset times' slowness is {on['mean']:.3g} ± {_f(on['sd'], '.2g')} τ/d "
           "(mean ± seed s.d.: the whole region within about that × its length, in τ), the "
           f"stop times' {off['mean']:.3g} ± {_f(off['sd'], '.2g')} τ/d (a stop front running "
           f"downhill at {1 / abs(off['mean']):.2g} √(g d) on average), the stop at mid-slope "
           f"at {ts['mean']:.3g} ± {_f(ts['sd'], '.2g')} τ. With {on.get('n')} seeds neither "
           "slowness is a measurement by the seed rule (an onset slowness that is zero cannot "
           "be, by that rule; the stop's seeds scatter by more than half its mean), so only "
           "the stop time is scored; thresholds of 0.5 and 2 d give the same within the "
           "scatter (table above).")
    return [txt] if region else []


def markdown(result, by_kind):
    prov = result["provenance"]
    d, g = by_kind["drum"][0]["d"], by_kind["drum"][0]["g"]
    sq, v = math.sqrt(d / g), 1 / math.sqrt(g * d)
    out = ["# Validation: the review's models against the grains", "",
           f"Made by `{prov['command']}` (suite {prov['suite_version']}): scenes "
           f"{', '.join(prov['scenes'])}, seeds {', '.join(map(str, prov['seeds']))}, "
           f"grains from the {ENGINE_NAMES[prov.get('engine', 'pymunk')]} engine. "
           "Every parameter comes from a fit to these runs; the DEM's seed scatter is the "
           f"yardstick: a value is within it when |z| <= {Z_WITHIN:g} (z = (model − DEM mean)"
           "/DEM seed s.d.), a profile when r <= 1 (r = the model's mean L1 relative "
           "distance to the seeds over the seeds' mean distance to each other).", "",
           "A cell is scored only when its model converged (the drum to a steady residual, "
           "the heap to outflow = inflow: `not steady` otherwise) and its observable is a "
           "measurement (the seeds agree: seed s.d. <= "
           f"{SEED_AGREEMENT:g} × |mean|, or a profile's seed distance <= {SEED_AGREEMENT:g}: "
           "`not measured` otherwise). A cell is a *prediction* when none of its parameters "
           "was fitted on the scene's own runs, a *fit* otherwise (the heap's cells with the "
           "heap's calibration, BCRE on the avalanche whose γ is the avalanche's); the "
           "headline counts predictions only.", "",
           "## Headline", ""]
    out += _headline_lines(result)
    out += ["", "## Parameters from the grains (mean ± standard error over seeds, seed s.d.)",
            "", "| source | Γ0·√(d/g) | θ_dyn (°) | v_d/√(gd) | γ·√(d/g) |", "|---|---|---|---|---|"]
    for src, p in result["parameters"].items():
        if "gamma0" in p:
            out.append(f"| {src} | {_pm(p['gamma0'], sq)} | {_pm(p['theta_dyn'])} | "
                       f"{_pm(p['v_d'], v)} | {_pm(p.get('gamma', {}), sq)} |")
    law = result["parameters"].get("incline")
    if law:
        rh = result["provenance"].get("rheology", {})
        out += ["", f"The μ(I) model's law, from the rough incline (`{Path(rh.get('file', '')).name}`"
                f", fit `{rh.get('fit')}`; its runs are none of the scenes it predicts): "
                + ", ".join(f"{k} = {_pm(law[k])}" for k in ("mu_s", "mu_2", "I_0", "phi_max", "a"))
                + f"; θ_s = atan μ_s = {_f(math.degrees(math.atan(law['mu_s']['value'])))}°."]
    out += ["", "## The grains (mean ± seed s.d.; profiles: the seeds' mean L1 distance)", "",
            "| observable | DEM | unit | seeds | a measurement? |", "|---|---|---|---|---|"]
    for name, st in result["dem"].items():
        val = (f"{_f(st['mean'])} ± {_f(st['sd'], '.2g')}" if st["kind"] == "value"
               else f"{_f(st['seed_distance'])}")
        m = {True: "yes", None: "—"}.get(st.get("measured"), st.get("measured_note") or "no")
        out.append(f"| {name} ({st['description']}) | {val} | {st['unit']} | {st['n']} | {m} |")
    out += _fronts_lines(result)
    for scene in ("drum", "heap", "avalanche"):
        names = [n for n, o in OBSERVABLES.items() if o[0] == scene and n in result["dem"]]
        head = ["| model (source) | " + " | ".join(n.split(".", 1)[1] for n in names)
                + " | converged |", "|---" * (len(names) + 2) + "|"]
        out += ["", f"## {scene}"]
        for title, pred in (("Predictions", True), ("Fits of the scene to itself "
                                                    "(consistency checks)", False)):
            lines = []
            for model, src in rows_of(result):
                rows = {r["observable"]: r for r in result["matrix"] if r["scene"] == scene
                        and r["model"] == model and r["source"] == src}
                if rows and bool(next(iter(rows.values())).get("prediction", True)) == pred:
                    lines.append(f"| {model_label(model)} ({src}) | " + " | ".join(
                        cell_text(rows[n]) if n in rows else "" for n in names) + " | "
                        + _convergence_text(result, scene, model, src) + " |")
            if lines:
                out += ["", f"### {title}", ""] + head + lines
    out += ["", "## Findings", ""] + [f"- {s}" for s in findings(result, by_kind)]
    out += ["", "Figures: [matrix.png](matrix.png), [drum.png](drum.png), "
                "[observables.png](observables.png).", ""]
    return "\n".join(out)


def _convergence_text(result, scene, model, src):
    c = ((result.get("cells") or {}).get(f"{scene}/{model}/{src}") or {}).get("convergence")
    if not c:
        return "—"
    fig = _f(c.get("figure"), ".2g")
    tol = c.get("tolerance")
    if tol is None:   # a transient: nothing to converge to, its mass budget
        return f"transient (mass error {fig} d²)"
    return ("yes" if c.get("reached") else "**no**") + f": {fig} (tol. {tol:g})"


def _fronts_lines(result):
    """The avalanche's fronts at every threshold of R: the DEM's (mean ± seed s.d.) and each
    model's (mean over the seeds' piles), so that a verdict's dependence on it shows."""
    fr = result.get("fronts")
    if not fr:
        return []
    keys = ("onset_slowness", "stop_slowness", "stop_time_tau")
    out = ["", "The avalanche's fronts at each threshold of R (mean ± seed s.d. over the seeds; "
           "slowness dt/dx in τ/d, 1/it the front's speed in √(g d), + uphill; the "
           "verdicts use the 1 d threshold):", "",
           "| who | threshold (d) | onset slowness | stop slowness | stop time at mid-slope (τ) |",
           "|---|---|---|---|---|"]
    for who, by_thr in fr.items():
        label = who if who == "DEM" else "{} ({})".format(model_label(who.split("/")[0]),
                                                          who.split("/")[1])
        for thr, e in by_thr.items():
            out.append(f"| {label} | {thr} | " + " | ".join(
                f"{_f(e[k]['mean'])}" + (f" ± {_f(e[k]['sd'], '.2g')}" if e[k]["sd"] else "")
                for k in keys) + " |")
    return out


def matrix_figure(result, path):
    from runs.figures import save_figure_atomic

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in OBSERVABLES if n in result["dem"]]
    rows = rows_of(result)
    M = np.full((len(rows), len(names)), np.nan)
    text = [["" for _ in names] for _ in rows]
    for r in result["matrix"]:
        i, j = rows.index((r["model"], r["source"])), names.index(r["observable"])
        if r["status"] != "ok":
            text[i][j] = r["status"].replace(" ", "\n")
        elif r["score"] is not None:
            # |z| / Z_WITHIN and r share one scale: 1 is the edge of the scatter
            M[i, j] = abs(r["score"]) / Z_WITHIN if r["note"] in ("z", "z >") else r["score"]
            text[i][j] = (f"{r['score']:+.1f}" if r["note"] in ("z", "z >")
                          else f"{r['score']:.1f}")
            if not r.get("prediction", True):
                text[i][j] += "\nfit"
        elif r.get("measured") is False:
            text[i][j] = "not\nmeasured"
    fig, ax = plt.subplots(figsize=(1.0 * len(names) + 3, 0.42 * len(rows) + 2))
    im = ax.imshow(np.clip(M, 0, 4), cmap="RdYlGn_r", vmin=0, vmax=4, aspect="auto")
    for i in range(len(rows)):
        for j in range(len(names)):
            ax.text(j, i, text[i][j], ha="center", va="center", fontsize=6)
    ax.set_xticks(range(len(names)), [n.replace(".", "\n") for n in names], fontsize=7)
    ax.set_yticks(range(len(rows)), [f"{model_label(m)} ({s})" for m, s in rows], fontsize=7)
    fig.colorbar(im, ax=ax, label="distance to the grains: |z|/2 or r (1 = edge of the seed "
                 "scatter)")
    ax.set_title("Models against the grains (numbers: z or r; 'fit': the scene's own runs)")
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


def model_color(model, i=0):
    """A model's colour in figures (its module's COLOR; a colour of the cycle for a model no
    longer registered)."""
    from continuum import MODELS

    return MODELS[model].color if model in MODELS else f"C{i}"


def drum_figure(result, by_kind, cells, path):
    from runs.figures import save_figure_atomic

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for k, m in enumerate(by_kind["drum"]):
        ax.plot(np.asarray(m["X"]) / m["d"], np.asarray(m["R_perp"]) / m["d"], color="0.5",
                lw=1, label="DEM, each seed" if k == 0 else None)
    d = by_kind["drum"][0]["d"]
    same = twins(result)
    for i, (model, src) in enumerate((m, _sources(result, m)[0]) for m in _models(result)):
        c = cells.get(("drum", model, src))
        if c and c["status"] == "ok":
            prof = c["per_seed"][0]["profile"]
            ax.plot(np.asarray(prof["x"]) / d, np.asarray(prof["R_perp"]) / d, "--",
                    color=model_color(model, i),
                    label=model_label(model) + (f" (= {model_label(same[model])} here)"
                                                if model in same else "")
                    + ("" if src == "drum" else f" ({src})"))
    ax.set_xlabel("X / d (along the chord, uphill)")
    ax.set_ylabel(r"$\mathcal{R}$ / d")
    ax.set_title("Drum: the grains and every model (the drum's calibration)", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


def observables_figure(result, path):
    from runs.figures import save_figure_atomic

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n, o in OBSERVABLES.items() if o[1] == "value" and n in result["dem"]]
    ncol = 3
    nrow = math.ceil(len(names) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.0 * ncol, 2.8 * nrow), squeeze=False)
    for ax, name in zip(axes.flat, names):
        st = result["dem"][name]
        if st["mean"] is not None:
            sd = st["sd"] or 0.0
            ax.axhspan(st["mean"] - Z_WITHIN * sd, st["mean"] + Z_WITHIN * sd, color="0.85",
                       label=f"DEM ± {Z_WITHIN:g} s.d.")
            ax.axhline(st["mean"], color="k", lw=1)
        models = _models(result)
        sources = list(dict.fromkeys(s for m in models for s in _sources(result, m)))
        for j, src in enumerate(sources):
            xs, ys = [], []
            for i, model in enumerate(models):
                r = [r for r in result["matrix"] if r["observable"] == name
                     and r["model"] == model and r["source"] == src]
                if r and r[0]["value"] is not None:
                    xs.append(i + 0.12 * (j - (len(sources) - 1) / 2))
                    ys.append(r[0]["value"])
            if xs:
                ax.plot(xs, ys, "os^Dv<>"[j % 7], color=f"C{j}", label=src, ms=4)
        ax.set_xticks(range(len(models)), [model_label(m).replace(" ", "\n") for m in models],
                      fontsize=6)
        ax.set_title(f"{name} ({st['unit']})", fontsize=8)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=6)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


def write_all(out, result, by_kind, cells):
    """``validation.md`` and the three figures into ``out``."""
    from dem import write_atomic

    out = Path(out)
    text = markdown(result, by_kind)
    write_atomic(out / "validation.md", lambda fh: fh.write(text))
    matrix_figure(result, out / "matrix.png")
    drum_figure(result, by_kind, cells, out / "drum.png")
    observables_figure(result, out / "observables.png")


# --------------------------------------------------------------------------- changes
def _mark(row):
    """A row's verdict: within / outside / why it is not scored."""
    if row is None:
        return "absent"
    if row.get("within") is True:
        return "within"
    if row.get("within") is False and row.get("status", "ok") == "ok":
        return "outside"
    if row.get("status", "ok") != "ok":
        return row["status"]
    note = row.get("note") or ""
    return "not measured" if note.startswith("not measured") else (note or "not scored")


def verdict_changes(old, new):
    """The verdicts of ``new`` (validation.json) that differ from those of ``old``, with
    the reason: a cell now not steady, an observable now not measured, a cell now a fit of
    its scene to itself (counted before), an observable added or gone, or the value moved
    (across the edge of the scatter, or by more than 1 in z or r on the same side).
    Returns a list of dicts (key, old, new, reason)."""
    def rows(result):
        return {(r["scene"], r["model"], r["source"], r["observable"]): r
                for r in result.get("matrix", [])}

    a, b = rows(old), rows(new)
    out = []
    for key in sorted(set(a) | set(b)):
        ra, rb = a.get(key), b.get(key)
        ma, mb = _mark(ra), _mark(rb)
        was_counted = ra is not None and ra.get("prediction", True)
        now_fit = rb is not None and rb.get("prediction") is False
        moved = (ma == mb and ma in ("within", "outside") and ra.get("note") == rb.get("note")
                 and ra.get("score") is not None and rb.get("score") is not None
                 and abs(rb["score"] - ra["score"]) > 1.0)
        if ma == mb and not moved and not (was_counted and now_fit and ma in ("within",
                                                                               "outside")):
            continue
        if rb is None:
            reason = "cell removed (its observable or source is gone)"
        elif ra is None:
            reason = "cell added (a new observable or source)"
        elif mb == "not steady":
            reason = "the model did not converge: " + (rb.get("note") or "")
        elif mb == "not measured":
            reason = rb.get("note") or "not measured"
        elif was_counted and now_fit:
            reason = "a fit of the scene to itself: no longer counted as a prediction"
        else:
            reason = (f"value moved: {_f(ra.get('value'))} → {_f(rb.get('value'))} "
                      f"({ra.get('note')} {_f(ra.get('score'), '+.2g')} → "
                      f"{_f(rb.get('score'), '+.2g')})")
        out.append(dict(scene=key[0], model=key[1], source=key[2], observable=key[3],
                        old=ma, new=mb + (" (fit)" if now_fit else ""), reason=reason))
    return out


def changes_markdown(old, new, changes):
    """changes.md: what the new validation's verdicts changed against the last published:
    every verdict that was scored before and moved (fits grouped per model and source), and
    the cells of observables added or removed counted."""
    from collections import Counter

    counted = [c for c in changes if c["old"] in ("within", "outside")]
    was = [c for c in counted if c["old"] == "within"]
    now_fit = [c for c in was if c["reason"].startswith("a fit of the scene")]
    lost = [c for c in was if c not in now_fit and c["new"] != "within"]
    prev = old.get("provenance", {})
    out = ["# Verdicts changed against the previous publication", "",
           f"Previous: `{prev.get('command')}` (suite {prev.get('suite_version')}); new: "
           f"`{new['provenance']['command']}`. {len(changes)} cells changed; {len(counted)} of "
           f"them were scored verdicts before, {len(was)} of those a ✓: {len(now_fit)} are now "
           f"fits of their scene to itself (no longer counted as predictions), {len(lost)} no "
           "longer within.", ""]
    why = Counter(c["reason"].split(":")[0] for c in changes)
    out += ["| reason | cells |", "|---|---|"] + [f"| {k} | {v} |" for k, v in why.most_common()]

    def label(c):
        return f"{model_label(c['model'])} ({c['source']})"

    fits, rest = {}, []
    for c in counted:
        if c["reason"].startswith("a fit of the scene"):
            fits.setdefault((c["scene"], label(c)), []).append(c)
        else:
            rest.append(c)
    out += ["", "## Scored verdicts that moved", "",
            "| scene | model (source) | observable | before | now | reason |",
            "|---|---|---|---|---|---|"]
    out += [f"| {c['scene']} | {label(c)} | {c['observable'].split('.', 1)[1]} | {c['old']} | "
            f"{c['new']} | {c['reason']} |" for c in rest]
    out += ["", "## Verdicts now fits of their scene to itself (no longer counted)", "",
            "| scene | model (source) | verdicts before |", "|---|---|---|"]
    out += [f"| {scene} | {lab} | " + ", ".join(
        f"{c['observable'].split('.', 1)[1]} {'✓' if c['old'] == 'within' else '✗'}"
        for c in cs) + " |" for (scene, lab), cs in sorted(fits.items())]
    others = Counter((c["scene"], c["observable"], c["reason"].split(":")[0]) for c in changes
                     if c not in counted)
    out += ["", "## Cells added or removed (new observables and sources, the front speed gone)", "",
            "| scene | observable | change | cells |", "|---|---|---|---|"]
    out += [f"| {sc} | {ob.split('.', 1)[1]} | {r} | {n} |"
            for (sc, ob, r), n in sorted(others.items())]
    return "\n".join(out) + "\n"
