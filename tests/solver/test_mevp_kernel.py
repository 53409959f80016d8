"""The mEVP pseudo-iteration kernel (solver.rheology.viscous_plastic.pseudo_iterations,
packed (n, 2)/(n, 3) layout, per-step constants, scalar pair sums) against an
independent numpy transcription of its equations: seed eq. 15 strain rates, the
Hibler (1979) stress, the adaptive alpha of Kimmritz et al. (2016), the relaxation
sigma^{p+1} = sigma^p + (sigma(V^p) - sigma^p) / alpha, mirror-ghost refresh, seed
eq. 13 stress divergence and the semi-implicit velocity update (solver/momentum.py)."""
from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

ITERATIONS = 3
SPACING = 2000.0


def _workspace(kernel: str, correction: bool):
    """A 9 x 9 jittered patch in a walled box (ghosts on all sides), forced by wind, a
    current and Coriolis, one step in so that the stresses are non-zero. Compact ice
    (A = 0.97, alpha ~ 60) west of x = 9 km, loose ice (A = 0.6, alpha at alpha_min) east."""
    rng = np.random.default_rng(11)
    state = lattice_state(9, 9, SPACING, thickness=lambda x, y: 0.5 + 0.2 * np.sin(x / 5000.0),
                          concentration=lambda x, y: np.where(x < 9000.0, 0.97, 0.6), lat=60.0)
    state.x += rng.uniform(-0.1, 0.1, state.n) * SPACING
    state.y += rng.uniform(-0.1, 0.1, state.n) * SPACING
    rheology = make_rheology("viscous-plastic", tolerance=1e-30, max_iterations=ITERATIONS, min_iterations=1,
                             wall_reaction=False)  # the reaction: tests/solver/test_walls.py
    model = DynamicsModel(IceParams(), rheology, kernel=kernel, gradient_correction=correction,
                          walls=(0.0, 0.0, 9 * SPACING, 9 * SPACING))
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=12.0, v_air=-6.0, u_water=0.1, v_water=0.05)
    model.step(state, forcing, 600.0)
    work = model._prepare(state)
    model._load_forcing(work, state, forcing, model._cache["index"], 600.0)
    n = work.n_real
    work.u_old[:] = work.u[:n]
    work.v_old[:] = work.v[:n]
    work.s11[:] = rng.normal(0.0, 500.0, work.s11.size)   # a non-trivial sigma^0
    work.s22[:] = rng.normal(-800.0, 300.0, work.s22.size)
    work.s12[:] = rng.normal(0.0, 200.0, work.s12.size)
    return model, rheology, work


def _reference(work, params, dt: float, rheology) -> tuple[np.ndarray, ...]:
    """ITERATIONS mEVP pseudo-iterations in numpy, straight from the equations."""
    n = work.n_real
    u, v = work.u.copy(), work.v.copy()
    s11, s22, s12 = work.s11.copy(), work.s22.copy(), work.s12.copy()
    owner = np.repeat(np.arange(n), np.diff(work.offsets))
    j = work.neighbours
    wx, wy = work.mdw_x, work.mdw_y
    M = work.mass_density
    parent, Q = work.ghost_parent, work.ghost_reflection
    ghosts = np.arange(n, n + parent.size)
    e2 = params.ellipse_ratio ** -2

    def pair_sum(values):
        return np.bincount(owner, values, minlength=n)

    for _ in range(ITERATIONS):
        du, dv = u[j] - u[owner], v[j] - v[owner]
        gxx, gxy = pair_sum(du * wx) / M[:n], pair_sum(du * wy) / M[:n]
        gyx, gyy = pair_sum(dv * wx) / M[:n], pair_sum(dv * wy) / M[:n]
        c = work.correction
        if work.corrected:
            gxx, gxy = gxx * c[:, 0] + gxy * c[:, 2], gxx * c[:, 1] + gxy * c[:, 3]
            gyx, gyy = gyx * c[:, 0] + gyy * c[:, 2], gyx * c[:, 1] + gyy * c[:, 3]
        e11, e22, e12 = gxx, gyy, 0.5 * (gxy + gyx)
        delta = np.sqrt((e11 ** 2 + e22 ** 2) * (1 + e2) + 4 * e2 * e12 ** 2 + 2 * e11 * e22 * (1 - e2))
        capped = np.maximum(delta, params.delta_min)
        zeta = work.strength / (2 * capped)
        eta = zeta * e2
        replacement = work.strength * delta / capped
        trace = (zeta - eta) * (e11 + e22) - 0.5 * replacement
        alpha = np.maximum(rheology.alpha_scale * math.pi * np.sqrt(
            rheology.stiffness * zeta * dt / (M[:n] * work.smoothing_length[:n] ** 2)), rheology.alpha_min)
        s11[:n] += (2 * eta * e11 + trace - s11[:n]) / alpha
        s22[:n] += (2 * eta * e22 + trace - s22[:n]) / alpha
        s12[:n] += (2 * eta * e12 - s12[:n]) / alpha
        a, b, cc = Q[:, 0], Q[:, 1], Q[:, 2]
        p11, p22, p12 = s11[parent], s22[parent], s12[parent]
        s11[ghosts] = a * a * p11 + 2 * a * b * p12 + b * b * p22
        s22[ghosts] = b * b * p11 + 2 * b * cc * p12 + cc * cc * p22
        s12[ghosts] = a * b * p11 + (a * cc + b * b) * p12 + b * cc * p22
        q11, q22, q12 = s11 / M ** 2, s22 / M ** 2, s12 / M ** 2
        t12 = q12[j] + q12[owner]
        ax = pair_sum((q11[j] + q11[owner]) * wx + t12 * wy)
        ay = pair_sum(t12 * wx + (q22[j] + q22[owner]) * wy)
        up, vp = u[:n], v[:n]
        drag = dt * work.water_coefficient * np.hypot(work.u_water - up, work.v_water - vp) / work.floe_thickness
        half_f = 0.5 * dt * work.coriolis
        ct, st = work.cos_turn, work.sin_turn
        diag = alpha + 1.0 + drag * ct
        off = drag * st + half_f
        rhs_x = (alpha * up + work.u_old + dt * (ax + work.bx) + drag * (ct * work.u_water - st * work.v_water)
                 + half_f * work.v_old)
        rhs_y = (alpha * vp + work.v_old + dt * (ay + work.by) + drag * (st * work.u_water + ct * work.v_water)
                 - half_f * work.u_old)
        det = diag ** 2 + off ** 2
        u_new, v_new = (diag * rhs_x + off * rhs_y) / det, (diag * rhs_y - off * rhs_x) / det
        u[:n], v[:n] = u_new, v_new
        u[ghosts] = Q[:, 0] * u[parent] + Q[:, 1] * v[parent]
        v[ghosts] = Q[:, 1] * u[parent] + Q[:, 2] * v[parent]
    return u, v, s11, s22, s12


@pytest.mark.parametrize("kernel,correction,threads", [("gaussian", False, 1), ("wendland", True, 1),
                                                       ("gaussian", True, 2)])
def test_kernel_matches_numpy_transcription(kernel, correction, threads):
    model, rheology, work = _workspace(kernel, correction)
    assert work.ghost_parent.size > 0 and np.abs(work.s11).max() > 0
    expected = _reference(work, model.params, 600.0, rheology)
    before = numba.get_num_threads()
    numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    try:
        done, _, _ = rheology.solve(work, 600.0, model.params)
    finally:
        numba.set_num_threads(before)
    assert done == ITERATIONS
    for name, got, want in zip(("u", "v", "s11", "s22", "s12"), (work.u, work.v, work.s11, work.s22, work.s12),
                               expected):
        scale = np.abs(want).max()
        # sums of <= 30 float64 terms in another order and a/(2b) vs 0.5 a (1/b): each
        # differs by ~1e-15 relative and three contracting iterations keep it there
        # (measured <= 6e-16 of the field's scale); a 0.1 % change of alpha_min or of
        # alpha_scale moves the fields by 1e-4 of their scale, so 1e-11 separates the two.
        assert np.abs(got - want).max() <= 1e-11 * scale, (name, np.abs(got - want).max(), scale)
