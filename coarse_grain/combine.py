"""Replicas combined: one calibration and one mean profile from R independent runs of a scene.

R replicas (the same scene with seeds seed, seed+1, ..., seed+R−1) are calibrated each
as a single run is (:class:`~coarse_grain.calibrate.Calibration`: a value from the
window's mean fields, its uncertainty the standard error over n contiguous time
blocks). :func:`combine_calibrations` makes one ``calibration.json`` of them:

value
    the mean over the replicas of Γ0, θ_dyn and the cross-checks (``gamma0_flux``,
    ``mu_stress``); the derived values (Γ0·√(d/g), μ_dyn, Γ, v_up, θ_n) are computed
    from the combined Γ0 and θ_dyn (:func:`~coarse_grain.calibrate.derived_values`), so
    the file keeps the relations of section 4.1 that the continuum's loader checks (the
    mean of a derived value differs from the value of the means by O(σ²), well inside σ).
uncertainty (:func:`combine_estimates`, per quantity, on its R per-replica values)
    Two estimates of the variance σ² of one replica's value exist: the scatter of the
    R replica values, s² (R−1 degrees of freedom; the replicas are independent by
    construction, whatever the time correlations within a run), and each replica's
    squared block error u_k² (n_k−1 degrees of freedom; right only if its blocks are
    independent). When they agree (an F test of s² against the pooled u², at the 5 %
    level) the blocks are taken as independent and every block of every replica is
    pooled: σ² = [(R−1)·s² + Σ(n_k−1)·u_k²] / [R−1 + Σ(n_k−1)], the uncertainty σ/√R
    (R·(n−1) + R−1 = R·n − 1 degrees of freedom: the R×n block values pooled). When the
    replicas scatter more than their blocks say, the blocks are correlated (or the
    replicas differ) and the uncertainty is the standard error of the R replica
    values alone, s/√R. Either way it shrinks as 1/√R.

:func:`mean_fields` averages the replicas' coarse-grained fields on their common grid:
the profile the drum's comparison is made against.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from coarse_grain.calibrate import MEASURED_CROSS_CHECKS, derived_values
from coarse_grain.errors import CoarseGrainError
from coarse_grain.fields import FieldSet

#: the F test's level: below it the replicas' scatter contradicts their block errors
CONSISTENCY_LEVEL = 0.05

RULE = ("value: mean over the replicas (derived values from the combined gamma0 and "
        "theta_dyn); uncertainty: every block of every replica pooled, sigma/sqrt(R) with "
        "sigma^2 = [(R-1) s^2 + sum (n_k-1) u_k^2] / [R-1 + sum (n_k-1)], when the scatter s "
        "of the R replica values agrees with their block errors u_k (F test at 5 %); "
        "otherwise the standard error of the R replica values, s/sqrt(R)")


def combine_estimates(values, uncertainties, n_blocks):
    """One value and its uncertainty from R independent estimates (see the module doc).

    Parameters
    ----------
    values : array_like (R,)
        Each replica's value (any unit).
    uncertainties : array_like (R,)
        Each replica's standard error over its time blocks (same unit; NaN: none).
    n_blocks : array_like (R,) of int
        Blocks behind each uncertainty.

    Returns
    -------
    dict
        ``value`` (the mean), ``uncertainty`` (same unit), ``rule`` ("pooled blocks",
        "between replicas" or "single replica"), ``F`` and ``p`` of the consistency
        test (None when not made) and ``dof`` of the variance estimate.
    """
    from scipy import stats

    v = np.asarray(values, dtype=float)
    u = np.asarray(uncertainties, dtype=float)
    n = np.asarray(n_blocks, dtype=float)
    R = v.size
    if R == 0 or not np.all(np.isfinite(v)):
        return dict(value=math.nan, uncertainty=math.nan, rule="undefined", F=None, p=None,
                    dof=0)
    mean = float(v.mean())
    if R == 1:
        return dict(value=mean, uncertainty=float(u[0]), rule="single replica", F=None,
                    p=None, dof=int(max(n[0] - 1, 0)))
    s2 = float(v.var(ddof=1))
    ok = np.isfinite(u) & (n >= 2)
    w_dof = float((n[ok] - 1).sum())
    between = dict(value=mean, uncertainty=math.sqrt(s2 / R), rule="between replicas",
                   F=None, p=None, dof=R - 1)
    if w_dof == 0:
        return between
    w2 = float(((n[ok] - 1) * u[ok] ** 2).sum() / w_dof)
    if w2 == 0.0:
        return between if s2 > 0 else dict(between, rule="pooled blocks", dof=int(R - 1 + w_dof))
    F = s2 / w2
    p = float(stats.f.sf(F, R - 1, w_dof))
    if p < CONSISTENCY_LEVEL:
        return dict(between, F=F, p=p)
    pooled = ((R - 1) * s2 + w_dof * w2) / (R - 1 + w_dof)
    return dict(value=mean, uncertainty=math.sqrt(pooled / R), rule="pooled blocks", F=F,
                p=p, dof=int(R - 1 + w_dof))


def _entry(cal, key):
    e = cal.get(key)
    if not isinstance(e, dict) or e.get("value") is None:
        return math.nan, math.nan
    u = e.get("uncertainty")
    return float(e["value"]), (math.nan if u is None else float(u))


def combine_calibrations(cals, seeds=None):
    """The combined ``calibration.json`` content of R replicas' (see the module doc).

    Parameters
    ----------
    cals : list of dict
        Each replica's ``calibration.json`` content, in replica order.
    seeds : list of int, optional
        The replicas' seeds, recorded in ``method``.

    Returns
    -------
    dict
        Entries ``{value, uncertainty, unit}`` as :meth:`Calibration.to_dict` writes them
        (the same keys, in the same order) and ``method``: the first replica's, with
        ``replicas``, ``seeds``, ``combination`` (the rule, and per quantity the rule
        taken, F, p and degrees of freedom), ``per_replica`` (every replica's values and
        uncertainties) and ``uncertainty`` saying how it was combined.
    """
    from coarse_grain.calibrate import _clean, _num

    if not cals:
        raise CoarseGrainError("no replica calibration to combine")
    keys = [k for k in cals[0] if k != "method"]
    n = [int(c.get("method", {}).get("n_blocks_usable", c.get("method", {}).get("n_blocks", 0)))
         for c in cals]
    per, est = {}, {}
    for k in keys:
        vu = [_entry(c, k) for c in cals]
        per[k] = dict(value=[x for x, _ in vu], uncertainty=[y for _, y in vu])
        est[k] = combine_estimates(per[k]["value"], per[k]["uncertainty"], n)
    d, g = cals[0]["d"]["value"], cals[0]["g"]["value"]
    cross = {k: est[k]["value"] for k in MEASURED_CROSS_CHECKS if k in est}
    value = derived_values(est["gamma0"]["value"], math.radians(est["theta_dyn"]["value"]),
                           d, g, **cross)
    value.update(d=d, g=g)
    out = {k: {"value": _num(value[k]), "uncertainty": _num(est[k]["uncertainty"]),
               "unit": cals[0][k]["unit"]} for k in keys}
    method = dict(cals[0].get("method", {}))
    R = len(cals)
    rules = sorted({est[k]["rule"] for k in ("gamma0", "theta_dyn")})
    method.update(
        uncertainty=f"combined over {R} replicas ({' / '.join(rules)} for gamma0 and "
                    f"theta_dyn); each replica's: standard error over its time blocks",
        replicas=R,
        seeds=list(seeds) if seeds is not None else None,
        combination=dict(rule=RULE, consistency_level=CONSISTENCY_LEVEL,
                         n_blocks_usable=n,
                         per_quantity={k: {f: est[k][f] for f in ("rule", "F", "p", "dof")}
                                       for k in keys}),
        per_replica=per)
    out["method"] = _clean(method)
    return out


def mean_fields(fieldsets, labels=None):
    """The replicas' :class:`FieldSet` averaged on their common grid.

    The time averages (fields and the ``layer`` means: 𝓡, θ, z_i... of each replica's
    mean fields) are averaged over the replicas with equal weights, NaN where no replica
    has a value; standard deviations over frames are pooled (the mean of the variances
    plus the variance of the means); the block means of every replica are kept
    (R·n blocks); the per-frame arrays are every R-th snapshot of each replica, one
    after the other, so the file is the size of one replica's (``t`` restarts at each
    replica). ``labels`` (e.g. the replicas' trajectories) go to ``method``.
    """
    fs = list(fieldsets)
    if not fs:
        raise CoarseGrainError("no replica fields to average")
    first, R = fs[0], len(fs)
    for k, f in enumerate(fs[1:], start=2):
        if not (np.array_equal(f.x, first.x) and np.array_equal(f.z, first.z)):
            raise CoarseGrainError(f"replica {k}'s fields are on another grid than replica 1's: "
                                   "coarse-grain the replicas with the same options")

    def mean(arrays):
        with warnings.catch_warnings():   # all-NaN nodes (outside the pile)
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmean(np.stack(arrays), axis=0)

    def frames(name, source=lambda f, n: getattr(f, n)):
        return np.concatenate([np.asarray(source(f, name))[::R] for f in fs])

    means = {n: mean([getattr(f, n) for f in fs]) for n in
             ("phi_mean", "rho_mean", "u_x_mean", "u_z_mean", "u_rel_x_mean", "u_rel_z_mean")}
    for n in ("phi", "u_rel_x", "u_rel_z"):
        m = np.stack([getattr(f, n + "_mean") for f in fs])
        var = np.stack([getattr(f, n + "_std") ** 2 for f in fs])
        means[n + "_std"] = np.sqrt(var.mean(axis=0) + m.var(axis=0))
    blocks = {n: np.concatenate([getattr(f, n) for f in fs])
              for n in ("phi_block", "u_rel_x_block", "u_rel_z_block")}
    stress = stress_block = None
    if all(f.stress is not None for f in fs):
        stress = {c: mean([f.stress[c] for f in fs]) for c in first.stress}
        stress_block = {c: np.concatenate([f.stress_block[c] for f in fs])
                        for c in first.stress_block}
    layer = None
    if all(f.layer for f in fs):
        layer = {}
        for key in first.layer:
            if key.endswith("_mean"):
                layer[key] = mean([f.layer[key] for f in fs])
            else:
                layer[key] = frames(key, lambda f, n: f.layer[n])
    t = frames("t")
    method = dict(first.method, replicas=R, trajectory=None,
                  replica_trajectories=list(labels) if labels is not None else None,
                  n_snapshots=int(t.size), n_blocks=int(blocks["phi_block"].shape[0]),
                  replica_mean="time averages and layer means averaged over the replicas "
                               "(equal weights); blocks of every replica; every R-th snapshot "
                               "of each replica")
    return FieldSet(x=first.x, z=first.z, t=t, phi=frames("phi"), u_rel_x=frames("u_rel_x"),
                    u_rel_z=frames("u_rel_z"), **means, **blocks, geometry=dict(first.geometry),
                    method=method, stress=stress, stress_block=stress_block, layer=layer)
