"""Kernel fields of a trajectory on a regular (x, z) grid, per frame and time-averaged.

:class:`KernelFields` follows the freud pattern: the choices (kernel, width,
grid spacing, time window) go to the constructor, the trajectory to
:meth:`KernelFields.compute`, the results come back as read-only properties.
The pass over frames is prepare / accumulate (sums and sums of squares per
frame) / conclude (divisions and scatter), as in MDAnalysis' ``AnalysisBase``.

Fields, in the fixed frame of docs/design.md (see :mod:`coarse_grain.frame`) and SI:

* φ: packing fraction (disk areas π r²), 1;
* ρ: mass density, kg m⁻² (2D);
* u = Σ_t p / Σ_t ρ: the mass-weighted time average of the velocity, m s⁻¹,
  in the laboratory (``u``) and relative to the static phase (``u_rel``: in a
  drum the grain's solid-body velocity ω ẑ × (r − c) is subtracted grain by
  grain before coarse-graining);
* σ = σ^k + σ^c when the trajectory provides contacts (``tr.contacts(i)``):
  σ^k = −(⟨K⟩ − ⟨p⟩⊗⟨p⟩/⟨ρ⟩) from the relative velocities (fluctuations about
  the mean flow, Weinhart et al. 2012), σ^c the branch-vector line integral of
  :func:`coarse_grain.kernels.spread_contacts`; Pa·m (2D), positive in tension.

The window is cut into ``n_blocks`` contiguous blocks of frames, whose means
give the uncertainties of everything measured from the fields.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from numba import njit

from coarse_grain import kernels
from coarse_grain.errors import CoarseGrainError
from coarse_grain.frame import FixedFrame

#: φ below which a per-frame velocity is undefined (NaN): no grain in the kernel
PHI_EMPTY = 1e-3
#: the largest grid (nodes) a coarse graining makes (200 snapshots of 3 float32 fields on it: 9.6 GB)
MAX_NODES = 4_000_000


@dataclasses.dataclass
class FieldSet:
    """The coarse-grained fields of a trajectory: what ``fields.h5`` holds.

    Arrays are in the fixed frame, SI. Per-frame arrays (the snapshots: every
    ``method["snapshot_stride"]``-th frame of the window) have shape (t, z, x),
    means (z, x), block means (block, z, x); ``stress`` maps component names
    ("xx", "xz", "zx", "zz") to (z, x) means and ``stress_block`` to (block, z, x).
    ``layer`` holds the surface/interface results (see :mod:`coarse_grain.surface`).
    """

    x: np.ndarray
    z: np.ndarray
    t: np.ndarray
    phi: np.ndarray
    u_rel_x: np.ndarray
    u_rel_z: np.ndarray
    phi_mean: np.ndarray
    rho_mean: np.ndarray
    u_x_mean: np.ndarray
    u_z_mean: np.ndarray
    u_rel_x_mean: np.ndarray
    u_rel_z_mean: np.ndarray
    phi_std: np.ndarray
    u_rel_x_std: np.ndarray
    u_rel_z_std: np.ndarray
    phi_block: np.ndarray
    u_rel_x_block: np.ndarray
    u_rel_z_block: np.ndarray
    geometry: dict
    method: dict
    stress: dict | None = None
    stress_block: dict | None = None
    layer: dict | None = None

    @property
    def n_blocks(self):
        return self.phi_block.shape[0]

    def block(self, b):
        """(φ, u_rel_x, u_rel_z, stress) of block ``b``, or of the whole window for b=None."""
        if b is None:
            return self.phi_mean, self.u_rel_x_mean, self.u_rel_z_mean, self.stress
        st = None if self.stress_block is None else {k: v[b] for k, v in self.stress_block.items()}
        return self.phi_block[b], self.u_rel_x_block[b], self.u_rel_z_block[b], st


def _geometry_si(tr_geometry, frame, radius):
    g = dict(tr_geometry)
    out = {"kind": str(g.get("kind", "unknown"))}
    out["g"] = float(g.get("g", 9.81))
    out["g_source"] = "trajectory" if "g" in g else "default 9.81 m/s2 (no geometry g)"
    d = g.get("d")
    rad = np.asarray(radius, dtype=np.float64)
    rad = rad[np.isfinite(rad)]
    out["d"] = float(d) if d is not None else float(2.0 * rad.mean())
    if "density" in g:
        out["density"] = float(g["density"])
    out["flow_direction"] = int(g.get("flow_direction", -1))
    out["gravity_angle"] = float(g.get("gravity_angle", 0.0) or 0.0)
    out["mirrored"] = bool(frame.mirror)
    out["omega"] = float(frame.omega)
    if out["kind"] == "drum" or "omega" in g:
        out["center_x"], out["center_z"] = (float(c) for c in frame.center)
        if "radius" in g:
            out["drum_radius"] = float(g["radius"])
    for key in ("fill_fraction", "z_base"):
        if key in g:
            out[key] = float(g[key])
    return out


def _iter_frames(tr, idx, stride, chunk=64):
    """Yield (k, i, position, velocity, mass, radius) for the frames ``idx``, present grains.

    Reads slot-ordered chunks of frames at once when the reader allows it (one
    HDF5 read per field and chunk instead of one per field and frame).
    """
    regular = len(idx) < 2 or np.all(np.diff(idx) == stride)
    if not (hasattr(tr, "read") and regular and not getattr(tr, "variable", False)):
        for k, i in enumerate(idx):
            fr = tr.frame(int(i))
            yield k, i, fr.position, fr.velocity, np.asarray(fr.mass, float), fr.radius
        return
    radius = np.asarray(tr.radius, dtype=np.float64)
    mass = np.asarray(tr.mass, dtype=np.float64)
    for c0 in range(0, len(idx), chunk):
        sub = idx[c0:c0 + chunk]
        pos = tr.read("position", int(sub[0]), int(sub[-1]) + 1, stride)
        vel = tr.read("velocity", int(sub[0]), int(sub[-1]) + 1, stride)
        for j, i in enumerate(sub):
            present = np.isfinite(pos[j, :, 0])
            if present.all():
                yield c0 + j, i, pos[j], vel[j], mass, radius
            else:
                yield c0 + j, i, pos[j][present], vel[j][present], mass[present], radius[present]


@njit(cache=True)
def _accumulate_frame(f, k, b, box, phi_empty, blocks, sq, su, cnt, phi_t, urx_t, urz_t):
    """Add one frame's fields ``f`` (9, z, x) to the block sums; store its φ and u_rel.

    The frame's φ and u_rel are stored as snapshot ``k`` (k < 0: not stored).
    Only the nodes of ``box`` = (iz0, iz1, ix0, ix1) (inclusive), which hold every
    grain's support, are visited; ``phi_t`` must be zero and ``urx_t``, ``urz_t``
    NaN outside it.
    """
    iz0, iz1, ix0, ix1 = box
    for q in range(f.shape[0]):
        for iz in range(iz0, iz1 + 1):
            for ix in range(ix0, ix1 + 1):
                blocks[b, q, iz, ix] += f[q, iz, ix]
    for iz in range(iz0, iz1 + 1):
        for ix in range(ix0, ix1 + 1):
            phi = f[0, iz, ix]
            if k >= 0:
                phi_t[k, iz, ix] = phi
            sq[0, iz, ix] += phi * phi
            if phi > phi_empty:
                ux = f[2, iz, ix] / f[1, iz, ix]
                uz = f[3, iz, ix] / f[1, iz, ix]
                if k >= 0:
                    urx_t[k, iz, ix] = ux
                    urz_t[k, iz, ix] = uz
                sq[1, iz, ix] += ux * ux
                sq[2, iz, ix] += uz * uz
                su[0, iz, ix] += ux
                su[1, iz, ix] += uz
                cnt[iz, ix] += 1.0


def trajectory_id(path):
    """The identity of a trajectory file: ``"sha256:"`` and the SHA-256 of its bytes.

    A trajectory is not written again once its run is complete, so two files
    with one identity are one trajectory, wherever they are (a moved or copied
    run keeps it); another seed, scene or rerun has another one. Hashing the
    whole file costs 3-4 ms for drum-small's 3.1 MB trajectory and 45-75 ms
    (107 ms from a cold cache) for a 27 MB one on this machine, against seconds
    to minutes for the coarse graining.
    """
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return "sha256:" + digest.hexdigest()


def _trajectory_id(path):
    """:func:`trajectory_id` of the file at ``path``, None without a file."""
    return trajectory_id(path) if path and Path(path).is_file() else None


def _padded(box, c):
    """(xmin, xmax, zmin, zmax) in m of the grid: the grains' ``box`` padded by the cutoff ``c`` (m)."""
    xlo, xhi, zlo, zhi, r = box
    return xlo - (r + c), xhi + (r + c), zlo - (r + c), zhi + (r + c)


def _n_nodes(box, c, dx):
    """Nodes (nx, nz) of spacing ``dx`` (m) covering the ``box`` padded by ``c`` (m)."""
    xmin, xmax, zmin, zmax = _padded(box, c)
    return int(math.floor((xmax - xmin) / dx)) + 1, int(math.floor((zmax - zmin) / dx)) + 1


def _largest(ok, lo, hi, rel=1e-4):
    """About the largest v in [lo, hi] with ``ok(v)`` (to ``rel`` of ``hi``, on the allowed side),
    for ``ok`` monotone, true at ``lo`` and false at ``hi``."""
    while hi - lo > rel * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


def _three_digits(v, up):
    """``v`` > 0 to three significant digits, rounded up or down (a limit that stays allowed)."""
    scale = 10.0 ** (math.floor(math.log10(v)) - 2)
    return (math.ceil(v / scale) if up else math.floor(v / scale)) * scale


def _box(pos, c, x, z):
    """Inclusive node range (iz0, iz1, ix0, ix1) holding the supports of all grains."""
    if len(pos) == 0:
        return (0, -1, 0, -1)
    dx, dz = x[1] - x[0], z[1] - z[0]
    lo = pos.min(axis=0) - c
    hi = pos.max(axis=0) + c
    ix0 = max(0, int(math.floor((lo[0] - x[0]) / dx)))
    ix1 = min(len(x) - 1, int(math.ceil((hi[0] - x[0]) / dx)))
    iz0 = max(0, int(math.floor((lo[1] - z[0]) / dz)))
    iz1 = min(len(z) - 1, int(math.ceil((hi[1] - z[0]) / dz)))
    return (iz0, iz1, ix0, ix1)


class KernelFields:
    """Kernel coarse-graining of a trajectory on a regular grid (MercuryCG's concepts).

    Parameters
    ----------
    kernel : {"gaussian", "lucy"}
        Kernel shape (see :mod:`coarse_grain.kernels` for the width conventions).
    width_d : float
        Kernel width w in grain diameters d (of the order of 1).
    spacing_d : float
        Grid spacing in d (the same along x and z).
    window : (float, float) or None
        Time window [t0, t1] (s) averaged over; None is the whole record.
    stride : int
        Use every ``stride``-th frame of the window.
    n_blocks : int
        Number of contiguous time blocks for the uncertainties (1: none).
    extent : (xmin, xmax, zmin, zmax) or None
        Grid extent in the fixed frame (m); None: the drum's box, or the grains'
        bounding box over the window plus the kernel support.
    max_snapshots : int
        At most this many frames (evenly strided over the window) keep their own
        fields (the ``t`` dimension of ``fields.h5``, and h, R per frame); the
        means, scatter and blocks use every frame.
    progress : bool
        Show a tqdm progress bar over frames.

    Examples
    --------
    >>> cg = KernelFields("gaussian", width_d=0.5, spacing_d=0.25).compute(path)  # doctest: +SKIP
    >>> cg.fields.phi_mean.shape                                                  # doctest: +SKIP
    """

    def __init__(self, kernel="gaussian", width_d=0.5, spacing_d=0.25, window=None, stride=1,
                 n_blocks=4, extent=None, max_snapshots=200, progress=False):
        kernels.kernel_code(kernel)
        if not (isinstance(width_d, (int, float)) and math.isfinite(width_d) and width_d > 0):
            raise CoarseGrainError(f"kernel width must be a positive number of d, got {width_d!r}")
        if not (isinstance(spacing_d, (int, float)) and math.isfinite(spacing_d) and spacing_d > 0):
            raise CoarseGrainError(f"grid spacing must be a positive number of d, got {spacing_d!r}")
        if window is not None:
            window = tuple(float(v) for v in window)
            if len(window) != 2 or not window[0] <= window[1]:
                raise CoarseGrainError(f"time window must be (t0, t1) with t0 <= t1, got {window}")
        if int(stride) < 1:
            raise CoarseGrainError(f"stride must be >= 1, got {stride}")
        if int(n_blocks) < 1:
            raise CoarseGrainError(f"n_blocks must be >= 1, got {n_blocks}")
        if extent is not None:
            extent = tuple(float(v) for v in extent)
            if len(extent) != 4 or not (extent[0] < extent[1] and extent[2] < extent[3]):
                raise CoarseGrainError(f"bad grid extent {extent}: need (xmin, xmax, zmin, zmax)")
        self.kernel = kernel
        self.width_d = float(width_d)
        self.spacing_d = float(spacing_d)
        self.window = window
        self.stride = int(stride)
        self.n_blocks = int(n_blocks)
        self.extent = extent
        if int(max_snapshots) < 1:
            raise CoarseGrainError(f"max_snapshots must be >= 1, got {max_snapshots}")
        self.max_snapshots = int(max_snapshots)
        self.progress = progress
        self._fields = None
        self._n_eval = 0
        self._cg_seconds = None

    # -- results ----------------------------------------------------------------
    def _need(self):
        if self._fields is None:
            raise AttributeError("no result yet: call compute() first")
        return self._fields

    @property
    def fields(self):
        """The :class:`FieldSet` (the content of ``fields.h5``)."""
        return self._need()

    @property
    def x(self):
        return self._need().x

    @property
    def z(self):
        return self._need().z

    @property
    def phi(self):
        """Time-averaged packing fraction, shape (z, x)."""
        return self._need().phi_mean

    @property
    def density(self):
        """Time-averaged mass density (kg m⁻²), shape (z, x)."""
        return self._need().rho_mean

    @property
    def velocity(self):
        """Mass-weighted mean laboratory velocity (m/s), shape (2, z, x)."""
        f = self._need()
        return np.stack([f.u_x_mean, f.u_z_mean])

    @property
    def velocity_rel(self):
        """Mean velocity relative to the static phase (m/s), shape (2, z, x)."""
        f = self._need()
        return np.stack([f.u_rel_x_mean, f.u_rel_z_mean])

    @property
    def stress(self):
        """Mean total stress {"xx", "xz", "zx", "zz"} (Pa·m, tension > 0), or None."""
        return self._need().stress

    @property
    def n_kernel_evaluations(self):
        """Grain-node kernel evaluations made by the last compute()."""
        self._need()
        return self._n_eval

    @property
    def cg_seconds(self):
        """Wall time of the last compute() (s)."""
        self._need()
        return self._cg_seconds

    # -- the pass over frames ---------------------------------------------------
    def compute(self, trajectory):
        """Coarse-grain ``trajectory`` (a path or an open ``TrajectoryReader``); returns self."""
        import time as _time

        from dem.h5md import TrajectoryReader

        t_start = _time.perf_counter()
        if isinstance(trajectory, (str, Path)):
            with TrajectoryReader(trajectory) as tr:
                self._compute(tr, str(trajectory))
        else:
            self._compute(trajectory, str(getattr(trajectory, "path", "")))
        self._cg_seconds = _time.perf_counter() - t_start
        return self

    def _frame_indices(self, tr):
        if tr.n_frames == 0:
            raise CoarseGrainError(f"{tr.path}: the trajectory has no committed frame")
        times = np.asarray(tr.times)
        if self.window is None:
            idx = np.arange(tr.n_frames)
        else:
            t0, t1 = self.window
            idx = np.flatnonzero((times >= t0) & (times <= t1))
            if idx.size == 0:
                raise CoarseGrainError(f"time window [{t0:g}, {t1:g}] s holds no frame of the "
                                       f"recorded times [{times[0]:g}, {times[-1]:g}] s")
        idx = idx[:: self.stride]
        if idx.size < self.n_blocks:
            raise CoarseGrainError(f"{idx.size} frames in the window cannot make "
                                   f"{self.n_blocks} time blocks; lower --blocks or widen --window")
        return idx

    def _grid(self, tr, idx, frame, geometry, c):
        """Node coordinates (m) along x and z: the grains' extent padded by the cutoff ``c`` (m)."""
        d = geometry["d"]
        dx = self.spacing_d * d
        if self.extent is not None:
            xmin, xmax, zmin, zmax = self.extent
            box, c = (xmin, xmax, zmin, zmax, 0.0), 0.0
        else:
            box = self._grain_box(tr, idx, frame, geometry)
        nx, nz = _n_nodes(box, c, dx)
        if nx < 2 or nz < 2:
            raise CoarseGrainError(f"the grid has {nx} x {nz} nodes: spacing {self.spacing_d} d is "
                                   "too coarse for the extent")
        if nx * nz > MAX_NODES:
            raise CoarseGrainError(self._too_many_nodes(box, c, dx, d, nx, nz))
        xmin, _, zmin, _ = _padded(box, c)
        return xmin + dx * np.arange(nx), zmin + dx * np.arange(nz)

    def _grain_box(self, tr, idx, frame, geometry):
        """Where the grains can be (m): (xlo, xhi, zlo, zhi, r), within r of the box
        [xlo, xhi] x [zlo, zhi]: the drum (a point and its radius) or the pile's grains."""
        if "drum_radius" in geometry:
            cx, cz = geometry["center_x"], geometry["center_z"]
            return (cx, cx, cz, cz, geometry["drum_radius"])
        lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
        for i in sorted({int(idx[0]), int(idx[len(idx) // 2]), int(idx[-1])}):
            fr = tr.frame(i)
            if len(fr.id) == 0:
                continue
            p = frame.positions(fr.position)
            lo = np.minimum(lo, p.min(axis=0))
            hi = np.maximum(hi, p.max(axis=0))
        if not np.all(np.isfinite(lo)):
            raise CoarseGrainError(f"{tr.path}: no grain in the window's frames")
        return (lo[0], hi[0], lo[1], hi[1], float(np.nanmax(tr.radius)))

    def _too_many_nodes(self, box, c, dx, d, nx, nz):
        """The line refusing a grid of more than MAX_NODES, with the limit of what makes it
        too large: the kernel width when the grid would fit without its cutoff's padding and
        the padding more than doubles it, else the spacing."""
        size = f"the grid would have {nx} x {nz} nodes (at most {MAX_NODES})"
        unpadded = math.prod(_n_nodes(box, 0.0, dx))
        if unpadded <= MAX_NODES and nx * nz > 2 * unpadded:
            per_w = c / self.width_d  # cutoff per d of width (m)
            w_max = _largest(lambda w: math.prod(_n_nodes(box, w * per_w, dx)) <= MAX_NODES,
                             0.0, self.width_d)
            return (f"{size}: kernel width {self.width_d:g} d (its {self.kernel} cutoff, "
                    f"{c / d:.3g} d, pads the extent on each side) is too wide for spacing "
                    f"{self.spacing_d:g} d; allowed: kernel width (--width) <= "
                    f"{_three_digits(w_max, up=False):.3g} d")
        s_min = 1.0 / _largest(lambda u: math.prod(_n_nodes(box, c, d / u)) <= MAX_NODES,
                               0.0, 1.0 / self.spacing_d)
        padded = ""
        if nx * nz > 2 * unpadded:
            padded = (f" at kernel width (--width) {self.width_d:g} d, whose cutoff {c / d:.3g} d "
                      "pads the extent on each side")
        return (f"{size}: spacing {self.spacing_d:g} d is too fine for the extent; allowed: "
                f"spacing (--spacing) >= {_three_digits(s_min, up=True):.3g} d{padded}")

    def _compute(self, tr, path):
        # -- prepare
        frame = FixedFrame.from_geometry(tr.geometry)
        geometry = _geometry_si(tr.geometry, frame, tr.radius)
        d = geometry["d"]
        width = self.width_d * d
        c = kernels.cutoff(self.kernel, width)
        idx = self._frame_indices(tr)
        x, z = self._grid(tr, idx, frame, geometry, c)
        nt, nz, nx = len(idx), len(z), len(x)
        # readers before the DEM recorded contacts have no contacts(); newer ones say
        # whether this run recorded them
        has_contacts = hasattr(tr, "contacts") and bool(getattr(tr, "has_contacts", True))
        density = geometry.get("density")
        block_of = (np.arange(nt) * self.n_blocks) // nt

        # snapshots: every snap-th frame of the window keeps its own fields
        snap = max(1, math.ceil(nt / self.max_snapshots))
        ns = len(range(0, nt, snap))
        phi_t = np.zeros((ns, nz, nx), dtype=np.float32)
        urx_t = np.full((ns, nz, nx), np.nan, dtype=np.float32)
        urz_t = np.full((ns, nz, nx), np.nan, dtype=np.float32)
        # sums over frames, in the order of kernels.GRAIN_FIELDS: 0 phi, 1 rho,
        # 2-3 relative momentum, 4-6 K (relative), 7-8 laboratory momentum
        blocks = np.zeros((self.n_blocks, len(kernels.GRAIN_FIELDS), nz, nx))
        sq = np.zeros((3, nz, nx))              # sums of squares: phi, u_rel_x, u_rel_z
        su = np.zeros((2, nz, nx))              # sums of the per-frame u_rel
        cnt = np.zeros((nz, nx))                # frames where the velocity is defined
        sig_c = np.zeros((4, nz, nx)) if has_contacts else None
        sig_c_blk = np.zeros((self.n_blocks, 4, nz, nx)) if has_contacts else None
        times = np.asarray(tr.times)[idx]
        n_eval = 0

        grid = kernels._grid_args(x, z)
        code = kernels.kernel_code(self.kernel)
        fbuf = np.empty((len(kernels.GRAIN_FIELDS), nz, nx))
        bar = None
        if self.progress:
            from tqdm import tqdm
            bar = tqdm(total=nt, desc="coarse-grain", unit="frame", leave=False)
        # -- accumulate
        for k, i, pos, vel, mass, radius in _iter_frames(tr, idx, self.stride):
            pos = frame.positions(pos)
            vel = frame.vectors(vel)
            vrel = vel - frame.static_velocity(pos)
            if not np.all(np.isfinite(mass)):
                mass = density * 4.0 / 3.0 * np.pi * radius**3 if density else np.pi * radius**2
            box = _box(pos, c, x, z)
            iz0, iz1, ix0, ix1 = box
            fbuf[:, iz0:iz1 + 1, ix0:ix1 + 1] = 0.0
            n_eval += kernels._spread_grains(*grid, code, width, pos, vrel, vel,
                                             np.ascontiguousarray(mass), np.pi * radius**2, fbuf)
            _accumulate_frame(fbuf, k // snap if k % snap == 0 else -1, block_of[k], box,
                              PHI_EMPTY, blocks, sq, su, cnt, phi_t, urx_t, urz_t)
            if has_contacts:
                a, b, force, point = tr.contacts(int(i))
                s, ne = kernels.spread_contacts(x, z, self.kernel, width, pos, a, b,
                                                frame.vectors(force), frame.positions(point))
                n_eval += ne
                s4 = s.reshape(4, nz, nx)
                sig_c += s4
                sig_c_blk[block_of[k]] += s4
            if bar is not None:
                bar.update()
        if bar is not None:
            bar.close()

        # -- conclude
        def means(s, n):
            with np.errstate(invalid="ignore", divide="ignore"):
                rho = s[1]
                ok = s[0] / n > PHI_EMPTY
                m = {"phi": s[0] / n, "rho": rho / n}
                for name, j in (("u_x", 7), ("u_z", 8), ("u_rel_x", 2), ("u_rel_z", 3)):
                    m[name] = np.where(ok, s[j] / rho, np.nan)
                stress = None
                if has_contacts:
                    K = s[4:7] / n
                    p = s[2:4] / n
                    r = rho / n
                    kin = -(K - np.stack([p[0] * p[0], p[0] * p[1], p[1] * p[1]])
                            / np.where(r > 0, r, np.inf))
                    stress = {"kxx": kin[0], "kxz": kin[1], "kzz": kin[2]}
                m["kin"] = stress
            return m

        n_per_block = np.bincount(block_of, minlength=self.n_blocks)
        total = blocks.sum(axis=0)
        mean = means(total, nt)
        blk = [means(blocks[b], n_per_block[b]) for b in range(self.n_blocks)]
        with np.errstate(invalid="ignore", divide="ignore"):
            phi_std = np.sqrt(np.maximum(sq[0] / nt - (total[0] / nt) ** 2, 0.0))
            mu = su / np.where(cnt > 0, cnt, np.nan)
            u_std = np.sqrt(np.maximum(sq[1:3] / np.where(cnt > 0, cnt, np.nan) - mu**2, 0.0))

        stress = stress_block = None
        if has_contacts:
            def total_stress(m, sc, n):
                return {"xx": m["kin"]["kxx"] + sc[0] / n, "xz": m["kin"]["kxz"] + sc[1] / n,
                        "zx": m["kin"]["kxz"] + sc[2] / n, "zz": m["kin"]["kzz"] + sc[3] / n}
            stress = total_stress(mean, sig_c, nt)
            per = [total_stress(blk[b], sig_c_blk[b], n_per_block[b]) for b in range(self.n_blocks)]
            stress_block = {k: np.stack([p[k] for p in per]) for k in stress}

        method = {
            "kernel": self.kernel,
            "kernel_width_d": self.width_d,
            "kernel_width_m": width,
            "kernel_cutoff_m": c,
            "kernel_std_per_direction_m": kernels.std_per_direction(self.kernel, width),
            "kernel_width_convention": ("gaussian: standard deviation, cut at 3w" if
                                        self.kernel == "gaussian" else "lucy: width = cutoff"),
            "grid_spacing_d": self.spacing_d,
            "grid_spacing_m": float(x[1] - x[0]),
            "grid_shape_zx": [int(nz), int(nx)],
            "grid_extent_m": [float(x[0]), float(x[-1]), float(z[0]), float(z[-1])],
            "time_window_s": [float(times[0]), float(times[-1])],
            "window_requested_s": list(self.window) if self.window else None,
            "stride": self.stride,
            "n_frames": int(nt),
            "snapshot_stride": int(snap),
            "n_snapshots": int(ns),
            "n_blocks": self.n_blocks,
            "frames_per_block": [int(v) for v in n_per_block],
            "velocity": "mass-weighted time average: sum of momentum density / sum of mass density",
            "static_phase": ("solid-body rotation of the drum subtracted grain by grain"
                             if frame.omega else "at rest"),
            "stress": ("kinetic + contact (branch-vector line integral), tension positive"
                       if has_contacts else "not recorded by the trajectory"),
            "trajectory": path,
            "trajectory_id": _trajectory_id(path),
        }
        self._n_eval = n_eval
        self._fields = FieldSet(
            x=x, z=z, t=times[::snap], phi=phi_t, u_rel_x=urx_t, u_rel_z=urz_t,
            phi_mean=mean["phi"], rho_mean=mean["rho"], u_x_mean=mean["u_x"],
            u_z_mean=mean["u_z"], u_rel_x_mean=mean["u_rel_x"], u_rel_z_mean=mean["u_rel_z"],
            phi_std=phi_std, u_rel_x_std=u_std[0], u_rel_z_std=u_std[1],
            phi_block=np.stack([b["phi"] for b in blk]),
            u_rel_x_block=np.stack([b["u_rel_x"] for b in blk]),
            u_rel_z_block=np.stack([b["u_rel_z"] for b in blk]),
            geometry=geometry, method=method, stress=stress, stress_block=stress_block)
