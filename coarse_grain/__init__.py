"""The coarse-graining stage: from grain trajectories to h, R, θ, velocity profiles, Γ0, μ_dyn.

It reads any trajectory in the suite's H5MD layout (:mod:`dem.h5md`; Pymunk is
never imported) and follows MercuryCG's decomposition: coordinates (a regular
(x, z) grid in the fixed frame of docs/design.md) × kernel (Gaussian or Lucy, width
w ~ d) × fields (φ, ρ, u, σ) × time window. The Python API is freud-like:

>>> from coarse_grain import KernelFields, Calibration            # doctest: +SKIP
>>> cg = KernelFields("gaussian", width_d=0.5, spacing_d=0.25, window=(2.0, 6.0))
>>> cal = Calibration(interface="fit").compute(cg.compute("trajectory.h5").fields)
>>> cal.values["gamma0_dimensionless"]                            # (value, uncertainty, unit)

and :func:`coarse_grain_trajectory` / :func:`calibrate_directory` are the two
file-to-file stages behind ``avalanche coarse-grain`` and ``avalanche calibrate``.
"""
from __future__ import annotations

from pathlib import Path

from coarse_grain.errors import CoarseGrainError

#: the public names and the module of each, imported when first used (PEP 562): the
#: command line's start-up and ``avalanche --help`` do not pay for scipy and numba
_LAZY = {
    **dict.fromkeys(("Calibration", "fit_profile", "sample_normal"), "calibrate"),
    **dict.fromkeys(("combine_calibrations", "combine_estimates", "mean_fields"), "combine"),
    **dict.fromkeys(("FieldSet", "KernelFields"), "fields"),
    "save_figure": "figures:_save",
    "FixedFrame": "frame",
    **dict.fromkeys(("read_fields", "write_fields", "write_json", "trajectory_id"), "io"),
    **dict.fromkeys(("KERNELS", "cutoff", "spread_contacts", "spread_grains"), "kernels"),
    **dict.fromkeys(("Locality", "flowing_blocks", "mu_law", "inertial_law"), "locality"),
    **dict.fromkeys(("ModelFit", "fit_directory", "fit_gamma", "fit_vd", "rolling_flux"),
                    "model_fits"),
    **dict.fromkeys(("InclineFlow", "fit_h_stop", "fit_h_stop_thick", "fit_linear_mu",
                     "fit_mu_I", "fit_phi_I", "fit_stop_outcomes", "mu_I", "tan_theta_stop",
                     "tan_theta_stop_nonlocal"), "rheology"),
    **dict.fromkeys(("INTERFACES", "FlowingLayer", "bulk_phi", "free_surface"), "surface"),
}
#: the submodules that are part of the public face: the kernels (their benchmark times them)
PUBLIC_SUBMODULES = ("kernels",)


def __getattr__(name):
    import importlib

    target = _LAZY.get(name)
    if target is None:
        if name in PUBLIC_SUBMODULES:
            return importlib.import_module(f"coarse_grain.{name}")
        raise AttributeError(f"module 'coarse_grain' has no attribute {name!r}")
    module, _, attr = target.partition(":")
    value = getattr(importlib.import_module(f"coarse_grain.{module}"), attr or name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_LAZY))

#: the public face: what the other parts of the suite (runs/) may use of this stage
__all__ = [
    "CoarseGrainError", "DEFAULT_WIDTH_D", "FIELDS_FILE", "CALIBRATION_FILE",
    "coarse_grain_trajectory", "calibrate_directory", "layer_fields",
    *_LAZY, *PUBLIC_SUBMODULES,
]

#: default kernel width in d: the Gaussian's standard deviation, Lucy's cutoff
#: (both give a standard deviation per direction of about d/2)
DEFAULT_WIDTH_D = {"gaussian": 0.5, "lucy": 1.5}

FIELDS_FILE = "fields.h5"
CALIBRATION_FILE = "calibration.json"


def _refuse(paths, force):
    if force:
        return
    for p in paths:
        if Path(p).exists():
            raise FileExistsError(f"{p} exists; pass --force to overwrite it")


def layer_fields(fields, interface="fit", progress=False):
    """Surface/interface per frame and for the mean: the ``layer`` dict of a FieldSet."""
    from coarse_grain.surface import FlowingLayer

    names = ("z_s", "z_i", "h", "R", "R_perp", "theta_x")
    per = {n: [] for n in names}
    mean = FlowingLayer(interface=interface).compute(
        fields.x, fields.z, fields.phi_mean, fields.u_rel_x_mean, fields.u_rel_z_mean,
        fields.geometry, require_flow=False)
    # one bulk packing fraction, the time average's, defines every frame's surface
    layer = FlowingLayer(interface=interface, phi_bulk=mean.phi_bulk)
    it = range(len(fields.t))
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="surface/interface", unit="frame", leave=False)
    for k in it:
        layer.compute(fields.x, fields.z, fields.phi[k], fields.u_rel_x[k], fields.u_rel_z[k],
                      fields.geometry, require_flow=False)
        for n in names:
            per[n].append(getattr(layer, n))
    import numpy as np

    out = {}
    for n in names:
        key = "theta" if n == "theta_x" else n
        out[key] = np.stack(per[n])
        out[key + "_mean"] = getattr(mean, n)
    return out, mean


def coarse_grain_trajectory(trajectory, out_dir, *, kernel="gaussian", width_d=None,
                            spacing_d=0.25, window=None, stride=1, n_blocks=4, extent=None,
                            interface="fit", max_snapshots=200, force=False, progress=False,
                            figures=True):
    """``trajectory.h5`` → ``out_dir/fields.h5`` (+ ``fields.png``); returns the KernelFields."""
    from coarse_grain.fields import KernelFields
    from coarse_grain.io import write_fields

    out_dir = Path(out_dir)
    targets = [out_dir / FIELDS_FILE] + ([out_dir / "fields.png"] if figures else [])
    _refuse(targets, force)
    if not Path(trajectory).exists():
        raise FileNotFoundError(2, "no such trajectory", str(trajectory))
    width_d = DEFAULT_WIDTH_D.get(kernel, 0.5) if width_d is None else width_d
    cg = KernelFields(kernel, width_d=width_d, spacing_d=spacing_d, window=window, stride=stride,
                      n_blocks=n_blocks, extent=extent, max_snapshots=max_snapshots,
                      progress=progress).compute(trajectory)
    fields = cg.fields
    fields.layer, mean = layer_fields(fields, interface=interface, progress=progress)
    fields.method["layer_interface"] = interface
    out_dir.mkdir(parents=True, exist_ok=True)
    write_fields(fields, out_dir / FIELDS_FILE)
    if figures:
        from coarse_grain.figures import fields_figure
        fields_figure(fields, mean, out_dir / "fields.png")
    return cg


def calibrate_directory(directory, *, interface="fit", band=(0.2, 0.8), n_profiles=5,
                        force=False, figures=True, **options):
    """``DIR/fields.h5`` → ``DIR/calibration.json`` (+ profile and h, R figures).

    Returns the :class:`Calibration`.
    """
    from coarse_grain.calibrate import Calibration
    from coarse_grain.io import read_fields, write_json

    directory = Path(directory)
    if not directory.is_dir():
        raise CoarseGrainError(f"{directory}: not a directory (expected the output of "
                               "`avalanche coarse-grain`)")
    if not (directory / FIELDS_FILE).exists():
        raise CoarseGrainError(f"{directory}: no {FIELDS_FILE} (run `avalanche coarse-grain "
                               f"TRAJECTORY -o {directory}` first)")
    targets = [directory / CALIBRATION_FILE]
    if figures:
        targets += [directory / "profile.png", directory / "h_R.png"]
    _refuse(targets, force)
    fields = read_fields(directory / FIELDS_FILE)
    cal = Calibration(interface=interface, band=band, n_profiles=n_profiles,
                      **options).compute(fields)
    write_json(cal.to_dict(), directory / CALIBRATION_FILE)
    if figures:
        from coarse_grain.figures import h_R_figure, profile_figure
        profile_figure(cal, fields, directory / "profile.png")
        h_R_figure(fields, cal.layer, directory / "h_R.png")
    return cal
