"""The numba kernels against slow naive Python code, compiled and under NUMBA_DISABLE_JIT=1.

The naive code below is written independently of the kernels: one Python loop per
cell, the boundary conditions spelled out, no ghost arrays.
"""
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import continuum


def naive_flux(model, R, P):
    if model in ("saint_venant", "bcre_modified"):
        return -0.5 * P["a"] * R * R
    return -P["a"] * R


def naive_exchange(model, R, theta, P):
    dth = theta - P["theta_n"]
    if model == "bcre":
        return P["rate"] * R * dth
    if R <= 0 and theta < P["theta_max"]:
        return 0.0
    f = 1.0
    if P["lam"] > 0 and R < P["lam"] and theta < P["theta_max"]:
        f = R / P["lam"]
    return P["rate"] * dth * f


def minmod(a, b):
    if a * b <= 0:
        return 0.0
    return a if abs(a) < abs(b) else b


def vanleer(a, b):
    if a * b <= 0:
        return 0.0
    return 2 * a * b / (a + b)


def naive_euler(h, R, S, dx, dt, model, P, limiter, small, bc):
    """One forward-Euler stage; bc = (left, left_value, right, right_value, h_period)."""
    n = len(h)
    left, hf, right, Q, hp = bc
    lim = {0: lambda a, b: 0.0, 1: minmod, 2: vanleer}[limiter]

    def hval(i):  # h with the boundary extension
        if 0 <= i < n:
            return h[i]
        if left == "periodic":
            return h[i % n] + hp * (i // n)
        if i < 0:
            if left == "open":
                return 2 * hf - h[-i - 1]
            return h[0] + i * (h[1] - h[0])
        return h[n - 1] + (i - n + 1) * (h[n - 1] - h[n - 2])

    def Rval(i):
        if 0 <= i < n:
            return R[i]
        if left == "periodic":
            return R[i % n]
        return R[0] if i < 0 else R[n - 1]

    def slope(val, i):
        return lim(val(i) - val(i - 1), val(i + 1) - val(i))

    F = []
    for j in range(n + 1):  # face between cells j-1 and j
        RL = Rval(j - 1) + 0.5 * slope(Rval, j - 1)
        RR = Rval(j) - 0.5 * slope(Rval, j)
        qL, qR = naive_flux(model, RL, P), naive_flux(model, RR, P)
        if RL <= RR:
            f = min(qL, qR)
        elif model in ("saint_venant", "bcre_modified") and RR < 0 < RL:
            f = 0.0
        else:
            f = max(qL, qR)
        F.append(f)
    if left == "wall":
        F[0] = 0.0
    if right == "wall":
        F[n] = 0.0
    elif right == "inflow":
        F[n] = -Q
    h_new, R_new = np.empty(n), np.empty(n)
    for i in range(n):
        up = hval(i) + 0.5 * slope(hval, i)
        down = hval(i - 1) + 0.5 * slope(hval, i - 1)
        s = (up - down) / dx
        theta = s if small else math.atan(s)
        rs = R[i] - dt / dx * (F[i + 1] - F[i])
        e = naive_exchange(model, R[i], theta, P)
        if (left == "wall" and i == 0) or rs + dt * e <= 0:
            R_new[i], h_new[i] = 0.0, h[i] + dt * S[i] + rs
        else:
            R_new[i], h_new[i] = rs + dt * e, h[i] + dt * (S[i] - e)
    return h_new, R_new, F[0], F[n]


def naive_step(h, R, S, dx, dt, model, P, scheme, small, bc):
    sc = continuum.SCHEMES[scheme]
    if sc.order == 1:
        return naive_euler(h, R, S, dx, dt, model, P, sc.limiter, small, bc)[:2]
    h1, R1, _, _ = naive_euler(h, R, S, dx, dt, model, P, sc.limiter, small, bc)
    h2, R2, _, _ = naive_euler(h1, R1, S, dx, dt, model, P, sc.limiter, small, bc)
    return 0.5 * (h + h2), 0.5 * (R + R2)


BCS = [("open", 0.0, "inflow", 0.003, 0.0), ("wall", 0.0, "wall", 0.0, 0.0),
       ("periodic", 0.0, "periodic", 0.0, 0.01)]


def random_setup(seed, n=16):
    rng = np.random.default_rng(seed)
    x = (np.arange(n) + 0.5) * 0.002
    h = 0.5 * x + rng.normal(0, 0.0005, n)
    R = np.abs(rng.normal(0.002, 0.002, n))
    R[rng.random(n) < 0.3] = 0.0
    S = rng.normal(0, 0.01, n)
    return h, R, S, 0.002


def compare_all(tol=1e-13):
    """Max relative difference between the stepper's advance (one step, compiled for each
    model) and naive_step, over every paper model, scheme, boundary kind, slope form and
    λ."""
    worst = 0.0
    paper = [(k, m) for k, m in continuum.MODELS.items() if m.FLUX]
    for seed, (model, m) in enumerate(paper):
        for scheme, sc in continuum.SCHEMES.items():
            for bc in BCS:
                for small in (True, False):
                    for lam in (0.0, 0.001):
                        h, R, S, dx = random_setup(seed)
                        params = continuum.Parameters(lam=lam, theta_max=0.5)
                        p = m.vector(params)
                        P = dict(a=p[0], rate=p[1], theta_n=p[2], lam=p[3], theta_max=p[4])
                        codes = continuum.Boundary(bc[0], bc[2], bc[1], bc[3], bc[4]).codes()
                        dt = m.kernels.stable_dt(h, R, dx, 0.5 * sc.cfl_max, p, small, *codes,
                                                 np.empty(len(h) + 4), np.empty(len(h) + 4),
                                                 np.empty(len(h)))
                        out = m.kernels.advance(h, R, S, np.zeros_like(h), dx, 0.0, dt,
                                                0.5 * sc.cfl_max, 1, p, sc.order, sc.limiter,
                                                small, *codes)
                        hn, Rn = naive_step(h, R, S, dx, dt, model, P, scheme, small, bc)
                        assert out[3] == 1
                        err = max(np.max(np.abs(out[0] - hn)) / np.max(np.abs(hn)),
                                  np.max(np.abs(out[1] - Rn)) / max(np.max(Rn), 1e-300))
                        worst = max(worst, err)
                        assert err < tol, (model, scheme, bc, small, lam, err)
    return worst


def test_kernels_match_naive_compiled():
    assert compare_all() < 1e-13


def test_scalar_plugins_match_naive():
    P = continuum.Parameters(lam=0.001, theta_max=0.6)
    for name, m in continuum.MODELS.items():
        if not m.FLUX:   # the paper's laws (μ(I) has its own naive code: tests/test_mu_i.py)
            continue
        p = m.vector(P)
        Pd = dict(a=p[0], rate=p[1], theta_n=p[2], lam=p[3], theta_max=p[4])
        for R in (0.0, 0.0005, 0.003):
            # the face flux between two equal states is q(R); with small_slope the kernels
            # take the slope for the angle itself
            assert m.module.face_flux(R, R, 0.0, 0.0, False, p) == pytest.approx(
                naive_flux(name, R, Pd), abs=0)
            for theta in (0.2, 0.45, 0.7):
                assert m.module.exchange(R, theta, True, p) == pytest.approx(
                    naive_exchange(name, R, theta, Pd), rel=1e-15, abs=1e-300)


def test_kernels_match_naive_without_jit():
    """The same comparison with NUMBA_DISABLE_JIT=1: the kernels' Python source itself."""
    here = Path(__file__).resolve().parent
    code = ("import sys; sys.path.insert(0, %r); import numba; "
            "assert numba.config.DISABLE_JIT; import test_continuum_naive as t; "
            "print(t.compare_all())" % str(here))
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1",
           "PYTHONPATH": os.pathsep.join([str(here.parent), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert float(proc.stdout.strip().splitlines()[-1]) < 1e-13


def test_stale_kernel_caches_are_dropped_when_any_kernel_source_changes(tmp_path):
    """numba keys a kernel's cache on its own file: a kernel that inlines another file's
    function would keep the old code. The package drops every cached kernel when any of
    its kernel sources changed, and leaves them when none did."""
    from continuum import drop_stale_kernel_caches

    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "b.py").write_text("y = 2\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    for name in ("b.k-1.py311.nbi", "b.k-1.py311.1.nbc"):
        (cache / name).write_text("old")
    assert drop_stale_kernel_caches(tmp_path, ("a.py", "b.py")) is True   # no stamp yet
    assert not list(cache.glob("*.nb?"))
    (cache / "b.k-1.py311.nbi").write_text("new")                        # numba writes again
    assert drop_stale_kernel_caches(tmp_path, ("a.py", "b.py")) is False
    assert (cache / "b.k-1.py311.nbi").is_file()
    (tmp_path / "a.py").write_text("x = 3\n")                            # the other file
    assert drop_stale_kernel_caches(tmp_path, ("a.py", "b.py")) is True
    assert not (cache / "b.k-1.py311.nbi").exists()
