"""PNG figures of the coarse-graining stage (matplotlib, Agg), written atomically.

* ``fields.png``: φ and |u − u_static| (time averages) with the free surface and
  the static/rolling interface drawn on them;
* ``profile.png``: v_X(Z) at each position along the slope, the scatter over
  time blocks, and the linear fits with their Γ0·√(d/g);
* ``h_R.png``: h(x) and R(x) along the slope.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path):
    from dem.atomic import atomic_file

    path = Path(path)
    with atomic_file(path, ".png") as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    _plt().close(fig)
    return path


def fields_figure(fields, layer, path):
    """φ and |u_rel| with z_s and z_i, lengths in d."""
    plt = _plt()
    d = fields.geometry["d"]
    x, z = fields.x / d, fields.z / d
    speed = np.hypot(fields.u_rel_x_mean, fields.u_rel_z_mean) / math.sqrt(fields.geometry["g"] * d)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for ax, data, label, cmap in ((axes[0], fields.phi_mean, "φ", "viridis"),
                                  (axes[1], speed, "|u − u_static| / √(g d)", "magma")):
        im = ax.pcolormesh(x, z, data, shading="nearest", cmap=cmap)
        fig.colorbar(im, ax=ax, label=label)
        ax.plot(x, layer.z_s / d, "w-", lw=1.2, label="free surface z_s")
        ax.plot(x, layer.z_i / d, "c--", lw=1.5, label=f"interface z_i ({layer.interface})")
        ax.set_xlabel("x / d")
        ax.set_aspect("equal")
    axes[0].set_ylabel("z / d")
    axes[0].legend(loc="lower right", fontsize=8)
    m = fields.method
    fig.suptitle(f"time average {m['time_window_s'][0]:.3g}–{m['time_window_s'][1]:.3g} s, "
                 f"{m['n_frames']} frames, {m['kernel']} w = {m['kernel_width_d']:g} d")
    return _save(fig, path)


def profile_figure(cal, fields, path):
    """v_X(Z) profiles with the block scatter and the fits."""
    plt = _plt()
    d, g = fields.geometry["d"], fields.geometry["g"]
    pr = cal.profiles
    Z = pr["Z"] / d
    fig, ax = plt.subplots(figsize=(6, 5))
    vs = math.sqrt(g * d)
    for k, xp in enumerate(pr["x_p"]):
        v = -pr["v_X"][k] / vs
        line, = ax.plot(v, Z, ".", ms=3, label=f"x = {xp / d:.1f} d")
        err = pr["v_X_std"][k] / vs
        ax.fill_betweenx(Z, v - err, v + err, color=line.get_color(), alpha=0.2, lw=0)
        f = pr["fits"][k]
        if np.isfinite(f["gamma0"]):
            zz = np.linspace(f["Z0"], f["Z_range"][1], 20)
            ax.plot(f["gamma0"] * (zz - f["Z0"]) / vs, zz / d, "-", color=line.get_color(),
                    lw=1.5)
    vals = cal.values
    g0 = vals["gamma0_dimensionless"]
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("−v_X / √(g d)")
    ax.set_ylabel("Z / d")
    ax.set_title(f"Γ0·√(d/g) = {g0[0]:.3f} ± {g0[1]:.3f}, "
                 f"R² ≥ {cal.method['fit_r2_min']:.3f}")
    ax.legend(fontsize=8)
    return _save(fig, path)


def h_R_figure(fields, layer, path):
    """h(x), R(x) and 𝓡(x) along the slope, in d."""
    plt = _plt()
    d = fields.geometry["d"]
    x = fields.x / d
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(x, layer.h / d, "-", label="h (static height)")
    ax.plot(x, layer.R / d, "-", label="R (rolling, vertical)")
    ax.plot(x, layer.R_perp / d, "--", label="R⊥ = R cos θ (normal to the flow)")
    ax.set_xlabel("x / d")
    ax.set_ylabel("/ d")
    ax.set_title(f"θ_dyn = {math.degrees(layer.theta):.2f}°, interface: {layer.interface}")
    ax.legend()
    return _save(fig, path)
