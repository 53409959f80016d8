"""The mEVP active set (solver.rheology.viscous_plastic: ``stress_speed_bounds`` and the
``active``/``inactive`` lists of ``pseudo_iterations``; docs/bench/mevp-active-set.md).

Set-up: an 18 x 10 lattice at 1 km in a walled box, compact ice (A = 0.97, h = 0.4 m,
P ~ 2900 N/m) in the west half and loose thin ice (A = 0.3, h = 0.05 m, P ~ 1e-4 N/m)
in the east half, under a wind that pushes both against the west wall."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.model import DynamicsModel
from solver.momentum import free_drift_update
from solver.params import IceParams
from solver.rheology import make_rheology
from solver.rheology.viscous_plastic import stress_speed_bounds, stress_speed_bounds_serial, viscous_plastic_stress
from solver.sph import stress_divergence_all, velocity_gradients

SPACING = 1000.0
NX, NY = 18, 10
DT = 60.0


def _workspace(active_set_bound: float, thin: bool = True, **options):
    rng = np.random.default_rng(5)
    half = NX * SPACING / 2

    def thickness(x, y):
        return np.where(x < half, 0.4, 0.05) if thin else np.full(x.size, 0.4)

    def concentration(x, y):
        return np.where(x < half, 0.97, 0.3) if thin else np.full(x.size, 0.97)

    state = lattice_state(NX, NY, SPACING, thickness=thickness, concentration=concentration, lat=40.0)
    state.x += rng.uniform(-0.1, 0.1, state.n) * SPACING
    state.y += rng.uniform(-0.1, 0.1, state.n) * SPACING
    rheology = make_rheology("viscous-plastic", active_set_bound=active_set_bound, **options)
    model = DynamicsModel(IceParams(), rheology, walls=(0.0, 0.0, NX * SPACING, NY * SPACING))
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=-15.0, v_air=4.0, u_water=0.05, v_water=-0.02)
    for _ in range(3):
        model.step(state, forcing, DT)
    work = model._prepare(state)
    model._load_forcing(work, state, forcing, model._cache["index"], DT)
    n = work.n_real
    work.u[:n] = state.u[model._cache["index"]]
    work.v[:n] = state.v[model._cache["index"]]
    work.u_old[:] = work.u[:n]
    work.v_old[:] = work.v[:n]
    parent, refl = work.ghost_parent, work.ghost_reflection
    work.u[n:] = refl[:, 0] * work.u[parent] + refl[:, 1] * work.v[parent]
    work.v[n:] = refl[:, 1] * work.u[parent] + refl[:, 2] * work.v[parent]
    return model, rheology, work


def _copy(work):
    return dataclasses.replace(work, **{f.name: getattr(work, f.name).copy() for f in dataclasses.fields(work)
                                        if isinstance(getattr(work, f.name), np.ndarray)})


def test_bound_holds_for_the_converged_stress():
    """dt |a_k| <= dt B_k at every particle for the stresses of a full, tightly converged solve:
    the bound is what makes leaving a particle at free drift safe."""
    model, rheology, work = _workspace(0.0, tolerance=1e-9, max_iterations=3000)
    full = dataclasses.replace(rheology, active_set_bound=1e-4)
    _, _, bound = full.active_set(work, DT, model.params)
    rheology.solve(work, DT, model.params)
    n = work.n_real
    inv_sq = 1.0 / work.mass_density ** 2
    ax, ay = stress_divergence_all(work.s11 * inv_sq, work.s22 * inv_sq, work.s12 * inv_sq, work.mass, n,
                                   work.offsets, work.neighbours, work.dw_x, work.dw_y)
    speed = DT * np.hypot(ax, ay)
    assert (speed <= bound).all(), float(np.max(speed / bound))
    # and it separates the two kinds of ice: loose ice with no compact ice and no wall ghost
    # among its neighbours (a wall carries the reaction to the wind, so loose ice at a wall
    # is bounded by that) lies far below the compact ice (measured 2.3e-6 against 0.73 m/s)
    compact = work.concentration > 0.9
    quiet = np.array([not compact[k] and (work.neighbours[work.offsets[k]:work.offsets[k + 1]] < n).all()
                      and not compact[work.neighbours[work.offsets[k]:work.offsets[k + 1]]].any() for k in range(n)])
    assert quiet.sum() >= 4
    # 1e-5 and 0.1: a factor 4 above and 7 below those measured values
    assert bound[quiet].max() < 1e-5 and bound[compact].min() > 0.1

def test_inactive_particles_are_free_drift_with_consistent_stress():
    model, rheology, work = _workspace(1e-4, max_iterations=3000)
    active, inactive, bound = rheology.active_set(work, DT, model.params)
    assert 0 < inactive.size < work.n_real
    # 1e-4 is the active_set_bound given to _workspace: the split's own threshold, compared exactly
    assert (bound[inactive] <= 1e-4).all() and (bound[active] > 1e-4).all()
    n = work.n_real
    u_free = work.u_old.copy()
    v_free = work.v_old.copy()
    free_drift_update(u_free, v_free, work.bx, work.by, work.u_water, work.v_water, work.water_coefficient,
                      work.floe_thickness, work.coriolis, work.cos_turn, work.sin_turn, DT, n)
    stats = {}
    iterations, residual, warnings = rheology.solve(work, DT, model.params, stats=stats)
    assert stats["inactive"] == inactive.size and stats["active"] == active.size
    # the solve's bounds come from the same kernels as active_set's (bit-identical): exact under approx's default
    assert stats["largest_inactive_bound"] == pytest.approx(bound[inactive].max())
    assert residual < rheology.tolerance and not warnings
    # the same free-drift update (same Newton iteration), compiled with other fast-math flags:
    # equal to rounding (1e-15 relative)
    assert np.allclose(work.u[inactive], u_free[inactive], rtol=0, atol=1e-15 * np.abs(u_free).max())
    assert np.allclose(work.v[inactive], v_free[inactive], rtol=0, atol=1e-15 * np.abs(u_free).max())
    # the stress of an inactive particle is sigma(V) of the returned field (ghosts refreshed)
    parent, refl = work.ghost_parent, work.ghost_reflection
    u_all, v_all = work.u.copy(), work.v.copy()
    u_all[n:] = refl[:, 0] * u_all[parent] + refl[:, 1] * v_all[parent]
    v_all[n:] = refl[:, 1] * u_all[parent] + refl[:, 2] * v_all[parent]
    g = velocity_gradients(u_all, v_all, work.mass, work.mass_density, n, work.offsets, work.neighbours,
                           work.dw_x, work.dw_y, work.correction, work.corrected)
    p = model.params
    for k in inactive:
        expected = viscous_plastic_stress(g[k, 0], g[k, 1], g[k, 2], g[k, 3], work.strength[k],
                                          p.ellipse_ratio ** -2, p.delta_min, True)[:3]
        scale = work.strength[k]
        # the same law on the same field, summed in another order: rounding of P
        assert np.allclose((work.s11[k], work.s22[k], work.s12[k]), expected, rtol=0, atol=1e-12 * scale)


def test_active_set_close_to_full_solve():
    """Against the full solve, both converged tightly: the velocity differs by at most the
    largest inactive bound (a bound per step; the active particles feel the change only
    through the weak particles' stress, itself bounded by it)."""
    tight = {"tolerance": 1e-10, "max_iterations": 4000}
    model, full, work = _workspace(0.0, **tight)
    with_set = dataclasses.replace(full, active_set_bound=1e-4)
    work_set = _copy(work)
    full.solve(work, DT, model.params)
    stats = {}
    with_set.solve(work_set, DT, model.params, stats=stats)
    n = work.n_real
    difference = np.hypot(work.u[:n] - work_set.u[:n], work.v[:n] - work_set.v[:n])
    assert stats["inactive"] > 0
    assert difference.max() <= stats["largest_inactive_bound"]


def test_all_strong_is_bit_identical_to_no_active_set():
    model, rheology, work = _workspace(1e-4, thin=False, tolerance=1e-30, max_iterations=40)
    active, inactive, _ = rheology.active_set(work, DT, model.params)
    assert inactive.size == 0
    plain = _copy(work)
    rheology.solve(work, DT, model.params)
    dataclasses.replace(rheology, active_set_bound=0.0).solve(plain, DT, model.params)
    for name in ("u", "v", "s11", "s22", "s12"):
        assert np.array_equal(getattr(work, name)[:work.n_real], getattr(plain, name)[:work.n_real]), name


def test_no_active_particle_runs_no_iteration():
    model, rheology, work = _workspace(1e6)
    stats = {}
    iterations, residual, warnings = rheology.solve(work, DT, model.params, stats=stats)
    assert (iterations, residual, warnings) == (0, 0.0, [])
    assert stats["active"] == 0 and np.isfinite(work.u).all() and np.isfinite(work.s11).all()


def test_bound_direct_sum():
    """stress_speed_bounds against the sum written out for one particle."""
    model, rheology, work = _workspace(1e-4)
    n = work.n_real
    offset = rheology._ghost_offset(work)
    e = model.params.ellipse_ratio
    bound = stress_speed_bounds(n, work.offsets, work.neighbours, work.mdw_x, work.mdw_y, work.mass,
                                work.mass_density, work.strength, work.ghost_parent, offset, work.bx, work.by,
                                e ** -2, DT)
    # the largest principal stress on the ellipse, written out: max over the curve of
    # |sigma_1| / P with (s + 1)^2 + e^2 d^2 = 1, sigma_1 = P (s + d) / 2
    t = np.linspace(0.0, 2.0 * np.pi, 200001)
    c_e = np.max(np.abs(-1.0 + np.cos(t) + np.sin(t) / e)) / 2.0
    parent = work.ghost_parent
    reaction = work.mass_density[parent] * np.maximum(work.bx[parent] * offset[:, 0] + work.by[parent] * offset[:, 1], 0.0)
    strength = np.concatenate([c_e * work.strength, c_e * work.strength[parent] + reaction])
    weight = strength / work.mass_density ** 2
    for k in (0, n // 2, n - 1):
        j = work.neighbours[work.offsets[k]:work.offsets[k + 1]]
        grad = np.hypot(work.dw_x[work.offsets[k]:work.offsets[k + 1]], work.dw_y[work.offsets[k]:work.offsets[k + 1]])
        expected = DT * np.sum(grad * np.maximum(work.mass[j], work.mass[k]) * (weight[j] + weight[k]))
        # c_e from 2e5 samples of the curve (relative error ~1e-10) and m_j |grad W| / m_j: 1e-9
        assert bound[k] == pytest.approx(expected, rel=1e-9)


def test_serial_bounds_equal_the_parallel_kernel():
    """The one-thread twin used for small sets gives the parallel kernel's bounds bit for
    bit (each particle's sum is the same arithmetic in the same order)."""
    model, rheology, work = _workspace(1e-4)
    args = (work.n_real, work.offsets, work.neighbours, work.mdw_x, work.mdw_y, work.mass, work.mass_density,
            work.strength, work.ghost_parent, rheology._ghost_offset(work), work.bx, work.by,
            model.params.ellipse_ratio ** -2, DT)
    np.testing.assert_array_equal(stress_speed_bounds_serial(*args), stress_speed_bounds(*args))


def test_negative_bound_refused():
    with pytest.raises(ValueError, match="active_set_bound"):
        make_rheology("viscous-plastic", active_set_bound=-1.0)


def test_serial_twin_agrees_with_the_parallel_kernel():
    """Small sets run the one-thread compilation (solver.serial.serial_twin): the same
    arithmetic per particle, so with a fixed iteration count the fields agree to rounding
    (the parallel residual sums in another order; the fields do not depend on it)."""
    import numba

    model, rheology, work = _workspace(1e-4, tolerance=1e-30, max_iterations=30, min_iterations=30)
    serial = _copy(work)
    threads = numba.get_num_threads()
    rheology.solve(work, DT, model.params)
    numba.set_num_threads(1)
    try:
        rheology.solve(serial, DT, model.params)
    finally:
        numba.set_num_threads(threads)
    n = work.n_real
    for name in ("u", "v", "s11", "s22", "s12"):
        a, b = getattr(work, name)[:n], getattr(serial, name)[:n]
        # same operations in the same order per particle: equal up to a few ulps of the field's scale
        assert np.allclose(a, b, rtol=0, atol=1e-13 * np.abs(a).max()), name


def test_default_bound_is_the_tolerance():
    model, rheology, work = _workspace(1e-4)
    for tolerance in (1e-5, 1e-4):    # loose-ice bounds here: 1.3e-6 m/s and up
        default = make_rheology("viscous-plastic", tolerance=tolerance)
        assert default.active_set_bound is None
        active, inactive, bound = default.active_set(work, DT, model.params)
        assert inactive.size and (bound[inactive] <= tolerance).all() and (bound[active] > tolerance).all()
