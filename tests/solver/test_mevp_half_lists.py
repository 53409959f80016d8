"""Symmetric half pair lists in the multi-thread mEVP kernel (solver.half_pairs,
solver.rheology.viscous_plastic.pseudo_iterations_half) against the full lists
(ViscousPlastic.pair_lists = "full"): agreement to rounding, pairwise momentum
conservation, determinism, with and without gradient correction, and the fall-backs (one
thread, lists that are not symmetric)."""
from __future__ import annotations

import dataclasses

import numba
import numpy as np
import pytest

import solver.rheology.viscous_plastic as vp
from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.half_pairs import build_half_pairs, chunk_bounds
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

SPACING = 2000.0
FIELDS = ("u", "v", "s11", "s22", "s12")

pytestmark = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2,
                                reason="the half lists are used on two threads or more")


def _workspace(kernel="gaussian", correction=False, walls=True, n_side=12, **options):
    """A jittered n_side x n_side patch (compact ice west, loose ice east), in a walled box
    (ghosts on all sides) or free, one step in so that the stresses are non-zero."""
    rng = np.random.default_rng(11)
    state = lattice_state(n_side, n_side, SPACING, thickness=lambda x, y: 0.5 + 0.2 * np.sin(x / 5000.0),
                          concentration=lambda x, y: np.where(x < n_side * SPACING / 2, 0.97, 0.6), lat=60.0)
    state.x += rng.uniform(-0.1, 0.1, state.n) * SPACING
    state.y += rng.uniform(-0.1, 0.1, state.n) * SPACING
    settings = dict(tolerance=1e-30, max_iterations=40, min_iterations=1)
    settings.update(options)
    rheology = make_rheology("viscous-plastic", **settings)
    box = (0.0, 0.0, n_side * SPACING, n_side * SPACING) if walls else None
    model = DynamicsModel(IceParams(), rheology, kernel=kernel, gradient_correction=correction, walls=box,
                          parallel_threshold=0)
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


def _solve(model, rheology, work, pair_lists, threads=2, stats=None):
    """(iterations, fields) of one solve from a copy of ``work``'s start."""
    saved = {name: getattr(work, name).copy() for name in FIELDS}
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        done, _, _ = dataclasses.replace(rheology, pair_lists=pair_lists).solve(work, 600.0, model.params,
                                                                                 stats=stats)
    finally:
        numba.set_num_threads(before)
    out = {name: getattr(work, name).copy() for name in FIELDS}
    for name, values in saved.items():
        getattr(work, name)[:] = values
    return done, out


@pytest.mark.parametrize("kernel,correction,options", [
    ("gaussian", False, {}),
    ("wendland", False, {}),
    ("gaussian", True, {}),
    ("wendland", True, {"stopping": "error", "alpha_scale": 0.2, "error_tolerance": 1e-12}),
    ("gaussian", False, {"uniform_alpha": True}),
    ("gaussian", False, {"stopping": "error", "alpha_scale": 0.2, "error_tolerance": 1e-12}),
    ("wendland", False, {"method": "evp", "evp_subcycles": 40}),
])
def test_half_lists_match_full_lists_to_rounding(kernel, correction, options, half_kernel_counter):
    model, rheology, work = _workspace(kernel, correction, **options)
    assert work.corrected == correction
    assert work.ghost_parent.size > 0
    calls = half_kernel_counter()
    done_half, half = _solve(model, rheology, work, "half")
    assert calls, "the half lists were not used"
    done_full, full = _solve(model, rheology, work, "full")
    assert done_half == done_full
    _assert_rounding_apart(half, full, work.n_real)


def _assert_rounding_apart(half, full, n):
    """Real particles and their mirror ghosts (indices >= n) alike."""
    for name in FIELDS:
        scale = np.abs(full[name]).max()
        # the same terms summed in another order (a pair's two-sided term joins j's sum out of
        # list order; m_j (d g) against (m_j g) d): ~1e-16 relative per sum, kept there by
        # the contracting iteration (measured <= 1e-14 of the scale over 40 iterations, and
        # 6e-14 on the 50k bench over 200); a 0.1 % change of alpha_min moves the fields by
        # ~1e-4 of their scale, so 1e-11 tells rounding from a wrong term. A ghost's row is
        # its parent's mirrored, so the same bound holds there
        assert np.abs(half[name][:n] - full[name][:n]).max() <= 1e-11 * scale, name
        assert np.abs(half[name][n:] - full[name][n:]).max() <= 1e-11 * scale, f"{name} (ghosts)"


@pytest.mark.parametrize("correction,options,frozen", [
    (False, {}, False),
    (True, {"stopping": "error", "alpha_scale": 0.2, "error_tolerance": 1e-12}, False),
    (False, {"uniform_alpha": True}, False),
    (True, {}, True),
])
def test_ghost_rows_mirror_the_parents_after_a_half_solve(correction, options, frozen, half_kernel_counter):
    """The kernel writes the ghosts' stress rows in one serial loop between its passes,
    from the parents' stress in its own rows: after the solve a ghost holds the mirror of
    its parent's final velocity and (for an iterated parent) final stress. A frozen
    parent's stress is redone from the final velocities at the end of the solve; its
    ghosts keep the mirror of the fixed stress the iterations used, in both kernels."""
    model, rheology, work = _workspace("gaussian", correction, **options)
    n = work.n_real
    assert work.ghost_parent.size > 0
    if frozen:
        _, _, bound = dataclasses.replace(rheology, active_set_bound=1.0).active_set(work, 600.0, model.params)
        rheology = dataclasses.replace(rheology, active_set_bound=float(np.quantile(bound, 0.4)))
    _, inactive, _ = rheology.active_set(work, 600.0, model.params)
    assert (inactive.size > 0) == frozen
    calls = half_kernel_counter()
    _, half = _solve(model, rheology, work, "half")
    assert calls, "the half lists were not used"
    parent = work.ghost_parent
    q11, q12, q22 = work.ghost_reflection[:, 0], work.ghost_reflection[:, 1], work.ghost_reflection[:, 2]
    up, vp_ = half["u"][parent], half["v"][parent]
    # a reflection is two products and a sum of each parent value: rounding of 1e-16 relative,
    # so 1e-14 of the field's scale separates it from a stale or unmirrored row
    np.testing.assert_allclose(half["u"][n:], q11 * up + q12 * vp_, rtol=0, atol=1e-14 * np.abs(half["u"]).max())
    np.testing.assert_allclose(half["v"][n:], q12 * up + q22 * vp_, rtol=0, atol=1e-14 * np.abs(half["v"]).max())
    s11, s22, s12 = half["s11"].copy(), half["s22"].copy(), half["s12"].copy()
    vp.mirror_ghost_stress(n, s11, s22, s12, parent, work.ghost_reflection, rheology._ghost_offset(work), work.bx,
                           work.by, work.mass_density)
    active_parent = np.ones(n, bool)
    active_parent[inactive] = False
    active_parent = active_parent[parent]
    assert active_parent.any()
    # the stress mirror is 3-term sums of products plus the body-force term: ~1e-16 rounding, so 1e-14 as above
    for name, mirrored in (("s11", s11), ("s22", s22), ("s12", s12)):
        np.testing.assert_allclose(half[name][n:][active_parent], mirrored[n:][active_parent], rtol=0,
                                   atol=1e-14 * np.abs(half[name]).max(), err_msg=name)


@pytest.mark.parametrize("correction", [False, True])
def test_half_lists_with_frozen_particles_match_full_lists(correction, half_kernel_counter):
    """The active set's frozen particles: their two-sided entries towards active neighbours
    stay, the rest of their lists goes (solver.half_pairs)."""
    model, rheology, work = _workspace("gaussian", correction)
    params = model.params
    _, _, bound = dataclasses.replace(rheology, active_set_bound=1.0).active_set(work, 600.0, params)
    threshold = float(np.quantile(bound, 0.4))
    rheology = dataclasses.replace(rheology, active_set_bound=threshold)
    calls = half_kernel_counter()
    stats_half: dict = {}
    done_half, half = _solve(model, rheology, work, "half", stats=stats_half)
    assert calls
    stats_full: dict = {}
    done_full, full = _solve(model, rheology, work, "full", stats=stats_full)
    assert 0 < stats_half["inactive"] == stats_full["inactive"] < work.n_real
    assert done_half == done_full
    _assert_rounding_apart(half, full, work.n_real)


@pytest.mark.parametrize("correction", [False, True])
def test_half_lists_are_deterministic(correction):
    model, rheology, work = _workspace("gaussian", correction, n_side=30)
    runs = [_solve(model, rheology, work, "half") for _ in range(3)]
    for done, fields in runs[1:]:
        assert done == runs[0][0]
        for name in FIELDS:
            assert np.array_equal(fields[name], runs[0][1][name]), name


def test_internal_forces_cancel_pairwise():
    """Explicit VP without ghosts, drag, Coriolis or wind: V' - V^n = dt a, so
    sum_k m_k (V'_k - V^n_k) is the sum of the internal forces, zero to rounding."""
    model, rheology, work = _workspace("gaussian", walls=False, method="explicit", check_stability=False)
    assert work.ghost_parent.size == 0
    work.water_coefficient = 0.0
    work.coriolis[:] = 0.0
    work.bx[:] = 0.0
    work.by[:] = 0.0
    n = work.n_real
    rng = np.random.default_rng(5)
    work.u[:n] = rng.normal(0.0, 0.1, n)     # a sheared, converging field: sigma(V) != 0
    work.v[:n] = rng.normal(0.0, 0.1, n)
    dt = 600.0
    m = work.mass[:n]
    for pair_lists in ("half", "full"):
        _, fields = _solve(model, rheology, work, pair_lists)
        for name, old in (("u", work.u_old), ("v", work.v_old)):
            force = m * (fields[name][:n] - old) / dt
            assert np.abs(force).max() > 0
            # the pair terms cancel exactly; what is left is the rounding of the ~25-term
            # sums and of V' - V^n, about eps |m a|_max per particle (measured 1.5e-15 of
            # |m a|_max over the 144 particles; a missing or one-sided pair term is ~1e-2)
            assert abs(force.sum()) <= 1e-15 * n * np.abs(force).max(), (pair_lists, name, force.sum())


def test_serial_path_keeps_the_full_lists(half_kernel_counter):
    """One thread: ``solve_serial`` (the full lists), the same bits as pair_lists = "full"."""
    model, rheology, work = _workspace("wendland", correction=True)
    calls = half_kernel_counter()
    done_half, half = _solve(model, rheology, work, "half", threads=1)
    done_full, full = _solve(model, rheology, work, "full", threads=1)
    assert not calls
    assert done_half == done_full
    for name in FIELDS:
        assert np.array_equal(half[name], full[name]), name


def test_lists_that_are_not_symmetric_are_refused():
    model, rheology, work = _workspace("gaussian")
    n = work.n_real
    frozen = np.zeros(n, np.bool_)
    bounds = chunk_bounds(n, 2)
    *_, balanced = build_half_pairs(n, work.offsets, work.neighbours, work.dw_x, work.dw_y, bounds, frozen)
    assert balanced
    neighbours = work.neighbours.copy()
    # particle k lists, in place of a smaller neighbour of its range, a larger one of the
    # range that does not list k
    k = next(k for k in range(1, bounds[1])
             if any(j < k for j in work.neighbours[work.offsets[k]:work.offsets[k + 1]]))
    listed = neighbours[work.offsets[k]:work.offsets[k + 1]]
    slot = work.offsets[k] + int(np.flatnonzero(listed < k)[0])
    stranger = next(j for j in range(k + 1, bounds[1]) if j not in set(listed.tolist()))
    neighbours[slot] = stranger
    *_, balanced = build_half_pairs(n, work.offsets, neighbours, work.dw_x, work.dw_y, bounds, frozen)
    assert not balanced


def test_pair_lists_option_is_checked():
    with pytest.raises(ValueError, match="pair_lists"):
        make_rheology("viscous-plastic", pair_lists="quarter")
