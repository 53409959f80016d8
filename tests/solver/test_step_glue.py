"""The compiled per-step glue of small sets gives the bits of the numpy it replaced:
numpy's pairwise summation order, the step totals and the workspace cache check."""
import numpy as np
import pytest

from solver.diagnostics import StepDiagnostics, alive_totals, fill_totals, pairwise_sum
from solver.small_sets import (advance_positions, append_ghosts, cache_matches, derived_fields, forcing_terms,
                               gather_alive, gather_finite, load_velocity_stress, scatter_step)
from solver.state import ParticleState


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 15, 16, 127, 128, 129, 255, 256, 257, 1000, 4099])
def test_pairwise_sum_is_numpy_sum_to_the_bit(n):
    rng = np.random.default_rng(n)
    values = rng.normal(size=n) * 10.0 ** rng.uniform(-6, 6, n)   # wide magnitudes: order shows
    assert pairwise_sum(values, 0, n) == np.sum(values)
    if n > 3:
        assert pairwise_sum(values, 3, n - 3) == np.sum(values[3:])


def _numpy_totals(state, dt):
    a = state.alive
    m, u, v, sl = state.mass[a], state.u[a], state.v[a], state.smoothing_length[a]
    cfl = float(np.max(np.hypot(u, v) * dt / sl)) if m.size else 0.0
    return (float(0.5 * np.sum(m * (u * u + v * v))), float(np.sum(m)), float(np.sum(m * u)),
            float(np.sum(m * v)), cfl)


def _state(n, rng):
    x = rng.uniform(0.0, 5e4, n)
    return ParticleState.create(x, x[::-1].copy(), np.full(n, 40.0), rng.uniform(1e8, 1e9, n),
                                rng.uniform(0.1, 1.0, n), rng.uniform(1e3, 3e3, n),
                                u=rng.normal(0.0, 0.3, n), v=rng.normal(0.0, 0.3, n))


@pytest.mark.parametrize("n", [1, 49, 300])
def test_alive_totals_match_the_numpy_formulation(n):
    rng = np.random.default_rng(5 + n)
    state = _state(n, rng)
    assert alive_totals(state.alive, state.mass, state.u, state.v, state.smoothing_length, 60.0) == \
        _numpy_totals(state, 60.0)
    state.alive[::3] = False                      # retired particles are left out
    diag = StepDiagnostics()
    fill_totals(diag, state, 60.0)
    assert (diag.kinetic_energy, diag.total_mass, diag.momentum_x, diag.momentum_y, diag.cfl) == \
        _numpy_totals(state, 60.0)
    state.alive[:] = False
    assert alive_totals(state.alive, state.mass, state.u, state.v, state.smoothing_length, 60.0) == \
        (0.0, 0.0, 0.0, 0.0, 0.0)


def test_alive_totals_cfl_is_nan_with_a_nan_velocity_as_numpy_max():
    state = _state(20, np.random.default_rng(2))
    state.u[7] = np.nan
    assert np.isnan(alive_totals(state.alive, state.mass, state.u, state.v, state.smoothing_length, 60.0)[4])
    state.alive[7] = False
    assert np.isfinite(alive_totals(state.alive, state.mass, state.u, state.v, state.smoothing_length, 60.0)[4])


def test_cache_matches_exactly_the_alive_set_and_values():
    state = _state(30, np.random.default_rng(9))
    index = np.flatnonzero(state.alive)[::-1].copy()      # any workspace order
    cached = [a[index].copy() for a in (state.x, state.y, state.mass, state.floe_thickness)]
    arrays = (state.x, state.y, state.mass, state.floe_thickness)
    assert cache_matches(state.alive, index, *arrays, *cached)
    for array in arrays:
        saved = array[4]
        array[4] = np.nextafter(saved, np.inf)             # one ulp is a change
        assert not cache_matches(state.alive, index, *arrays, *cached)
        array[4] = np.nan
        assert not cache_matches(state.alive, index, *arrays, *cached)
        array[4] = saved
    state.alive[3] = False                                 # a retired particle: the set changed
    assert not cache_matches(state.alive, index, *arrays, *cached)
    keep = index != 3                                      # ... and the lists without it match again
    assert cache_matches(state.alive, index[keep], *arrays, *[c[keep] for c in cached])


def test_forcing_gather_and_terms_match_numpy():

    rng = np.random.default_rng(12)
    n = 40
    index = rng.permutation(n)[:31]
    arrays = tuple(rng.normal(0.0, 1.0, n) for _ in range(6))
    out = np.empty((6, index.size))
    assert gather_finite(index, arrays, out) == -1
    assert all(np.array_equal(out[i], arrays[i][index]) for i in range(6))
    arrays[3][index[5]] = np.inf
    arrays[4][index[0]] = np.nan
    assert gather_finite(index, arrays, out) == 3          # the first array with a bad value
    missing = np.setdiff1d(np.arange(n), index)[0]
    arrays[1][missing] = np.nan                            # a particle not gathered is not checked
    arrays[3][index[5]] = arrays[4][index[0]] = 0.5
    assert gather_finite(index, arrays, out) == -1
    u_w, v_w, dudt, dvdt, f = (rng.normal(0.0, s, n) for s in (0.5, 0.5, 1e-4, 1e-4, 1e-4))
    tilt_x, tilt_y, u_end, v_end = (np.full(n, 7.0) for _ in range(4))
    forcing_terms(u_w, v_w, dudt, dvdt, f, True, 60.0, tilt_x, tilt_y, u_end, v_end)
    assert np.array_equal(tilt_x, dudt - f * v_w) and np.array_equal(tilt_y, dvdt + f * u_w)
    assert np.array_equal(u_end, u_w + 0.5 * 60.0 * dudt) and np.array_equal(v_end, v_w + 0.5 * 60.0 * dvdt)
    forcing_terms(u_w, v_w, dudt, dvdt, f, False, 60.0, tilt_x, tilt_y, u_end, v_end)
    assert np.array_equal(tilt_x, dudt - f * v_w)          # other tilts: left as the caller set them


def test_substep_gather_advance_and_scatter_match_numpy():

    rng = np.random.default_rng(13)
    n_state, n = 30, 22
    index = rng.permutation(n_state)[:n]
    u, v, s11, s22, s12 = (rng.normal(0.0, 1.0, n_state) for _ in range(5))
    parent = np.array([0, 4, 4, 21], np.int64)
    reflection = rng.normal(0.0, 1.0, (parent.size, 3))
    work = [np.full(n + parent.size, 9.0) for _ in range(2)] + [np.empty(n) for _ in range(2)] + \
        [np.full(n + parent.size, 9.0) for _ in range(3)]
    load_velocity_stress(index, u, v, s11, s22, s12, parent, reflection, *work)
    wu, wv, wu_old, wv_old, w11, w22, w12 = work
    u0, v0 = u[index], v[index]
    assert np.array_equal(wu[:n], u0) and np.array_equal(wv[:n], v0)
    assert np.array_equal(wu_old, u0) and np.array_equal(wv_old, v0)
    assert np.array_equal(wu[n:], reflection[:, 0] * u0[parent] + reflection[:, 1] * v0[parent])
    assert np.array_equal(wv[n:], reflection[:, 1] * u0[parent] + reflection[:, 2] * v0[parent])
    assert np.array_equal(w11[:n], s11[index]) and np.all(w11[n:] == 9.0)   # ghost stress: the solver's
    x, y = rng.uniform(0.0, 1e4, (2, n))
    xe, ye = x + 60.0 * u0, y + 60.0 * v0
    assert advance_positions(x, y, u0, v0, 60.0)
    assert np.array_equal(x, xe) and np.array_equal(y, ye)
    v0[3] = np.nan
    assert not advance_positions(x, y, u0, v0, 60.0)
    assert np.array_equal(x, xe)                            # nothing moved
    state = [np.zeros(n_state) for _ in range(7)]
    scatter_step(index, x, y, u0, v0, w11, w22, w12, *state)
    for target, source in zip(state, (x, y, u0, v0, w11[:n], w22[:n], w12[:n])):
        assert np.array_equal(target[index], source, equal_nan=True)
    assert np.all(state[0][np.setdiff1d(np.arange(n_state), index)] == 0.0)


def test_rebuild_gathers_and_derived_fields_match_numpy():

    rng = np.random.default_rng(14)
    n_state, n = 25, 18
    index = rng.permutation(n_state)[:n]
    x, y, sl, mass = (rng.uniform(1.0, 2.0, n_state) * s for s in (1e4, 1e4, 2e3, 1e9))
    gx, gy, gl, gm = gather_alive(index, x, y, sl, mass)
    assert all(np.array_equal(a, b[index]) for a, b in zip((gx, gy, gl, gm), (x, y, sl, mass)))
    parent = np.array([2, 2, 9], np.int64)
    ghost_x, ghost_y = rng.uniform(0.0, 1e4, (2, parent.size))
    x_all, y_all, l_all, m_all, search = append_ghosts(gx, gy, gl, gm, parent, ghost_x, ghost_y, 1.1)
    assert np.array_equal(x_all, np.concatenate([gx, ghost_x])) and np.array_equal(y_all, np.concatenate([gy, ghost_y]))
    assert np.array_equal(l_all, np.concatenate([gl, gl[parent]]))
    assert np.array_equal(m_all, np.concatenate([gm, gm[parent]])) and np.array_equal(search, l_all * 1.1)
    density = rng.uniform(50.0, 900.0, n)          # hbar from 0.05 to 1 m: some floes ridge, some not
    density[4] = np.nan                            # NaN propagates as in numpy
    floe = rng.uniform(0.2, 0.8, n_state)
    floe[index[7]] = np.nan
    h_ref = np.maximum(floe[index], density / 900.0)
    a_ref = np.minimum(1.0, (density / 900.0) / h_ref)
    state_md, state_mt, state_a = (np.full(n_state, -1.0) for _ in range(3))
    h, hbar, a, density_all = derived_fields(index, density, parent, 900.0, floe, state_md, state_mt, state_a)
    for got, want in ((h, h_ref), (hbar, density / 900.0), (a, a_ref),
                      (density_all, np.concatenate([density, density[parent]])), (floe[index], h_ref),
                      (state_md[index], density), (state_mt[index], density / 900.0), (state_a[index], a_ref)):
        assert np.array_equal(got, want, equal_nan=True)
    assert np.isnan(h[4]) and np.isnan(h[7]) and np.any(a_ref == 1.0) and np.any(a_ref < 1.0)
    assert np.all(np.delete(state_md, index) == -1.0)   # particles not listed are left alone
