"""Two validations side by side: the same scenes and seeds on two DEM engines.

:func:`compare` reads two ``validation.json`` (``avalanche validate`` and ``avalanche
validate --engine lammps``, or any two) and sets side by side:

- **the calibrated parameters** of each source (Γ0, θ_dyn, v_d, γ of the drum, the heap
  and both): the two values, their difference b − a and its combined error
  √(u_a² + u_b²) (each u the standard error of its validation, seeds and fit), and
  z = (b − a)/√(u_a² + u_b²);
- **every DEM observable** of the matrix that is a value (the drum's 𝓡_max, bend,
  asymmetry, curvature, slopes; the heap's 𝓡, θ, slope; the avalanche's R_max, fronts,
  stop time, final slope, outflow): the seed means, the difference and its error from
  the two seed standard errors sd/√n. A profile (𝓡(X), R(x, t), h(x, t)) is judged
  in each validation against its own seeds' distance; validation.json keeps no profile,
  so the two engines' profiles are not compared here (each one's seed distance is);
- **the verdicts**: each prediction cell scored in both (its model converged, its
  observable measured in both) whose within/outside flips between the engines, with
  what it was judged on each side (the model's value, the DEM's mean and seed s.d.; a
  flip can come from the grains' value, their scatter, or the model's value, whose
  parameters are calibrated on each engine's own grains), and the cells scored on one
  engine only.

A difference is *resolved* when |z| passes :func:`threshold`: the two-sided 95 % point of
Student's t at the Welch–Satterthwaite degrees of freedom of the two seed standard errors
(with 2 seeds on each side ν ≈ 1–2, and |z| must pass 4.3–12.7), never below
:data:`~runs.validate.common.Z_WITHIN` (2): the engines then disagree beyond their errors. Writes ``engines.json`` and ``engines.png``
(:func:`figure`); ``docs/engines.md`` is generated from them by ``python -m runs.docs``.
"""
from __future__ import annotations

import math

from runs.validate.common import ENGINE_NAMES, Z_WITHIN, ValidationError

#: the calibrated parameters compared, with their grain-unit scale (None: in its unit)
PARAMETERS = {"gamma0": ("Γ0", "s-1"), "theta_dyn": ("θ_dyn", "deg"), "v_d": ("v_d", "m s-1"),
              "gamma": ("γ", "s-1")}
SOURCES = ("drum", "heap", "joint")


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def threshold(ua, ub, na=None, nb=None):
    """The |z| above which b − a is resolved, and the degrees of freedom it is taken at.

    Each error is a standard error over a few seeds, itself uncertain: the two-sided 95 %
    point of Student's t at the Welch–Satterthwaite degrees of freedom
    ν = (u_a² + u_b²)² / (u_a⁴/(n_a − 1) + u_b⁴/(n_b − 1)) (12.7 at ν = 1, 4.3 at ν = 2),
    never below :data:`~runs.validate.common.Z_WITHIN`; with a count unknown or below 2,
    Z_WITHIN (ν None).
    """
    from scipy import stats

    if not (na and nb and na > 1 and nb > 1):
        return Z_WITHIN, None
    den = ua ** 4 / (na - 1) + ub ** 4 / (nb - 1)
    if den <= 0:
        return Z_WITHIN, None
    nu = (ua * ua + ub * ub) ** 2 / den
    return max(Z_WITHIN, float(stats.t.ppf(0.975, nu))), nu


def _row(name, unit, va, ua, vb, ub, na=None, nb=None, **extra):
    """One quantity: the two values with their errors, b − a, its error, z, (b − a)/|a|,
    and whether |z| passes :func:`threshold` for ``na``, ``nb`` seeds."""
    row = dict(name=name, unit=unit, a=va, a_error=ua, b=vb, b_error=ub, a_n=na, b_n=nb,
               difference=None, error=None, z=None, relative=None, dof=None, threshold=None,
               resolved=None, **extra)
    if _num(va) and _num(vb):
        row["difference"] = vb - va
        row["relative"] = (vb - va) / abs(va) if va else None
        if _num(ua) and _num(ub) and (ua > 0 or ub > 0):
            row["error"] = math.hypot(ua, ub)
            row["z"] = row["difference"] / row["error"]
            row["threshold"], row["dof"] = threshold(ua, ub, na, nb)
            row["resolved"] = abs(row["z"]) > row["threshold"]
    return row


def _engine(result):
    return (result.get("provenance") or {}).get("engine", "pymunk")


def compare(a, b) -> dict:
    """The side-by-side of validations ``a`` and ``b`` (validation.json contents); see the
    module doc. Refuses two validations of different scenes or seeds."""
    pa, pb = a.get("provenance") or {}, b.get("provenance") or {}
    for key in ("scenes", "seeds"):
        if pa.get(key) != pb.get(key):
            raise ValidationError(f"the two validations differ in their {key}: "
                                  f"{pa.get(key)} and {pb.get(key)}")
    params = []
    for src in SOURCES:
        ea, eb = a["parameters"].get(src, {}), b["parameters"].get(src, {})
        for key, (label, unit) in PARAMETERS.items():
            xa, xb = ea.get(key) or {}, eb.get(key) or {}
            params.append(_row(f"{src}.{key}", unit, xa.get("value"), xa.get("uncertainty"),
                               xb.get("value"), xb.get("uncertainty"), xa.get("n"), xb.get("n"),
                               source=src,
                               label=f"{label} ({src})"))
    observables, profiles = [], []
    for key in sorted(set(a["dem"]) & set(b["dem"])):
        oa, ob = a["dem"][key], b["dem"][key]
        if oa.get("kind") != "value":
            profiles.append(dict(name=key, description=oa.get("description"),
                                 a_seed_distance=oa.get("seed_distance"),
                                 b_seed_distance=ob.get("seed_distance")))
            continue

        def se(o):
            n, sd = o.get("n") or 0, o.get("sd")
            return sd / math.sqrt(n) if n >= 2 and _num(sd) else None

        observables.append(_row(key, oa.get("unit"), oa.get("mean"), se(oa), ob.get("mean"),
                                se(ob), oa.get("n"), ob.get("n"),
                                description=oa.get("description"),
                                measured=[oa.get("measured"), ob.get("measured")]))

    def cells(result):
        return {(c["scene"], c["model"], c["source"], c["observable"]): c
                for c in result["matrix"] if c.get("prediction")}

    ca, cb = cells(a), cells(b)
    flips, one_only = [], []
    for key in sorted(set(ca) | set(cb)):
        x, y = ca.get(key), cb.get(key)
        sa = x is not None and x.get("within") is not None
        sb = y is not None and y.get("within") is not None
        def side(c, result):   # the cell, with the DEM's own numbers it was judged on
            if c is None:
                return None
            o = result["dem"].get(key[3], {})
            return dict(within=c.get("within"), score=c.get("score"), status=c.get("status"),
                        model=c.get("value"), dem_mean=o.get("mean"), dem_sd=o.get("sd"),
                        dem_seed_distance=o.get("seed_distance"))

        entry = dict(scene=key[0], model=key[1], source=key[2], observable=key[3],
                     a=side(x, a), b=side(y, b))
        if sa and sb and x["within"] != y["within"]:
            flips.append(entry)
        elif sa != sb:
            one_only.append(entry)
    return dict(a=dict(engine=_engine(a), command=pa.get("command")),
                b=dict(engine=_engine(b), command=pb.get("command")),
                scenes=pa.get("scenes"), seeds=pa.get("seeds"), z_within=Z_WITHIN,
                parameters=params, observables=observables, profiles=profiles,
                verdict_flips=flips, scored_on_one_only=one_only)


def figure(cmp, path):
    """engines.png: every compared quantity's relative difference (b − a)/|a| with its
    error, a filled marker where the engines disagree beyond Z_WITHIN errors."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [("calibrated parameters", cmp["parameters"]),
              ("DEM observables", cmp["observables"])]
    fig, axes = plt.subplots(1, 2, figsize=(11, 0.32 * max(len(g[1]) for g in groups) + 1.6),
                             constrained_layout=True)
    na = ENGINE_NAMES.get(cmp["a"]["engine"], cmp["a"]["engine"]).split(" (")[0]
    nb = ENGINE_NAMES.get(cmp["b"]["engine"], cmp["b"]["engine"]).split(" (")[0]
    for ax, (title, rows) in zip(axes, groups):
        rows = [r for r in rows if r["relative"] is not None]
        for i, r in enumerate(rows):
            err = r["error"] / abs(r["a"]) if r["error"] is not None else 0.0
            filled = bool(r["resolved"])
            ax.errorbar(100 * r["relative"], i, xerr=100 * err, fmt="o", color="C3" if filled
                        else "C0", mfc="C3" if filled else "white", capsize=2)
        ax.axvline(0.0, color="0.5", lw=0.8)
        ax.set_yticks(range(len(rows)), [r.get("label") or r["name"] for r in rows], fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel(f"({nb} − {na}) / |{na}|  (%)")
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"{nb} against {na}: filled, beyond {cmp['z_within']:g} combined errors",
                 fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def incline_against(flows, rheology):
    """Steady rough-incline runs (``flow.json`` contents of ``avalanche run`` on an incline,
    say on LAMMPS) against a stored rheology (``rheology.json`` contents, say Pymunk's):
    per (θ, H) the runs' bulk I and φ (their mean over seeds, combined by the rule of the
    rheology's own points, :func:`runs.rheology._combine`) against the rheology's own
    points at the same θ and H, and against its law's I at μ = tan θ (a steady uniform
    flow's stress ratio, exact in both). Rows as :func:`compare`'s (a = the rheology's
    points, b = the runs)."""
    from runs.rheology import _combine, law_inertial_number

    def mean_of_runs(entries):   # the rule of the rheology's own points, so a and b match
        return _combine([e.get("value") for e in entries], [e.get("uncertainty") for e in entries])

    law = rheology["fits"].get("mu_I_thick") or {}
    mu_s, mu_2, I_0 = (law.get(k, {}).get("value") for k in ("mu_s", "mu_2", "I_0"))
    groups = {}
    for f in flows:
        s = f["summary"]
        if not s.get("steady") or s.get("stopped"):
            continue
        # to 1e-6: an angle read back from its radians (24.000000000000004) is the grid's
        key = (round(s["theta_deg"]["value"], 6), round(s["thickness_asked_d"]["value"], 6))
        groups.setdefault(key, []).append(s)
    points = {(round(p["theta_deg"], 6), round(p["thickness_d"], 6)): p
              for p in rheology.get("points", [])}
    rows = []
    for (theta, H), runs in sorted(groups.items()):
        p = points.get((theta, H)) or {}
        I_b, uI_b = mean_of_runs([r["I_bulk"] for r in runs])
        phi_b, uphi_b = mean_of_runs([r["phi_bulk"] for r in runs])
        mu_b, umu_b = mean_of_runs([r["mu_bulk"] for r in runs])
        I_law = (law_inertial_number(math.tan(math.radians(theta)), mu_s, mu_2, I_0)
                 if None not in (mu_s, mu_2, I_0) else None)
        for name, unit, a, b in (("I", "1", p.get("I_bulk") or {}, (I_b, uI_b)),
                                 ("phi", "1", p.get("phi_bulk") or {}, (phi_b, uphi_b))):
            rows.append(_row(f"incline {theta:g}° H {H:g} d: {name}", unit, a.get("value"),
                             a.get("uncertainty"), b[0], b[1], p.get("steady"), len(runs),
                             theta_deg=theta, thickness_d=H,
                             quantity=name, runs=len(runs), a_seeds=p.get("steady"),
                             mu_bulk=mu_b, mu_bulk_error=umu_b,
                             law_I=I_law if name == "I" else None))
    return dict(rows=rows, law=dict(mu_s=mu_s, mu_2=mu_2, I_0=I_0, fit="mu_I_thick"))
