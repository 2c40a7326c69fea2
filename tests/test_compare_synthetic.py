"""The comparison stage without DEM: synthetic fields made from a known continuum solution.

Each test writes a ``fields.h5`` (the coarse-graining's own writer,
:func:`coarse_grain.io.write_fields`) whose layer is an exact continuum solution, a
``solution.h5`` (:func:`continuum.io.write_solution`) holding the same solution, a
``calibration.json`` and, where the comparison reads the trajectory's geometry, a small
trajectory (``tests/cg_synthetic.py``); then runs :mod:`runs.compare`'s drum, heap and
avalanche comparisons. The same solution on both sides must give zero distance and the
solution's own values (𝓡_max, 𝓡 = √(2Q/Γ0), θ_dyn); a known offset of the DEM side
must come back as that offset. (The avalanche's front speed is left out: its measure
is being changed.)

The numbers: d = 2 mm, g = 9.81 m/s², Γ0 = 35 1/s, θ_dyn = 25° (cos²25° = 0.8213938,
Γ = 28.74878 1/s, v_up = 0.3412318 m/s; tests/test_relations.py).
"""
from __future__ import annotations

import json
import math
import types

import numpy as np
import pytest

import cg_synthetic
from coarse_grain.calibrate import UNITS, derived_values
from coarse_grain.fields import FieldSet
from coarse_grain.io import write_fields
from continuum import analytic
from continuum.io import write_json, write_solution
from continuum.params import Parameters

D, G = 0.002, 9.81
GAMMA0, THETA = 35.0, math.radians(25.0)
PARAMS = Parameters(d=D, g=G, gamma0=GAMMA0, theta_dyn=THETA)
EPS = 0.07              # the relative offset put on the DEM side


def write_calibration(path):
    values = derived_values(GAMMA0, THETA, D, G)
    cal = {k: {"value": v, "uncertainty": 0.01 * abs(v), "unit": UNITS[k]}
           for k, v in values.items()}
    cal.update(d={"value": D, "uncertainty": None, "unit": "m"},
               g={"value": G, "uncertainty": None, "unit": "m s-2"}, method={})
    return write_json(path, cal)


def write_layer_fields(cg_dir, x, t, geometry, **layer):
    """``cg_dir/fields.h5``: grid x (m), frames t (s), two rows in z, the given layer."""
    cg_dir.mkdir(parents=True, exist_ok=True)
    nt, nz, nx = len(t), 2, len(x)
    frames, mean, block = np.zeros((nt, nz, nx)), np.zeros((nz, nx)), np.zeros((1, nz, nx))
    fs = FieldSet(x=np.asarray(x, float), z=np.array([0.0, D]), t=np.asarray(t, float),
                  phi=frames, u_rel_x=frames, u_rel_z=frames,
                  **{k: mean for k in ("phi_mean", "rho_mean", "u_x_mean", "u_z_mean",
                                       "u_rel_x_mean", "u_rel_z_mean", "phi_std",
                                       "u_rel_x_std", "u_rel_z_std")},
                  phi_block=block, u_rel_x_block=block, u_rel_z_block=block,
                  geometry=dict(dict(d=D, g=G), **geometry), method={"synthetic": True},
                  layer={k: np.asarray(v, float) for k, v in layer.items()})
    return write_fields(fs, cg_dir / "fields.h5")


def write_model(cont_dir, x, t, h, R, theta, *, case, info):
    cont_dir.mkdir(parents=True, exist_ok=True)
    res = types.SimpleNamespace(
        case=case, model="saint_venant", scheme="synthetic", cfl=0.5, small_slope=False,
        params=PARAMS, t=np.asarray(t, float), x=np.asarray(x, float), h=np.asarray(h, float),
        R=np.asarray(R, float), theta=np.asarray(theta, float), h_exact=None, R_exact=None,
        steps=0, wall_time=0.0, info=info, description="exact solution")
    return write_solution(cont_dir / "solution.h5", res)


def write_trajectory(dem_dir, geometry):
    """A two-grain trajectory whose /parameters/geometry is ``geometry`` (+ d, g)."""
    dem_dir.mkdir(parents=True, exist_ok=True)
    p = np.array([[0.0, 0.0], [D, 0.0]])
    return cg_synthetic.write(dem_dir / "trajectory.h5", [p, p], [np.zeros_like(p)] * 2,
                              geometry=geometry)


# --------------------------------------------------------------------------- drum
L_DRUM, OMEGA, N_DRUM = 0.024, 0.1, 48
STEADY = dict(reached=True, t=10.0, tol=1e-6, window=1.0, residual=1e-8,
              definition="synthetic", unit="1")
#: the interface's tangent: tan θ_dyn + 2 C2·u at u = x − x_centre (a gentle bend, 1/m)
C2 = 2.0


def drum_case(tmp_path, *, scale=1.0, dtheta=0.0):
    """A drum whose DEM layer is the Saint-Venant steady state: 𝓡(X) = √(ω(L² − X²)/Γ0),
    written with Γ0 directly (the comparison derives it from the model's R = √(ω(L² − x²)/Γ)
    and cos θ_dyn); its interface z_i = z0 + tan θ_dyn·u + C2·u², u = X cos θ_dyn, and the
    model's θ the angle of that interface minus ``dtheta``. The DEM's 𝓡 times ``scale``."""
    dx = 2 * L_DRUM / N_DRUM
    x_c = -L_DRUM + (np.arange(N_DRUM) + 0.5) * dx           # cell centres on (−L, L)
    _, R = analytic.drum_steady(x_c, L=L_DRUM, omega=OMEGA, theta_n=THETA, v_up=PARAMS.v_up,
                                flux="quadratic", a=PARAMS.Gamma)
    th_model = np.arctan(math.tan(THETA) + 2 * C2 * x_c * math.cos(THETA)) - dtheta
    write_model(tmp_path / "continuum", x_c, [0.0, 10.0], np.zeros((2, N_DRUM)),
                np.vstack([R, R]), np.vstack([th_model, th_model]), case="drum",
                info=dict(steady=STEADY))
    x0 = 0.05                                               # the drum's centre (fixed frame)
    X = x_c                                                 # the DEM's columns at the cells
    u = X * math.cos(THETA)
    Rp = scale * np.sqrt(OMEGA * (L_DRUM ** 2 - X ** 2) / GAMMA0)
    z_i = 0.03 + math.tan(THETA) * u + C2 * u ** 2
    write_layer_fields(tmp_path / "cg", x0 + u, [0.0, 1.0],
                       dict(kind="drum", center_x=x0, center_z=0.0, omega=OMEGA),
                       R_perp_mean=Rp, z_i_mean=z_i, theta_mean=np.arctan(np.gradient(z_i, x0 + u)),
                       R_perp=np.vstack([Rp, Rp]))
    cal = write_calibration(tmp_path / "calibration.json")
    from runs.compare.drum import compare_drum

    compare_drum(tmp_path / "cg", tmp_path / "continuum", cal, tmp_path / "report")
    return json.loads((tmp_path / "report" / "comparison.json").read_text())


def test_drum_same_solution_zero_distance(tmp_path):
    r = drum_case(tmp_path)
    assert r["R_perp"]["l1_relative"] < 1e-12 and r["R_perp"]["max_relative"] < 1e-12
    assert r["R_perp"]["points"] == 38      # |X| <= 0.8 L: the 38 of 48 cells inside ±19.2 mm
    assert r["theta"]["mean_abs_deg"] < 1e-9 and r["theta"]["max_abs_deg"] < 1e-9
    # the largest 𝓡 in the region, at the cells X = ±dx/2 = ±0.5 mm:
    # √(0.1 × (0.024² − 0.0005²) / 35) = √(0.1 × 5.7575e-4 / 35) = 1.282576e-3 m = 0.641288 d
    assert math.isclose(r["R_perp_max"]["dem_d"], 0.641288, rel_tol=1e-6)
    assert math.isclose(r["R_perp_max"]["model_d"], 0.641288, rel_tol=1e-6)


def test_drum_known_offsets_come_back(tmp_path):
    r = drum_case(tmp_path, scale=1.0 + EPS, dtheta=math.radians(1.5))
    # |(1 + ε)f − f| / |f| = ε, for the L1 and for the maximum
    assert math.isclose(r["R_perp"]["l1_relative"], EPS, rel_tol=1e-9)
    assert math.isclose(r["R_perp"]["max_relative"], EPS, rel_tol=1e-9)
    assert math.isclose(r["R_perp_max"]["dem_d"], 1.07 * 0.641288, rel_tol=1e-6)
    assert math.isclose(r["theta"]["mean_abs_deg"], 1.5, rel_tol=1e-9)
    assert math.isclose(r["theta"]["max_abs_deg"], 1.5, rel_tol=1e-9)


# --------------------------------------------------------------------------- heap
L_HEAP, Q_HEAP, FOOT = 0.1, 1e-4, 0.01


def heap_case(tmp_path, *, scale=1.0, dtheta=0.0):
    """A heap at its steady state: 𝓡 = √(2Q/Γ0) uniform (R = √(2Q/Γ) in the model), the
    interface a line at θ_dyn + ``dtheta``; the DEM's 𝓡 times ``scale``."""
    write_trajectory(tmp_path / "dem", dict(kind="heap", feed_flux=Q_HEAP, base_length=L_HEAP,
                                            foot_x=FOOT))
    x = FOOT + (np.arange(50) + 0.5) * 0.002                  # fixed frame; 2 mm columns
    Rp = np.full_like(x, scale * math.sqrt(2 * Q_HEAP / GAMMA0))
    z_i = 0.005 + math.tan(THETA + dtheta) * (x - FOOT)
    write_layer_fields(tmp_path / "cg", x, [0.0, 1.0], dict(kind="heap"),
                       R_perp_mean=Rp, z_i_mean=z_i)
    x_c = np.linspace(0.0, L_HEAP, 101)
    h, R = analytic.heap_steady(x_c, Q=Q_HEAP, theta_n=THETA, flux="quadratic", a=PARAMS.Gamma,
                                small_slope=False)
    write_model(tmp_path / "continuum", x_c, [0.0, 5.0], np.vstack([h, h]), np.vstack([R, R]),
                np.full((2, len(x_c)), THETA), case="heap", info={})
    cal = write_calibration(tmp_path / "calibration.json")
    from runs.compare.heap import compare_heap

    compare_heap(tmp_path / "cg", tmp_path / "continuum", cal, tmp_path / "report")
    return json.loads((tmp_path / "report" / "comparison.json").read_text())


def test_heap_same_solution_zero_distance(tmp_path):
    r = heap_case(tmp_path)
    # 𝓡 = √(2 × 1e-4 / 35) = √(5.714286e-6) = 2.390457e-3 m = 1.195229 d, both sides
    assert math.isclose(r["R_perp_mean"]["model_d"], 1.195229, rel_tol=1e-6)
    assert math.isclose(r["R_perp_mean"]["dem_d"], 1.195229, rel_tol=1e-6)
    assert r["R_perp"]["l1_relative"] < 1e-12 and r["R_perp_continuum"]["l1_relative"] < 1e-12
    assert r["R_perp"]["points"] == 30       # 0.2 L <= x <= 0.8 L: 21, 23, ..., 79 mm
    assert math.isclose(r["theta"]["dem"], 25.0, rel_tol=1e-9)
    assert abs(r["theta"]["difference"]) < 1e-9
    assert math.isclose(r["feed_flux"]["value"], 1e-4, rel_tol=1e-12)


def test_heap_known_offsets_come_back(tmp_path):
    r = heap_case(tmp_path, scale=1.0 + EPS, dtheta=math.radians(2.0))
    assert math.isclose(r["R_perp"]["l1_relative"], EPS, rel_tol=1e-9)
    assert math.isclose(r["R_perp_continuum"]["l1_relative"], EPS, rel_tol=1e-9)
    assert math.isclose(r["R_perp_mean"]["dem_d"], 1.07 * 1.195229, rel_tol=1e-6)
    assert math.isclose(r["theta"]["difference"], 2.0, rel_tol=1e-9)


# --------------------------------------------------------------------------- avalanche
L_AV, DTHETA_AV = 0.1, math.radians(3.0)


def avalanche_case(tmp_path, *, scale_R=1.0, scale_h=1.0):
    """The Saint-Venant avalanche on a straight slope θ_dyn + 3° (continuum.analytic.avalanche,
    quadratic flux, small slopes), on 101 columns and 41 frames over 0.4 s, as the DEM's
    layer (z_s = h + R, R) and as the model's solution; the DEM's R and h times the scales."""
    write_trajectory(tmp_path / "dem", dict(kind="avalanche", tilt_time=0.0, base_length=L_AV,
                                            effective_angle=0.0, pile_angle=0.0))
    x = np.linspace(0.0, L_AV, 101)
    t = np.linspace(0.0, 0.4, 41)
    h, R = (np.array(a) for a in zip(*(
        analytic.avalanche(x, tk, L=L_AV, theta_n=THETA, dtheta=DTHETA_AV, v_up=PARAMS.v_up,
                           flux="quadratic", a=PARAMS.Gamma) for tk in t)))
    write_layer_fields(tmp_path / "cg", x, t, dict(kind="avalanche"),
                       z_s=scale_h * h + scale_R * R, R=scale_R * R)
    info = dict(L_eff=L_AV, theta_n=THETA, theta0=THETA + DTHETA_AV, dtheta=DTHETA_AV,
                small_slope=True, R_max=0.0, R_max_small_slope=0.0, front_speed=PARAMS.v_up)
    write_model(tmp_path / "continuum", x, t, h, R, np.full_like(h, THETA), case="avalanche",
                info=info)
    cal = write_calibration(tmp_path / "calibration.json")
    from runs.compare.avalanche import compare

    compare(tmp_path / "cg", tmp_path / "continuum", cal, tmp_path / "report")
    return json.loads((tmp_path / "report" / "comparison.json").read_text()), h, R


def test_avalanche_same_solution_zero_distance(tmp_path):
    r, h, R = avalanche_case(tmp_path)
    assert r["R"]["l1_relative"] < 1e-12 and r["h"]["l1_relative"] < 1e-12
    assert r["erosion"]["l1_relative"] < 1e-12
    assert r["R_max"]["dem"] == r["R_max"]["model"]
    # the smoothed largest R lies below the exact one (a median of a peaked field) and
    # close to it: the exact peak (g/Γ²)[√(1 + 2Γ²δθL/g) − 1] would be 4.414911e-3 m on a
    # slope reached by the front, here the largest of the frames
    assert 0.8 * R.max() <= r["R_max"]["model"] <= R.max()
    assert r["times"]["frames"] == 41


def test_avalanche_known_offsets_come_back(tmp_path):
    r0, _, _ = avalanche_case(tmp_path / "a")
    r, _, _ = avalanche_case(tmp_path / "b", scale_R=1.0 + EPS)
    # a running median commutes with a positive factor: the smoothed DEM R is (1 + ε) times
    # the model's, so both error figures and the peak carry ε exactly
    assert math.isclose(r["R"]["l1_relative"], EPS, rel_tol=1e-9)
    assert math.isclose(r["R"]["max_relative"], EPS, rel_tol=1e-9)
    assert math.isclose(r["R_max"]["dem"], 1.07 * r0["R_max"]["model"], rel_tol=1e-12)
    assert r["h"]["l1_relative"] < 1e-12                  # z_s − R: h untouched
    r, _, _ = avalanche_case(tmp_path / "c", scale_h=1.0 + EPS)
    assert math.isclose(r["h"]["l1_relative"], EPS, rel_tol=1e-9)
    assert math.isclose(r["erosion"]["l1_relative"], EPS, rel_tol=1e-9)
    assert r["R"]["l1_relative"] < 1e-12
