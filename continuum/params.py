"""Physical parameters of the continuum models, from ``calibration.json`` or defaults.

``calibration.json`` (written by ``coarse_grain.calibrate``) holds top-level keys
``gamma0`` (1/s), ``gamma0_dimensionless``, ``theta_dyn`` (deg), ``mu_dyn``,
``Gamma`` (1/s), ``v_up`` (m/s), ``theta_n`` (deg), each
``{"value": float, "uncertainty": float, "unit": str}``, plus ``method`` (dict);
optionally ``d`` (m) and ``g`` (m/s²). The paper's section 4.1 relations fill what
is missing: Γ = Γ0·cos²θ_dyn, v_up = g/(Γ0·cos²θ_dyn), θ_n = θ_dyn = arctan μ_dyn.

Without a file: d = 2 mm, g = 9.81 m/s², Γ0 = 0.5·√(g/d), θ_dyn = 25°.

Two parameters of the BCRE models come from their own fits to the grains
(:mod:`coarse_grain.model_fits`, written by ``avalanche validate``): the constant
downhill velocity of (saturated) BCRE, ``v_d`` (m/s), and the BCRE collision
frequency ``gamma`` = γ (1/s). A file without them gets documented defaults,
v_d = Γ·R_ref/2 (the mean velocity of a linear profile of thickness R_ref = 10·d)
and γ = v_up/d (so that v_up = γ·λ with a screening length of one grain), and
:attr:`Parameters.invented` names them: they are not measurements.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from continuum.errors import ContinuumError

D_DEFAULT = 0.002  # m
G_DEFAULT = 9.81  # m/s²
THETA_DYN_DEFAULT_DEG = 25.0


@dataclass(frozen=True)
class Parameters:
    """Parameters of all models, SI units, angles in rad.

    d (m), g (m/s²), gamma0 = Γ0 (1/s), theta_dyn (rad), Gamma = Γ (1/s),
    v_up (m/s), theta_n (rad), v_d (m/s), gamma = γ (1/s), lam = λ (m, 0: pure law),
    theta_max (rad, ≥ θ_n; a static pile flows only at or above it).
    """

    d: float = D_DEFAULT
    g: float = G_DEFAULT
    gamma0: float = 0.5 * math.sqrt(G_DEFAULT / D_DEFAULT)
    theta_dyn: float = math.radians(THETA_DYN_DEFAULT_DEG)
    Gamma: float = float("nan")
    v_up: float = float("nan")
    theta_n: float = float("nan")
    v_d: float = float("nan")
    gamma: float = float("nan")
    lam: float = 0.0
    theta_max: float = float("nan")
    source: str = "defaults"
    #: the parameters filled with an invented default (v_d, gamma), not given or fitted
    invented: tuple = ()
    #: the grains' measured law (:class:`Rheology`) for the μ(I) model, else None
    rheology: object = None

    def __post_init__(self):
        object.__setattr__(self, "invented", tuple(
            name for name in ("v_d", "gamma")
            if name in self.invented or math.isnan(getattr(self, name))))

        def fill(name, value):
            if math.isnan(getattr(self, name)):
                object.__setattr__(self, name, float(value))

        fill("Gamma", self.gamma0 * math.cos(self.theta_dyn) ** 2)
        fill("v_up", self.g / (self.gamma0 * math.cos(self.theta_dyn) ** 2))
        fill("theta_n", self.theta_dyn)
        fill("v_d", self.Gamma * 10.0 * self.d / 2.0)
        fill("gamma", self.v_up / self.d)
        fill("theta_max", self.theta_n)
        for name in ("d", "g", "gamma0", "Gamma", "v_up", "v_d", "gamma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ContinuumError(f"parameter {name} must be a positive number, got {v!r}")
        if not (math.isfinite(self.lam) and self.lam >= 0.0):
            raise ContinuumError(f"screening length lam must be >= 0, got {self.lam!r}")
        for name in ("theta_dyn", "theta_n", "theta_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and -math.pi / 2 < v < math.pi / 2):
                raise ContinuumError(f"angle {name} must be in (-90, 90) degrees, got {v!r} rad")
        if self.theta_max < self.theta_n:
            raise ContinuumError("theta_max must not be below theta_n")
        if self.rheology is not None and not isinstance(self.rheology, Rheology):
            raise ContinuumError(f"rheology must be a Rheology, got {type(self.rheology).__name__}")

    def with_(self, **changes) -> "Parameters":
        """A copy with some fields changed (derived fields are not recomputed; a changed
        invented parameter is no longer invented)."""
        invented = tuple(n for n in self.invented if n not in changes)
        return replace(self, **dict(dict(invented=invented), **changes))

    def as_dict(self) -> dict:
        """Plain dict with units, for file attributes."""
        units = {"d": "m", "g": "m/s^2", "gamma0": "1/s", "theta_dyn": "rad", "Gamma": "1/s",
                 "v_up": "m/s", "theta_n": "rad", "v_d": "m/s", "gamma": "1/s", "lam": "m",
                 "theta_max": "rad"}
        out = {}
        for k, v in asdict(self).items():
            if k == "rheology" and v is None:
                continue  # only the μ(I) model carries the law
            out[k] = {"value": v, "unit": units[k]} if k in units else v
        return out


#: the entries of ``calibration.json`` (``coarse_grain.calibrate`` writes them all; the
#: heap adds ``gamma0_flux``, a run with stresses ``mu_stress``); ``method`` is free-form
CALIBRATION_KEYS = ("d", "g", "gamma0", "gamma0_dimensionless", "theta_dyn", "mu_dyn", "Gamma",
                    "v_up", "theta_n", "v_d", "gamma", "gamma0_flux", "mu_stress")
#: the fields of one entry, ``{"value": ..., "uncertainty": ..., "unit": ...}``
ENTRY_FIELDS = ("value", "uncertainty", "unit")
#: entries the continuum does not use: a number or null (not measured), any sign
_CROSS_CHECKS = ("gamma0_flux", "mu_stress")
#: relative tolerance of the consistency checks beyond the written rounding: the file's
#: derived values are floats computed from the same measured ones (agreement to ~1e-15)
REL_TOL = 1e-6


def _value(cal, key, path):
    entry = cal[key]
    if isinstance(entry, dict):
        entry = entry.get("value")
    if isinstance(entry, bool) or not isinstance(entry, (int, float)) or not math.isfinite(entry):
        raise ContinuumError(f"{path}: key {key!r} has no finite numeric 'value'")
    return float(entry)


def _check_keys(cal, path):
    """Unknown top-level keys (a misspelled one would be silently ignored) and entries."""
    import difflib

    known = CALIBRATION_KEYS + ("method",)
    for key, entry in cal.items():
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ContinuumError(f"{path}: unknown key {key!r}{hint}; known: {', '.join(known)}")
        if key == "method":
            continue
        if isinstance(entry, dict):
            unc = entry.get("uncertainty")
            if unc is not None and (isinstance(unc, bool) or not isinstance(unc, (int, float))
                                    or not math.isfinite(unc) or unc < 0):
                raise ContinuumError(f"{path}: {key}.uncertainty = {unc!r}; allowed: a finite "
                                     "number >= 0, or null (not measured)")
        if key in _CROSS_CHECKS:
            value = entry.get("value") if isinstance(entry, dict) else entry
            if value is not None:
                _value(cal, key, path)


def _check_ranges(get, path):
    """Every used value positive and finite, the angles in (0°, 90°)."""
    for key, v in get.items():
        if key in ("theta_dyn", "theta_n"):
            if not 0.0 < v < 90.0:
                raise ContinuumError(f"{path}: {key} = {v!r} deg; allowed: 0 < {key} < 90")
        elif key not in _CROSS_CHECKS and not v > 0.0:
            raise ContinuumError(f"{path}: {key} = {v!r}; allowed: > 0")


def _rounding(v):
    """Half a unit in the last digit of ``v`` as written (the shortest repr of a float)."""
    from decimal import Decimal

    return 0.5 * 10.0 ** Decimal(repr(v)).as_tuple().exponent


def _check_relation(path, key, get, relation, expected, inputs):
    """Refuse ``get[key]`` unless it equals ``expected(get)`` within the rounding.

    The allowance is the written rounding of ``get[key]`` plus the change of
    ``expected`` when each of its measured ``inputs`` moves by its own written
    rounding (a hand-written file: 33.4 for Γ = 33.38), and at least ``REL_TOL``
    relative (files written by ``coarse_grain.calibrate``: every digit kept).
    """
    value, want = get[key], expected(get)
    allowed = _rounding(value)
    for name in inputs:
        allowed += abs(expected(dict(get, **{name: get[name] + _rounding(get[name])})) - want)
    allowed = max(allowed, REL_TOL * abs(want))
    if not abs(value - want) <= allowed:
        raise ContinuumError(
            f"{path}: {key} = {value!r} contradicts {relation} = {want!r} (from "
            f"{', '.join(inputs)}); they must agree within {allowed:.3g}")


def _gamma0(c):
    """Γ0 (1/s) from ``gamma0`` or ``gamma0_dimensionless`` of ``c`` (file units)."""
    return c["gamma0"] if "gamma0" in c else c["gamma0_dimensionless"] * math.sqrt(c["g"] / c["d"])


def _theta(c):
    """θ_dyn (rad) from ``theta_dyn`` (deg) or ``mu_dyn`` of ``c``."""
    return math.radians(c["theta_dyn"]) if "theta_dyn" in c else math.atan(c["mu_dyn"])


def _relations(get):
    """The section 4.1 relations among the keys present: (key, relation, function, inputs).

    Γ0 and θ_dyn are the measured values; the others follow from them (and d, g).
    """
    g0 = "gamma0" if "gamma0" in get else "gamma0_dimensionless"
    th = "theta_dyn" if "theta_dyn" in get else "mu_dyn"

    def Gamma(c):
        return _gamma0(c) * math.cos(_theta(c)) ** 2

    if "Gamma" in get:
        v_up = ("v_up", "g/Gamma", lambda c: c["g"] / c["Gamma"], ["Gamma"])
    else:
        v_up = ("v_up", f"g/({g0}·cos²({th}))", lambda c: c["g"] / Gamma(c), [g0, th])
    out = [("gamma0_dimensionless", "gamma0·sqrt(d/g)",
            lambda c: c["gamma0"] * math.sqrt(c["d"] / c["g"]), ["gamma0"]),
           ("mu_dyn", "tan(theta_dyn)", lambda c: math.tan(math.radians(c["theta_dyn"])),
            ["theta_dyn"]),
           ("Gamma", f"{g0}·cos²({th})", Gamma, [g0, th]),
           v_up,
           ("theta_n", th if th == "theta_dyn" else "arctan(mu_dyn)",
            lambda c: math.degrees(_theta(c)), [th])]
    return [(k, rel, f, inputs) for k, rel, f, inputs in out
            if k in get and all(i in get for i in inputs)]


def check_calibration(cal, path="calibration") -> dict:
    """Check the parsed ``calibration.json``; return its used values (file units).

    Every key known, every used value a positive finite number, θ_dyn and θ_n in
    (0°, 90°), and the values present consistent with each other (section 4.1):
    Γ = Γ0·cos²θ_dyn, v_up = g/Γ, θ_n = θ_dyn, μ_dyn = tan θ_dyn and
    Γ0·√(d/g) = ``gamma0_dimensionless`` (d and g the file's, or the defaults).
    A contradiction is one :class:`ContinuumError` line naming both keys and values:
    otherwise the loader's precedence (Γ and v_up over Γ0) would ignore one silently.
    """
    if not isinstance(cal, dict):
        raise ContinuumError(f"{path}: expected a JSON object at the top level")
    _check_keys(cal, path)
    get = {k: _value(cal, k, path) for k in CALIBRATION_KEYS
           if k in cal and k not in _CROSS_CHECKS}
    _check_ranges(get, path)
    if "gamma0" not in get and "gamma0_dimensionless" not in get:
        raise ContinuumError(f"{path}: missing key 'gamma0' (or 'gamma0_dimensionless')")
    if "theta_dyn" not in get and "mu_dyn" not in get:
        raise ContinuumError(f"{path}: missing key 'theta_dyn' (or 'mu_dyn')")
    full = dict(dict(d=D_DEFAULT, g=G_DEFAULT), **get)
    for key, relation, expected, inputs in _relations(get):
        _check_relation(path, key, full, relation, expected, inputs)
    return full


def from_calibration(cal: dict, path="calibration") -> Parameters:
    """Parameters from the parsed content of ``calibration.json`` (see module doc).

    The file is checked first (:func:`check_calibration`).
    """
    get = check_calibration(cal, path)
    kw = {}
    if "Gamma" in get:
        kw["Gamma"] = get["Gamma"]
    if "v_up" in get:
        kw["v_up"] = get["v_up"]
    if "theta_n" in get:
        kw["theta_n"] = math.radians(get["theta_n"])
    for key in ("v_d", "gamma"):   # fitted by coarse_grain.model_fits (avalanche validate)
        if key in get:
            kw[key] = get[key]
    return Parameters(d=get["d"], g=get["g"], gamma0=_gamma0(get), theta_dyn=_theta(get),
                      source=str(path), **kw)


def load_calibration(path) -> Parameters:
    """Read ``calibration.json``; FileNotFoundError if absent, ContinuumError if bad."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "No such file", str(path))
    try:
        cal = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ContinuumError(f"{path}: not valid JSON ({exc.msg if hasattr(exc, 'msg') else exc})") from None
    return from_calibration(cal, path)


def get_parameters(calibration=None) -> Parameters:
    """Parameters from a path, a parsed dict, a Parameters, or None (defaults)."""
    if calibration is None:
        return Parameters()
    if isinstance(calibration, Parameters):
        return calibration
    if isinstance(calibration, dict):
        return from_calibration(calibration)
    return load_calibration(calibration)


# --------------------------------------------------------------------------- the μ(I) law
#: the fits of ``rheology.json`` the μ(I) model can read (``fits`` -> name)
RHEOLOGY_FITS = ("mu_I", "mu_I_thick")
#: the exchange thresholds of the μ(I) model (:mod:`continuum.models.mu_i`, "The threshold"):
#: ``theta_1`` tan θ_1, the thick-layer stopping angle of the measured θ_stop(h) (default);
#: ``h_stop`` tan θ_stop(R), Pouliquen's law of that limit at the layer's own thickness;
#: ``mu_s`` the law's μ(I → 0)
THRESHOLDS = ("theta_1", "h_stop", "mu_s")
#: the fit of ``rheology.json`` the thresholds ``theta_1`` and ``h_stop`` read (θ_1, A)
STOP_FIT = "h_stop_thick"
#: the default ``rheology.json``: the one the suite measured (docs/rheology)
DEFAULT_RHEOLOGY = Path(__file__).resolve().parents[1] / "docs" / "rheology" / "rheology.json"


@dataclass(frozen=True)
class Rheology:
    """The grains' measured law, μ(I) = μ_s + (μ_2 − μ_s)/(1 + I_0/I), φ(I) = φ_max − a·I,
    and the threshold of the μ(I) model's exchange.

    Dimensionless; 0 <= mu_s < mu_2, I_0 > 0, 0 < phi_max <= 1, a >= 0. ``theta_1`` (rad)
    and ``A_stop`` (in grain diameters d) are the thick-layer limit of the measured
    stopping angle, tan θ_stop(h) = tan θ_1 + A/h (``rheology.json``'s ``h_stop_thick``;
    NaN when not measured). ``threshold`` (one of :data:`THRESHOLDS`) chooses the
    exchange's threshold; ``theta_1`` and ``h_stop`` need θ_1 (and A), μ_s <= tan θ_1 < μ_2.
    ``source`` names the file and fit.
    """

    mu_s: float
    mu_2: float
    I_0: float
    phi_max: float
    a: float = 0.0
    theta_1: float = float("nan")
    A_stop: float = float("nan")
    threshold: str = "theta_1"
    source: str = field(default="dict", compare=False)

    def __post_init__(self):
        checks = (("mu_s", self.mu_s >= 0.0, ">= 0"), ("mu_2", self.mu_2 > self.mu_s, "> mu_s"),
                  ("I_0", self.I_0 > 0.0, "> 0"), ("phi_max", 0.0 < self.phi_max <= 1.0,
                                                    "in (0, 1]"), ("a", self.a >= 0.0, ">= 0"))
        for name, ok, allowed in checks:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not ok:
                raise ContinuumError(f"{self.source}: {name} = {v!r}; allowed: {allowed}")
        if self.threshold not in THRESHOLDS:
            raise ContinuumError(f"{self.source}: unknown threshold {self.threshold!r}; choose "
                                 f"one of {', '.join(THRESHOLDS)}")
        if self.threshold == "mu_s":
            return
        needs = ("theta_1", "A_stop") if self.threshold == "h_stop" else ("theta_1",)
        for name in needs:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ContinuumError(f"{self.source}: threshold {self.threshold!r} needs "
                                     f"{name} (fits.{STOP_FIT}), got {v!r}; or threshold='mu_s'")
        if not self.mu_s <= math.tan(self.theta_1) < self.mu_2:
            raise ContinuumError(f"{self.source}: tan theta_1 = {math.tan(self.theta_1):.4g}; "
                                 f"allowed: mu_s <= tan theta_1 < mu_2")
        if self.threshold == "h_stop" and not self.A_stop >= 0.0:
            raise ContinuumError(f"{self.source}: A_stop = {self.A_stop!r}; allowed: >= 0")

    @property
    def mu_stop(self) -> float:
        """The threshold of a thick layer (the bed's static friction): tan θ_1, or μ_s."""
        return self.mu_s if self.threshold == "mu_s" else math.tan(self.theta_1)

    def with_threshold(self, threshold) -> "Rheology":
        """A copy with another exchange threshold (one of :data:`THRESHOLDS`)."""
        return replace(self, threshold=threshold)


def _entry(block, key, where):
    if not isinstance(block, dict) or key not in block:
        raise ContinuumError(f"{where}: missing key {key!r}")
    v = block[key]
    if isinstance(v, dict):
        v = v.get("value")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ContinuumError(f"{where}: key {key!r} has no finite numeric 'value'")
    return float(v)


def _flat_number(data, key, path):
    return _entry(data, key, path) if key in data else float("nan")


def rheology_from_dict(data: dict, path="rheology", fit="mu_I", threshold=None) -> Rheology:
    """The law from a parsed ``rheology.json`` (``fits`` -> ``fit`` (μ_s, μ_2, I_0), the
    matching ``phi_I`` fit (φ_max, a) and :data:`STOP_FIT` (θ_1 in rad, A in d), which the
    thresholds ``theta_1`` and ``h_stop`` need) or from a flat dict with the keys mu_s, mu_2,
    I_0, phi_max and optionally a, theta_1_deg, A_stop (numbers or ``{"value": ...}``
    entries) and threshold. ``threshold`` (:data:`THRESHOLDS`): default the dict's, else
    ``theta_1``."""
    if not isinstance(data, dict):
        raise ContinuumError(f"{path}: expected a JSON object at the top level")
    if "fits" not in data:
        vals = {k: _entry(data, k, path) for k in ("mu_s", "mu_2", "I_0", "phi_max")}
        vals["a"] = _entry(data, "a", path) if "a" in data else 0.0
        vals["theta_1"] = math.radians(_flat_number(data, "theta_1_deg", path))
        vals["A_stop"] = _flat_number(data, "A_stop", path)
        vals["threshold"] = threshold or data.get("threshold", "theta_1")
        return Rheology(source=str(path), **vals)
    if fit not in RHEOLOGY_FITS:
        raise ContinuumError(f"unknown rheology fit {fit!r}; choose one of "
                             f"{', '.join(RHEOLOGY_FITS)}")
    fits = data["fits"]
    if not isinstance(fits, dict):
        raise ContinuumError(f"{path}: 'fits' must be an object")
    phi_fit = "phi_I" + fit[len("mu_I"):]
    where = f"{path}: fits.{fit}"
    mu = {k: _entry(fits.get(fit), k, where) for k in ("mu_s", "mu_2", "I_0")}
    phi = {k: _entry(fits.get(phi_fit), k, f"{path}: fits.{phi_fit}") for k in ("phi_max", "a")}
    threshold = threshold or "theta_1"
    stop = {}
    if threshold != "mu_s":
        block, where = fits.get(STOP_FIT), f"{path}: fits.{STOP_FIT}"
        stop = dict(theta_1=_entry(block, "theta_1", where), A_stop=_entry(block, "A", where))
    return Rheology(source=f"{path} ({fit}, threshold {threshold})", threshold=threshold,
                    **mu, **phi, **stop)


def load_rheology(path=None, fit="mu_I", threshold=None) -> Rheology:
    """Read ``rheology.json`` (default :data:`DEFAULT_RHEOLOGY`); ContinuumError if
    missing or bad. ``threshold``: the exchange threshold (:data:`THRESHOLDS`, default
    ``theta_1``)."""
    path = Path(DEFAULT_RHEOLOGY if path is None else path)
    if not path.is_file():
        raise ContinuumError(f"{path}: no such rheology file (written by avalanche rheology)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ContinuumError(f"{path}: not valid JSON ({getattr(exc, 'msg', exc)})") from None
    return rheology_from_dict(data, path, fit, threshold)


def get_rheology(rheology=None, fit="mu_I", threshold=None) -> Rheology:
    """The law from a Rheology, a parsed dict, a path, or None (the default file);
    ``threshold`` replaces a Rheology's own when given."""
    if isinstance(rheology, Rheology):
        return rheology if threshold is None else rheology.with_threshold(threshold)
    if isinstance(rheology, dict):
        return rheology_from_dict(rheology, fit=fit, threshold=threshold)
    return load_rheology(rheology, fit, threshold)
