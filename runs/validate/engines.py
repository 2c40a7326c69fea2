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
  observable measured in both) whose within/outside flips between the engines, and the
  cells scored on one engine only.

A difference is *resolved* when |z| > :data:`~runs.validate.common.Z_WITHIN` (2): the
engines then disagree beyond their errors. Writes ``engines.json`` and ``engines.png``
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


def _row(name, unit, va, ua, vb, ub, **extra):
    """One quantity: the two values with their errors, b − a, its error, z, (b − a)/|a|."""
    row = dict(name=name, unit=unit, a=va, a_error=ua, b=vb, b_error=ub, difference=None,
               error=None, z=None, relative=None, resolved=None, **extra)
    if _num(va) and _num(vb):
        row["difference"] = vb - va
        row["relative"] = (vb - va) / abs(va) if va else None
        if _num(ua) and _num(ub) and (ua > 0 or ub > 0):
            row["error"] = math.hypot(ua, ub)
            row["z"] = row["difference"] / row["error"]
            row["resolved"] = abs(row["z"]) > Z_WITHIN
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
                               xb.get("value"), xb.get("uncertainty"), source=src,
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
                                se(ob), description=oa.get("description"),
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
        entry = dict(scene=key[0], model=key[1], source=key[2], observable=key[3],
                     a=None if x is None else dict(within=x.get("within"), score=x.get("score"),
                                                   status=x.get("status")),
                     b=None if y is None else dict(within=y.get("within"), score=y.get("score"),
                                                   status=y.get("status")))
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
