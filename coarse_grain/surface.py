"""Free surface, static/rolling interface, h, R, 𝓡 and θ from kernel fields.

All in the fixed frame of docs/design.md (x horizontal, uphill +x, z up), SI:

* free surface z_s(x): in each grid column, the top of the longest run of
  nodes with φ ≥ φ_bulk/2 (a grain in flight above the pile is ignored), the
  half-φ level linearly interpolated between nodes;
* base z_base(x): the drum's wall for a drum, the geometry's ``z_base`` when
  given, else the bottom of the same run of nodes;
* along-slope velocity relative to the static phase, v_X = u_rel·X̂ with
  X̂ = (cos θ, sin θ), and the downhill speed s = −v_X;
* interface z_i(x), two definitions (the choice is recorded):
  ``"fit"``: the zero of the linear fit s = a·(z − z_i) over the nodes of the
  flowing layer whose speed lies in ``band`` × the column's largest speed (this
  leaves out the dilute top and the creep tail) and whose φ is at least
  ``dense_fraction`` × φ_bulk; ``"threshold"``: the first level below the
  surface where s falls under ``threshold`` × the column's largest speed (for a
  linear profile this is about threshold·R above the kink, less the kernel's
  smoothing of the kink over ~w);
* θ_dyn: arctan of the slope of the straight line fitted to z_i(x) over the
  central ``span`` of the flowing region (the columns with R ≥ ``R_min_d``·d);
  θ(x) = arctan(∂z_i/∂x) locally; h = z_i − z_base, R = z_s − z_i (vertical),
  𝓡 = R·cos θ(x) (perpendicular to the flow).

θ is found iteratively: from the surface slope first, then from the interface.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from coarse_grain.errors import CoarseGrainError

INTERFACES = ("fit", "threshold")


def bulk_phi(phi):
    """Bulk packing fraction: the median of φ over nodes above half its 99th percentile."""
    p = np.asarray(phi, dtype=np.float64)
    p = p[np.isfinite(p)]
    if p.size == 0 or not np.any(p > 0):
        raise CoarseGrainError("the packing fraction is zero everywhere: no grain on the grid")
    top = np.percentile(p, 99)
    return float(np.median(p[p > 0.5 * top]))


def free_surface(z, phi, phi_bulk):
    """Surface z_s(x) and bottom edge of the pile, per column (NaN where empty).

    ``phi`` has shape (z, x); returns (z_s, z_bottom, run) with ``run`` (2, x)
    the node range [lo, hi) of the dense run used in each column.
    """
    z = np.ascontiguousarray(z, dtype=np.float64)
    phi = np.ascontiguousarray(np.nan_to_num(np.asarray(phi, dtype=np.float64)))
    if phi.ndim != 2 or phi.shape[0] != len(z):
        raise CoarseGrainError(f"phi of shape {phi.shape} does not match {len(z)} z nodes")
    return _surface_scan(z, phi, 0.5 * float(phi_bulk))


@njit(cache=True)
def _surface_scan(z, phi, half):
    nz, nx = phi.shape
    zs = np.full(nx, np.nan)
    zb = np.full(nx, np.nan)
    run = np.full((2, nx), -1, dtype=np.int64)
    for j in range(nx):
        best_lo, best_hi = -1, -1
        k = 0
        while k < nz:
            if phi[k, j] >= half:
                lo = k
                while k < nz and phi[k, j] >= half:
                    k += 1
                # the longest run; the higher one of equal length
                if best_lo < 0 or k - lo >= best_hi - best_lo:
                    best_lo, best_hi = lo, k
            else:
                k += 1
        if best_lo < 0:
            continue
        lo, hi = best_lo, best_hi
        run[0, j] = lo
        run[1, j] = hi
        k = hi - 1
        if k + 1 < nz:
            f0, f1 = phi[k, j], phi[k + 1, j]
            zs[j] = z[k] + (f0 - half) / (f0 - f1) * (z[k + 1] - z[k])
        else:
            zs[j] = z[k]
        if lo > 0:
            f0, f1 = phi[lo - 1, j], phi[lo, j]
            zb[j] = z[lo - 1] + (half - f0) / (f1 - f0) * (z[lo] - z[lo - 1])
        else:
            zb[j] = z[lo]
    return zs, zb, run


def _line_fit(x, y):
    """Least-squares line y = a·x + b: (a, b, R²) (closed form)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    xm, ym = x.mean(), y.mean()
    sxx = np.sum((x - xm) ** 2)
    a = np.sum((x - xm) * (y - ym)) / sxx if sxx > 0 else 0.0
    b = ym - a * xm
    ss = np.sum((y - ym) ** 2)
    r2 = 1.0 - np.sum((y - (a * x + b)) ** 2) / ss if ss > 0 else 1.0
    return float(a), float(b), float(r2)


def fit_band(coord, speed, phi, phi_bulk, band, dense_fraction):
    """Indices of the contiguous stretch used for the linear fit, top down.

    ``coord`` increases upward (z or Z); the stretch starts at the first node
    from the top whose speed is at most ``band[1]``·max and ends before the first
    one under ``band[0]``·max; nodes less dense than ``dense_fraction``·φ_bulk
    (the dilute top) are left out. Returns (indices, smax).
    """
    ok = np.isfinite(speed) & np.isfinite(phi) & (phi >= 0.5 * phi_bulk)
    if not ok.any():
        return np.zeros(0, dtype=np.int64), 0.0
    smax = float(np.max(speed[ok]))
    if smax <= 0:
        return np.zeros(0, dtype=np.int64), smax
    order = np.argsort(coord)[::-1]
    out = []
    started = False
    for k in order:
        if not ok[k] or (not started and speed[k] > band[1] * smax):
            if started:
                break
            continue                      # above the surface, or the fast top
        if speed[k] < band[0] * smax:
            if started:
                break                     # the creep tail
            continue
        started = True
        if phi[k] >= dense_fraction * phi_bulk:
            out.append(k)
    return np.array(sorted(out), dtype=np.int64), smax


class FlowingLayer:
    """Surface, interface, h, R, 𝓡 and θ of coarse-grained fields.

    Parameters
    ----------
    interface : {"fit", "threshold"}
        Which interface definition gives z_i, h and R (both are computed).
    band : (float, float)
        Fraction of the column's largest downhill speed bounding the fitted nodes.
    threshold : float
        Fraction of the column's largest speed for the threshold interface.
    dense_fraction : float
        Nodes with φ below this fraction of φ_bulk are not fitted (dilute top).
    min_speed : float
        A column flows if its largest downhill speed exceeds min_speed·√(g d).
    R_min_d : float
        The flowing region: columns with R ≥ R_min_d·d.
    span : float
        Central fraction of the flowing region used for θ_dyn.
    phi_bulk : float or None
        Bulk packing fraction; None: :func:`bulk_phi`.
    """

    def __init__(self, interface="fit", band=(0.2, 0.8), threshold=0.05, dense_fraction=0.75,
                 min_speed=0.05, R_min_d=1.0, span=0.6, phi_bulk=None):
        if interface not in INTERFACES:
            raise CoarseGrainError(f"unknown interface definition {interface!r}; "
                                   f"known: {', '.join(INTERFACES)}")
        band = tuple(float(v) for v in band)
        if len(band) != 2 or not 0.0 <= band[0] < band[1] <= 1.0:
            raise CoarseGrainError(f"fit band must be 0 <= lo < hi <= 1, got {band}")
        if not 0.0 < float(span) <= 1.0:
            raise CoarseGrainError(f"span must be in (0, 1], got {span}")
        self.interface = interface
        self.band = band
        self.threshold = float(threshold)
        self.dense_fraction = float(dense_fraction)
        self.min_speed = float(min_speed)
        self.R_min_d = float(R_min_d)
        self.span = float(span)
        self.phi_bulk_given = phi_bulk
        self._res = None

    @property
    def params(self):
        return {"interface": self.interface, "band": list(self.band), "threshold": self.threshold,
                "dense_fraction": self.dense_fraction, "min_speed_sqrt_gd": self.min_speed,
                "R_min_d": self.R_min_d, "span": self.span}

    def _need(self):
        if self._res is None:
            raise AttributeError("no result yet: call compute() first")
        return self._res

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        res = self.__dict__.get("_res")
        if res is None:
            raise AttributeError(f"{name}: no result yet: call compute() first")
        try:
            return res[name]
        except KeyError:
            raise AttributeError(name) from None

    @property
    def results(self):
        """All results as a dict (a copy)."""
        return dict(self._need())

    def compute(self, x, z, phi, u_x, u_z, geometry, require_flow=True):
        """Analyse one set of fields (z, x); ``u`` relative to the static phase; returns self."""
        x = np.asarray(x, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        phi = np.asarray(phi, dtype=np.float64)
        u_x = np.asarray(u_x, dtype=np.float64)
        u_z = np.asarray(u_z, dtype=np.float64)
        if phi.shape != (len(z), len(x)) or u_x.shape != phi.shape or u_z.shape != phi.shape:
            raise CoarseGrainError(f"fields of shape {phi.shape} do not match the grid "
                                   f"({len(z)}, {len(x)})")
        d, g = float(geometry["d"]), float(geometry["g"])
        nx = len(x)
        phi_bulk = float(self.phi_bulk_given) if self.phi_bulk_given else bulk_phi(phi)
        zs, zbot, run = free_surface(z, phi, phi_bulk)
        if "drum_radius" in geometry:
            cx, cz, rd = geometry["center_x"], geometry["center_z"], geometry["drum_radius"]
            with np.errstate(invalid="ignore"):
                zbase = cz - np.sqrt(rd**2 - (x - cx) ** 2)
        elif "z_base" in geometry:
            zbase = np.full(nx, float(geometry["z_base"]))
        else:
            zbase = zbot
        have = np.isfinite(zs)
        if have.sum() < 2:
            if require_flow:
                raise CoarseGrainError("no free surface found: fewer than 2 grid columns hold grains")
            theta0 = 0.0
        else:
            xc = _central(x, have, self.span)
            theta0 = math.atan(_line_fit(x[xc], zs[xc])[0]) if xc.sum() >= 2 else 0.0

        theta = theta0
        for _ in range(3):
            zi_fit, zi_thr, a_fit, smax = self._interfaces(z, phi, u_x, u_z, run, zs, theta,
                                                           phi_bulk)
            zi = zi_fit if self.interface == "fit" else zi_thr
            flowing = np.isfinite(zi) & (smax >= self.min_speed * math.sqrt(g * d))
            flowing &= (zs - np.where(np.isfinite(zi), zi, np.inf)) >= self.R_min_d * d
            central = _central(x, flowing, self.span)
            if central.sum() < 2:
                break
            slope, intercept, r2 = _line_fit(x[central], zi[central])
            new = math.atan(slope)
            done = abs(new - theta) < 1e-4
            theta = new
            if done:
                break
        if central.sum() < 2:
            if require_flow:
                raise CoarseGrainError(
                    "empty flowing layer: fewer than 2 grid columns have a downhill flow over "
                    f"a static phase (speed > {self.min_speed:g} sqrt(g d), R >= {self.R_min_d:g} d)")
            slope = intercept = r2 = np.nan
            theta = np.nan
        zi_f = np.where(flowing, zi, np.nan)
        with np.errstate(invalid="ignore"):
            theta_x = np.arctan(np.gradient(zi_f, x)) if nx > 1 else np.full(nx, np.nan)
        R = np.where(flowing, zs - zi, np.nan)
        self._res = {
            "x": x, "phi_bulk": phi_bulk, "z_s": zs, "z_base": zbase,
            "z_i": zi_f, "z_i_fit": np.where(flowing, zi_fit, np.nan),
            "z_i_threshold": np.where(flowing, zi_thr, np.nan),
            "h": zi_f - zbase, "R": R, "R_perp": R * np.cos(theta_x), "theta_x": theta_x,
            "theta": theta, "line": (slope, intercept), "line_r2": r2,
            "flowing": flowing, "central": central, "speed_max": smax,
            "shear_vertical": np.where(flowing, a_fit, np.nan),
        }
        return self

    def _interfaces(self, z, phi, u_x, u_z, run, zs, theta, phi_bulk):
        c, s = math.cos(theta), math.sin(theta)
        speed = np.ascontiguousarray(-(u_x * c + u_z * s))
        return _interface_scan(np.ascontiguousarray(z), np.ascontiguousarray(phi), speed, run,
                               phi_bulk, self.band[0], self.band[1], self.dense_fraction,
                               self.threshold)


@njit(cache=True)
def _interface_scan(z, phi, speed, run, phi_bulk, band_lo, band_hi, dense, thr_frac):
    """Per column: zero of the linear fit, threshold crossing, fitted slope, largest speed.

    The same stretch as :func:`fit_band` (top down, within the dense run of
    nodes ``run``); the fit needs at least 3 nodes.
    """
    nz, nx = phi.shape
    zi_fit = np.full(nx, np.nan)
    zi_thr = np.full(nx, np.nan)
    a_fit = np.full(nx, np.nan)
    smax = np.zeros(nx)
    half = 0.5 * phi_bulk
    for j in range(nx):
        lo, hi = run[0, j], run[1, j]
        if lo < 0 or hi - lo < 3:
            continue
        m = -np.inf
        top = -1
        for k in range(lo, hi):
            v = speed[k, j]
            if np.isfinite(v) and phi[k, j] >= half and v > m:
                m = v
                top = k
        if top < 0 or m <= 0.0:
            if top >= 0:
                smax[j] = m
            continue
        smax[j] = m
        # the fitted stretch, top down
        n = 0
        sx = sy = sxx = sxy = 0.0
        started = False
        for k in range(hi - 1, lo - 1, -1):
            v = speed[k, j]
            ok = np.isfinite(v) and phi[k, j] >= half
            if not ok or (not started and v > band_hi * m):
                if started:
                    break
                continue
            if v < band_lo * m:
                if started:
                    break
                continue
            started = True
            if phi[k, j] >= dense * phi_bulk:
                n += 1
                sx += z[k]
                sy += v
                sxx += z[k] * z[k]
                sxy += z[k] * v
        if n >= 3:
            den = n * sxx - sx * sx
            if den > 0:
                a = (n * sxy - sx * sy) / den
                b = (sy - a * sx) / n
                if a > 0:
                    zi_fit[j] = -b / a
                    a_fit[j] = a
        thr = thr_frac * m
        for k in range(top, lo, -1):
            v0 = speed[k - 1, j]
            v1 = speed[k, j]
            if np.isfinite(v0) and np.isfinite(v1) and v0 < thr <= v1:
                zi_thr[j] = z[k - 1] + (thr - v0) / (v1 - v0) * (z[k] - z[k - 1])
                break
    return zi_fit, zi_thr, a_fit, smax


def _central(x, mask, span):
    """The columns of ``mask`` within the central ``span`` of its x extent."""
    if mask.sum() < 1:
        return mask.copy()
    xs = x[mask]
    mid, half = 0.5 * (xs.min() + xs.max()), 0.5 * span * (xs.max() - xs.min())
    return mask & (np.abs(x - mid) <= half + 1e-12 * max(1.0, abs(mid)))
