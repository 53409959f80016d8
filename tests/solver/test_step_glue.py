"""The compiled per-step glue of small sets gives the bits of the numpy it replaced:
numpy's pairwise summation order, the step totals and the workspace cache check."""
import numpy as np
import pytest

from solver.diagnostics import StepDiagnostics, alive_totals, fill_totals, pairwise_sum
from solver.small_sets import cache_matches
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
