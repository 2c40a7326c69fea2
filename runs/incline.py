"""``avalanche run`` on an incline: simulate, then measure its flow.

An incline has no continuum counterpart: its chain's product is the grains' own rheology at
one (θ, H), what ``avalanche rheology`` measures over a grid of angles and thicknesses.
The stages are :class:`runs.stages.Stage` objects cached as every chain's (the simulate
stage's key is :func:`runs.pipeline._scene_settings`'s)."""
from __future__ import annotations

import math
import time
from pathlib import Path

from runs.pipeline import PipelineResult, _killed_run, _scene_settings
from runs.stages import Stage

#: what the incline's chain measures (the same measure as ``avalanche rheology``'s runs)
INCLINE_MEASURE = "incline-flow-4"


def incline_stages(scene, out, *, progress=False):
    """The incline's chain under ``out``: simulate (``out/dem``), then measure the steady flow
    (``out/flow``: :class:`coarse_grain.InclineFlow`'s depth profiles, the exact balance of its
    stresses, μ = τ/P and I in the bulk, against the stored law), as :class:`Stage` objects.
    An incline has no continuum counterpart: its product is the grains' own rheology at one
    (θ, H), what ``avalanche rheology`` measures over a grid."""
    import dem

    out = Path(out)
    sim = Stage("simulate", out / "dem", _scene_settings(scene), ("trajectory.h5",),
                lambda d: dem.simulate(scene, d, force=True, resume=True,
                                       progress=progress).as_dict(), resumes=_killed_run)

    def run_measure(d):
        return measure_incline(sim.directory / "trajectory.h5", d)

    measure = Stage("measure", out / "flow", {"measure": INCLINE_MEASURE},
                    ("flow.json", "table.txt", "profiles.png"), run_measure, (sim,))
    return sim, measure


def measure_incline(trajectory, out, rheology=None):
    """Measure one incline run into ``out``: ``flow.json`` (the run's summary and profiles,
    :func:`runs.rheology.flow_profiles`), ``table.txt`` and ``profiles.png``; returns the
    summary. ``rheology``: the law it is set beside (default the stored rheology.json)."""
    import json

    from continuum import DEFAULT_RHEOLOGY
    from coarse_grain import InclineFlow, mu_I
    from runs.rheology import flow_profiles
    from runs.stages import write_json_atomic

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    flow = InclineFlow().compute(trajectory)
    res = flow.results
    summary = flow.summary()
    law_file = Path(rheology) if rheology is not None else Path(DEFAULT_RHEOLOGY)
    law = None
    try:
        fit = json.loads(law_file.read_text())["fits"]["mu_I_thick"]
        law = {k: float(fit[k]["value"]) for k in ("mu_s", "mu_2", "I_0")}
    except (OSError, ValueError, KeyError, TypeError):
        pass                                    # no stored law: the table says so
    write_json_atomic(out / "flow.json", dict(summary=summary, profiles=flow_profiles(res),
                                              law=law, law_file=law_file.name))

    def val(key, fmt=".4g"):
        e = summary.get(key) or {}
        v, u = e.get("value"), e.get("uncertainty")
        if v is None:
            return "—"
        return f"{v:{fmt}}" + (f" ± {u:{fmt}}" if u else "")     # an exact value: no ± 0

    rows = [("θ (°)", val("theta_deg", ".2f")), ("H asked (d)", val("thickness_asked_d", ".3g"))]
    if summary["stopped"]:
        rows.append(("flow", "stopped (θ below θ_stop(H): an h_stop result)"))
    else:
        rows += [("steady", "yes" if summary["steady"] else "no (still changing over its record)"),
                 ("h (d)", val("h_d", ".3g")), ("surface speed (√(g d))", val("v_surface", ".3g")),
                 ("I, bulk", val("I_bulk", ".3g")), ("μ = τ/P, bulk", val("mu_bulk", ".3g")),
                 ("tan θ (μ of a steady flow)", val("tan_theta", ".4g")),
                 ("P / P_exact, bulk", val("P_ratio_bulk", ".3g")),
                 ("τ / τ_exact, bulk", val("tau_ratio_bulk", ".3g")),
                 ("φ, bulk", val("phi_bulk", ".3g"))]
        I = (summary.get("I_bulk") or {}).get("value")
        if law is not None and I:
            rows.append((f"stored law μ(I_bulk) ({law_file.name}, mu_I_thick)",
                         f"{float(mu_I(I, **law)):.4g}"))
    width = max(len(k) for k, _ in rows)
    table = "\n".join(f"{k:<{width}}  {v}" for k, v in rows)
    (out / "table.txt").write_text(table + "\n")
    _incline_figure(res, out / "profiles.png", law)
    return summary


def _incline_figure(res, path, law):
    """profiles.png: φ, the speed, μ = τ/P and I against the height above the base."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from runs.figures import save_figure_atomic

    fig, axes = plt.subplots(1, 4, figsize=(14, 4), sharey=True)
    geo = res["geometry"]
    d = float(geo["d"])
    if res.get("stopped"):
        for ax in axes:
            ax.text(0.5, 0.5, "the layer stopped", ha="center", transform=ax.transAxes)
    else:
        z = np.asarray(res["z"]) / d
        V = math.sqrt(float(geo["g"]) * d)
        th = float(geo["incline_angle"])
        for ax, key, scale, label in ((axes[0], "phi", 1.0, "φ"), (axes[1], "v", V, "v (√(g d))"),
                                      (axes[2], "mu", 1.0, "μ = τ/P"), (axes[3], "I", 1.0, "I")):
            if key not in res:
                ax.text(0.5, 0.5, "no stresses recorded", ha="center", transform=ax.transAxes)
                continue
            v = np.asarray(res[key]) / scale
            e = np.asarray(res.get(key + "_err", np.zeros_like(v))) / scale
            ax.errorbar(v, z, xerr=e, fmt="o-", ms=2, capsize=1)
            ax.set_xlabel(label)
        axes[2].axvline(math.tan(th), color="k", ls="--", label="tan θ (exact)")
        axes[2].legend(fontsize=8)
    axes[0].set_ylabel("z above the base (d)")
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)


def run_incline(scene, out=None, *, force=False, progress=None) -> PipelineResult:
    """Run (or skip, when current) the incline's chain (:func:`incline_stages`)."""
    import json
    import sys

    out = Path(out) if out is not None else Path("out") / scene.name
    show = sys.stderr.isatty() if progress is None else progress
    t0 = time.perf_counter()
    ran = {}
    for st in incline_stages(scene, out, progress=show):
        ran[st.name], _ = st.execute(force=force)
    summary = json.loads((out / "flow" / "flow.json").read_text())["summary"]
    table = (out / "flow" / "table.txt").read_text().rstrip("\n")
    return PipelineResult(out=out, comparison=summary, ran=ran,
                          wall_time=time.perf_counter() - t0, table=table)
