"""What the stability map's two parts share: its tolerances, tables, figure and files.

:data:`TOL` and :data:`N_SIGMA` define a departure from the converged value
(:func:`runs.bench.stability.dem_part.deviation`) and an accurate continuum run
(:func:`runs.bench.stability.continuum_part.continuum_point`); the rest turns the
report (a JSON-able dict with the parts ``dem``, ``full_size`` and ``continuum``) into
the terminal tables, ``stability.png``, ``README-section.md`` and ``stability.json``
(:func:`_publish`, which ``--report-only`` reruns alone).
"""
from __future__ import annotations

import math

NAME = "stability"
RESULT = "stability.json"
#: relative departure from the converged value that leaves the accurate region
TOL = 0.05
#: a departure is "real" when it exceeds this many combined standard errors
N_SIGMA = 2.0
OBSERVABLES = (("angle", "angle °", "{:.2f}"), ("gamma0", "Γ0√(d/g)", "{:.3f}"),
               ("overlap", "overlap/d", "{:.4f}"))


def obs_limits(part, name):
    """(largest dt within TOL, largest dt without a real departure, smallest scanned dt) of
    one observable along the dt scan at the default iterations, from the smallest dt up."""
    dts = sorted((r for r in part["rows"] if r["scan"] == "dt"), key=lambda r: r["dt"])
    within = nosig = None
    for r in dts:
        if r["status"] != "stable" or r.get(name + "_mark") != "":
            break
        within = r["dt"]
    for r in dts:
        if r["status"] != "stable" or r.get(name + "_mark") in ("*", "?"):
            break
        nosig = r["dt"]
    return within, nosig, dts[0]["dt"] if dts else math.nan


def _fmt(v, spec="{:.3g}"):
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else spec.format(v)


def dem_lines(part):
    conv, lim = part["converged"], part["limits"]
    ref = part["reference"]
    head = (f"{part['scene']} ({part['n_grains']} grains at the end; "
            + ", ".join(f"{k} {v:g} τ" for k, v in part["run"].items())
            + f"; converged = dt {ref['dt']:g} τ, {ref['iterations']} it., "
            f"seed{'s' if len(ref['seeds']) > 1 else ''} {','.join(map(str, ref['seeds']))})")
    conv_txt = "; ".join(
        f"{label} {fmt.format(conv[n]['value'])} ± {_fmt(conv[n]['run_error'], fmt)} (one run)"
        for n, label, fmt in OBSERVABLES)
    lines = [head, "  converged: " + conv_txt,
             f"  {'scan':>10} {'dt/τ':>6} {'it':>3} {'status':>8} "
             + " ".join(f"{label:>10} {'Δ':>8}" for _, label, _ in OBSERVABLES)
             + f" {'wall s':>7}"]
    for r in part["rows"]:
        pre = f"  {r['scan']:>10} {r['dt']:>6g} {r['iterations']:>3} {r['status']:>8} "
        if r["status"] == "stopped":
            lines.append(pre + "watchdog: " + r["message"][:96])
            continue
        cells = []
        for n, _, fmt in OBSERVABLES:
            dev, mark = r.get(n + "_dev", math.nan), r.get(n + "_mark", "?")
            cells.append(f"{_fmt(r.get(n), fmt):>10} "
                         + (f"{_fmt(100 * dev, '{:+.1f}') + '%' + mark:>8}"
                            if r["scan"] != "reference" else " " * 8))
        dflt = (r["dt"], r["iterations"]) == (part["default"]["dt"], part["default"]["iterations"])
        lines.append(pre + " ".join(cells) + f" {r['wall_time']:>7.1f}"
                     + ("  (default)" if dflt else ""))
    dt0 = part["default"]["dt"]
    lines.append(f"  stable dt limit at {part['default']['iterations']} it.: last stable "
                 f"{_fmt(lim['dt_last_stable'], '{:g}')} τ, first stopped "
                 f"{_fmt(lim['dt_first_stopped'], '{:g}')} τ; default dt {dt0:g} τ: margin "
                 f"×{_fmt(lim['margin_last_stable'], '{:.3g}')} (to the first stop "
                 f"×{_fmt(lim['margin_first_stopped'], '{:.3g}')})")
    lines.append(f"  accurate (angle and Γ0 within {TOL:.0%}) up to dt "
                 f"{_fmt(lim['dt_accurate'], '{:g}')} τ "
                 f"(×{_fmt(lim['margin_accurate'], '{:.3g}')}"
                 f" the default); no real departure (beyond {TOL:.0%} and {N_SIGMA:g}σ) up to "
                 f"{_fmt(lim.get('dt_no_real_departure'), '{:g}')} τ")
    lines.append(f"  iterations at dt {dt0:g} τ: lowest stable "
                 f"{_fmt(lim['it_lowest_stable'], '{}')}, first stopped "
                 f"{_fmt(lim['it_first_stopped'], '{}')}")
    if lim.get("confirm"):
        lines.append(f"  robust dt limit (every seed runs through): "
                     f"{_fmt(lim.get('dt_robust'), '{:g}')} τ, margin "
                     f"×{_fmt(lim.get('margin_robust'), '{:.3g}')} the default; angle seed "
                     f"scatter there {_fmt(lim.get('angle_seed_scatter_robust'), '{:.2f}')}° "
                     f"(converged: {_fmt(conv['angle'].get('seed_scatter'), '{:.2f}')}°)")
    for c in lim.get("confirm", []):
        lines.append(f"  confirm dt {c.get('dt', lim['dt_last_stable']):g} τ, seed {c['seed']}: "
                     f"{c['status']}"
                     + (f", angle {c['angle']:.2f}°" if math.isfinite(c.get("angle", math.nan))
                        else "")
                     + (f" ({c['message'][:80]})" if c["message"] else
                        f" (overlap {c['overlap']:.4f} d)"))
    return lines


def _pct(e):
    if not math.isfinite(e):
        return "—"
    return f"{100 * e:.2f}%" if e < 1 else f"{100 * e:.3g}%" if e < 100 else f"{e:.0e}x"


def full_size_lines(rows):
    lines = ["Full-size scenes at the small scenes' limits (shortened schedules; watchdog only)",
             f"  {'scene':10s} {'dt/τ':>6} {'it':>3} {'status':>8} {'overlap/d':>10} "
             f"{'max/d':>7} {'limit/d':>7}  schedule"]
    for r in rows:
        sched = ", ".join(f"{k} {v:g} τ" for k, v in r["schedule"].items())
        if r["status"] == "stopped":
            lines.append(f"  {r['scene']:10s} {r['dt']:>6g} {r['iterations']:>3} {'stopped':>8} "
                         f"watchdog: {r['message'][:80]}")
        else:
            lines.append(f"  {r['scene']:10s} {r['dt']:>6g} {r['iterations']:>3} {'stable':>8} "
                         f"{r['overlap']:>10.4f} {r['overlap_max']:>7.4f} "
                         f"{r['watchdog_max_overlap']:>7g}  {sched}")
    return lines


def continuum_lines(cm):
    lines = [f"Continuum: Saint-Venant avalanche, small slopes, against the exact solution; "
             f"stable = finite, R ≥ 0, mass to 1e-9; accurate = L1(R) error ≤ {TOL:.0%}"]
    schemes = list(dict.fromkeys(r["scheme"] for r in cm["cfl"]))
    cfls = list(dict.fromkeys(r["cfl"] for r in cm["cfl"]))
    cm = dict(cm)
    for case, model in dict.fromkeys((r["case"], r["model"]) for r in cm["cfl"]):
        lines.append(f"  CFL, {case} ({model}, 200 cells): relative L1 error of R; "
                     f"'R' = refused, with the error of a probe run past the check")
        lines.append(f"  {'scheme':14s} {'limit':>5s} " + " ".join(f"{c:>8.3g}" for c in cfls))
        for s in schemes:
            rs = [r for r in cm["cfl"] if r["scheme"] == s and r["case"] == case]
            cells = []
            for r in rs:
                if r["status"] == "refused":
                    p = r.get("probe", {})
                    cells.append("R " + (_pct(p["error"]) if p.get("status") == "stable"
                                         else "blew"))
                elif r["status"] == "unstable":
                    cells.append("unstable")
                else:
                    cells.append(_pct(r["error"]))
            lines.append(f"  {s:14s} {rs[0]['cfl_max']:>5.3g} "
                         + " ".join(f"{c:>8s}" for c in cells))
    grids = list(dict.fromkeys(r["n_cells"] for r in cm["grids"]))
    lines.append("  grids (default CFL = 0.9 × limit): relative L1 error of R")
    lines.append(f"  {'scheme':14s} " + " ".join(f"{n:>8d}" for n in grids))
    for s in schemes:
        rs = [r for r in cm["grids"] if r["scheme"] == s]
        lines.append(f"  {s:14s} " + " ".join(
            f"{100 * r['error']:>7.2f}%" if r["status"] == "stable" else f"{'unstable':>8}"
            for r in rs))
    lines.append("  parameter extremes (200 cells, default CFL): relative L1 error of R; "
                 "stable/accurate")
    labels = list(dict.fromkeys(r["label"] for r in cm["extremes"]))
    lines.append(f"  {'case':28s} " + " ".join(f"{s:>16s}" for s in schemes))
    for lab in labels:
        cells = []
        for s in schemes:
            r = next(r for r in cm["extremes"] if r["label"] == lab and r["scheme"] == s)
            if r["status"] == "stable":
                verdict = "ok" if r["accurate"] else "INACC"
                cells.append(f"{_fmt(100 * r['error'], '{:.2f}')}% {verdict:>5}")
            else:
                cells.append(f"{r['status'] + ': ' + r['message'][:8]:>16}")
        lines.append(f"  {lab:28s} " + " ".join(f"{c:>16s}" for c in cells))
    return lines


def readme_section(report):
    """The README's section (Markdown): the region table and two or three sentences."""
    out = ["## The stable and accurate region of the knobs", "",
           "`avalanche bench stability` raises the time step and lowers the solver "
           "iterations of the small drum and avalanche until the watchdog stops the run, "
           "and marks where the free-surface angle, Γ0 and the grain overlap leave their "
           f"converged values (dt = 0.005 τ, 20 iterations) by more than {TOL:.0%}; it maps "
           "the continuum solver's CFL number, grid size and parameter extremes the same way "
           "(results in `runs/bench/results/stability/`).", "",
           "| scene | default dt, it. | last stable dt (seed 1) | first stopped dt | "
           "robust dt (seeds 1-3), margin | angle within 5 % (no real departure) up to | "
           "Γ0 within 5 % (no real departure) up to | lowest stable it. (of 20…1) | "
           "mean overlap, converged → default |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for part in report["dem"]:
        lim, dft = part["limits"], part["default"]
        dflt = next((r for r in part["rows"] if r["status"] == "stable"
                     and r["dt"] == dft["dt"] and r["iterations"] == dft["iterations"]), None)
        obs = []
        for n in ("angle", "gamma0"):
            within, nosig, first = obs_limits(part, n)
            cell = (lambda v: f"{v:g} τ" if v is not None else f"< {first:g} τ")
            obs.append(f"{cell(within)} ({cell(nosig)})")
        out.append(
            f"| `{part['scene']}` | {dft['dt']:g} τ, {dft['iterations']} | "
            f"{_fmt(lim['dt_last_stable'], '{:g} τ')} | "
            f"{_fmt(lim['dt_first_stopped'], '{:g} τ')} | "
            f"{_fmt(lim.get('dt_robust'), '{:g} τ')}, "
            f"×{_fmt(lim.get('margin_robust'), '{:.3g}')} | {obs[0]} | {obs[1]} | "
            f"{_fmt(lim['it_lowest_stable'], '{}')} | "
            f"{_fmt(part['converged']['overlap']['value'], '{:.4f}')} → "
            f"{_fmt(dflt['overlap'] if dflt else None, '{:.4f} d')} |")
    if report.get("full_size"):
        out += ["", "Full-size scenes at those time steps (shortened runs, watchdog only):", "",
                "| scene | dt, it. | run | result | mean / max overlap | watchdog limit |",
                "| --- | --- | --- | --- | --- | --- |"]
        for r in report["full_size"]:
            sched = ", ".join(f"{k} {v:g} τ" for k, v in r["schedule"].items())
            res = ("stable" if r["status"] == "stable" else
                   "stopped: " + r["message"].split(":")[0] + ": " +
                   r["message"].split(":")[1].split("(")[0].strip())
            out.append(f"| `{r['scene']}` | {r['dt']:g} τ, {r['iterations']} | {sched} | {res} | "
                       f"{_fmt(r['overlap'], '{:.4f}')} / {_fmt(r['overlap_max'], '{:.4f}')} d | "
                       f"{r['watchdog_max_overlap']:g} d |")
    cm = report.get("continuum")
    if cm:
        out += ["", "| continuum scheme | CFL limit (refused above) | "
                "accurate grids (L1 ≤ 5 %) | extremes stable / accurate |",
                "| --- | --- | --- | --- |"]
        for s in dict.fromkeys(r["scheme"] for r in cm["cfl"]):
            rs = [r for r in cm["cfl"] if r["scheme"] == s]
            g_ok = [r["n_cells"] for r in cm["grids"] if r["scheme"] == s and r.get("accurate")]
            ex = [r for r in cm["extremes"] if r["scheme"] == s]
            out.append(f"| `{s}` | {rs[0]['cfl_max']:.3g} | "
                       f"{'≥ ' + str(min(g_ok)) + ' cells' if g_ok else 'none'} | "
                       f"{sum(r['status'] == 'stable' for r in ex)}/{len(ex)} stable, "
                       f"{sum(bool(r.get('accurate')) for r in ex)}/{len(ex)} accurate |")
    out += ["", report.get("summary", "")]
    if cm:
        out += ["", _continuum_summary(cm)]
    return "\n".join(out).rstrip() + "\n"


def _continuum_summary(cm):
    """One sentence per finding of the continuum map, from its rows."""
    bits = []
    for s in dict.fromkeys(r["scheme"] for r in cm["cfl"]):
        rs = [r for r in cm["cfl"] if r["scheme"] == s and r["case"] == "avalanche"]
        ok = [r for r in rs if r["status"] == "stable"]
        spread = max((abs(r["error_ratio"] - 1) for r in ok
                      if math.isfinite(r.get("error_ratio", math.nan))), default=math.nan)
        bad = [r["cfl"] for r in cm["cfl"] if r["scheme"] == s and r["status"] == "refused"
               and (r.get("probe", {}).get("status") != "stable"
                    or r["probe"].get("error", 0.0) > TOL)]
        bits.append(f"{s} (limit {rs[0]['cfl_max']:.3g}): the error changes by ≤ "
                    f"{_fmt(100 * spread, '{:.0f}')} % from CFL 0.1 to the limit; past the "
                    f"check it fails from CFL {_fmt(min(bad) if bad else None, '{:.3g}')}")
    ex = cm["extremes"]
    inacc = sorted({f"{r['label']} ({r['scheme']})" for r in ex if not r.get("accurate")})
    unst = [r for r in ex + cm["grids"] if r["status"] != "stable"]
    return ("Continuum: the solver refuses a CFL above each scheme's limit; " + "; ".join(bits)
            + f" (a probe fails when its error of R exceeds {TOL:.0%} or it blows up). "
            + ("Every grid and every parameter extreme ran stably (finite, R ≥ 0, mass to 1e-9)"
               if not unst else f"{len(unst)} grid/extreme runs were unstable")
            + ("; all extremes are accurate to 5 %." if not inacc else
               "; not accurate to 5 % at 200 cells: " + ", ".join(inacc) + "."))


def _plot(report, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from runs.figures import save_figure_atomic

    parts = report["dem"]
    fig, axes = plt.subplots(1, len(parts) + (1 if report.get("continuum") else 0),
                             figsize=(5.0 * (len(parts) + 1), 4.2), squeeze=False)
    for ax, part in zip(axes[0], parts):
        rows = sorted([r for r in part["rows"] if r["scan"] in ("dt", "reference")
                       and r["iterations"] in (part["default"]["iterations"],
                                               part["reference"]["iterations"])],
                      key=lambda r: r["dt"])
        for k, (n, label, _) in enumerate(OBSERVABLES):
            pts = [(r["dt"], abs(r[n + "_dev"]) * 100) for r in rows
                   if r["status"] == "stable" and r["scan"] == "dt"
                   and math.isfinite(r.get(n + "_dev", math.nan))]
            if pts:
                ax.plot(*zip(*pts), "o-", color=f"C{k}", label=label)
            c = part["converged"][n]
            noise = []
            for r in rows:
                if r["status"] != "stable" or r["scan"] != "dt" or not c["value"]:
                    continue
                own = r.get(n + "_err", math.nan)
                own = own if math.isfinite(own) else c["run_error"]
                sig = math.hypot(*(v if math.isfinite(v) else 0.0 for v in (own, c["error"])))
                noise.append((r["dt"], 100 * N_SIGMA * sig / abs(c["value"])))
            if noise:
                ax.plot(*zip(*noise), ":", color=f"C{k}", lw=1,
                        label=f"{N_SIGMA:g}σ statistical ({label})")
        for r in rows:
            if r["status"] == "stopped":
                ax.axvspan(r["dt"], r["dt"] * 1.5, color="0.85")
                ax.annotate("watchdog", (r["dt"], TOL * 100), fontsize=8, rotation=90)
        ax.axhline(TOL * 100, color="k", lw=0.8, ls="--")
        ax.axvline(part["default"]["dt"], color="0.4", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(f"dt (τ), {part['default']['iterations']} iterations")
        ax.set_ylabel("|departure from converged| (%)")
        ax.set_title(part["scene"])
        ax.legend(fontsize=7)
    cm = report.get("continuum")
    if cm:
        ax = axes[0][-1]
        for k, s in enumerate(dict.fromkeys(r["scheme"] for r in cm["cfl"])):
            rs = [r for r in cm["cfl"] if r["scheme"] == s and r["case"] == "avalanche"
                  and r["status"] == "stable"]
            ax.plot([r["cfl"] for r in rs], [100 * r["error"] for r in rs], "o-", color=f"C{k}",
                    label=s)
            ax.axvline(rs[0]["cfl_max"], color=f"C{k}", ls=":", lw=0.8)
        ax.set_xlabel("CFL number (dotted: the limit; refused above)")
        ax.set_ylabel("L1 error of R (% of exact)")
        ax.set_title("continuum avalanche, 200 cells")
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, path)
    plt.close(fig)


def _obs_phrase(part, name, label):
    within, nosig, first = obs_limits(part, name)
    last = part["limits"]["dt_last_stable"]
    if within is not None and within == last:
        return f"{label} stays within 5 % wherever it runs"
    head = (f"{label} stays within 5 % up to {within:g} τ" if within is not None
            else f"{label} leaves 5 % already at {first:g} τ")
    if nosig is None:
        return head + ", beyond its statistical error"
    if nosig == last:
        return head + ", but within 2σ of its statistical error wherever it runs"
    return head + f", beyond 2σ of its statistical error above {nosig:g} τ"


def _summary(report):
    bits = []
    for part in report["dem"]:
        lim, dft = part["limits"], part["default"]
        robust = lim.get("dt_robust")
        bits.append(
            f"`{part['scene']}` is stopped by the watchdog from dt = "
            f"{_fmt(lim['dt_first_stopped'], '{:g}')} τ and runs through with every seed up to "
            f"{_fmt(robust, '{:g}')} τ, so its default {dft['dt']:g} τ sits "
            f"×{_fmt(lim.get('margin_robust'), '{:.3g}')} inside; its "
            + _obs_phrase(part, "angle", "free-surface angle") + "; "
            + _obs_phrase(part, "gamma0", "Γ0"))
        spread = lim.get("angle_seed_scatter_robust")
        ref_spread = part["converged"]["angle"].get("seed_scatter")
        if spread is not None and math.isfinite(spread) and math.isfinite(ref_spread or math.nan):
            resolved = 100 * 2 * spread / part["converged"]["angle"]["value"]
            bits[-1] += (f" (its angle scatters by {spread:.1f}° between seeds at dt = "
                         f"{robust:g} τ against {ref_spread:.1f}° at the reference: one seed per "
                         f"setting resolves departures of about {resolved:.0f} % only)")
    return (". ".join(bits) + ". The overlap grows with dt and is never within 5 % of its "
            "converged value: it is a numerical quantity, shown in d against the watchdog's "
            "limit.")


def _nan(v):
    """JSON nulls back to NaN (write_json_atomic writes NaN as null)."""
    if isinstance(v, dict):
        return {k: _nan(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_nan(x) for x in v]
    return math.nan if v is None else v


def _publish(report, out):
    from dem import write_atomic
    from runs.stages import write_json_atomic

    report = _nan(report)
    report["summary"] = _summary(report) if report["dem"] else ""
    lines = [f"Stability map ({'quick' if report['quick'] else 'full'}; departure Δ from the "
             f"converged value: '*' beyond {TOL:.0%} and {N_SIGMA:g}σ, '~' beyond {TOL:.0%} but "
             f"within {N_SIGMA:g}σ of the statistical error, '?' no value)", ""]
    for part in report["dem"]:
        lines += dem_lines(part) + [""]
    if report.get("full_size"):
        lines += full_size_lines(report["full_size"]) + [""]
    if "continuum" in report:
        lines += continuum_lines(report["continuum"])
    text = "\n".join(lines)
    print()
    print(text)
    out.mkdir(parents=True, exist_ok=True)
    _plot(report, out / "stability.png")
    write_atomic(out / "stability.txt", lambda fh: fh.write(text + "\n"))
    if report["dem"]:
        write_atomic(out / "README-section.md", lambda fh: fh.write(readme_section(report)))
    write_json_atomic(out / RESULT, report)     # last: the result that --force guards
    print(f"\nwrote {out}/stability.{{json,txt,png}}, README-section.md in "
          f"{report['total_wall_time']:.0f} s")
    return 0
