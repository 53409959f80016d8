"""Serial kernels for small particle sets agree with the parallel ones to the bit (the density
summation to rounding), and the numba coast sampler with a numpy
transcription of the bilinear interpolation."""
import numpy as np
import numba
import pytest

from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.boundaries import OUTSIDE, Boundaries, CoastField
from solver.boundaries_raster import LandRaster
from solver.errors import StateError
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology
from solver.small_sets import PARALLEL, SERIAL


def _cloud(rng, n, spread=2.0e4):
    x = rng.uniform(0.0, spread, n)
    y = rng.uniform(0.0, spread, n)
    sl = rng.uniform(1500.0, 3500.0, n)
    sl[: max(1, n // 20)] *= 3.0      # a few large l: the two-grid neighbour search
    mass = rng.uniform(1e6, 3e6, n)
    return x, y, sl, mass


@pytest.mark.parametrize("kind", [0, 1])
def test_serial_kernels_bit_identical(kind):
    """Exact equality (no tolerance) for every kernel but the density summation, which agrees
    to its rounding bound and is reproducible call to call."""
    rng = np.random.default_rng(7 + kind)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        for n in (1, 5, 49, 130):
            x, y, sl, mass = _cloud(rng, n)
            n_query = max(1, n - 3)       # the last points act as ghosts (sources only)
            off_p, nb_p = PARALLEL.build_neighbours(x, y, sl, n_query, kind)
            off_s, nb_s = SERIAL.build_neighbours(x, y, sl, n_query, kind)
            assert np.array_equal(off_p, off_s) and np.array_equal(nb_p, nb_s)
            density = PARALLEL.mass_density_summation(x, y, mass, sl, n_query, off_p, nb_p, kind)
            serial = SERIAL.mass_density_summation(x, y, mass, sl, n_query, off_p, nb_p, kind)
            # the one kernel that is not bit-identical: the serial sum runs in list order, the
            # parallel one in LLVM's vectorised order; both are sums of n_k + 1 positive terms,
            # so each is within (n_k + 1) eps of the exact sum and they differ by at most twice that
            bound = 2.0 * (np.diff(off_p) + 1) * np.finfo(float).eps * density
            assert np.all(np.abs(serial - density) <= bound)
            assert np.array_equal(serial, SERIAL.mass_density_summation(x, y, mass, sl, n_query, off_p, nb_p,
                                                                        kind))
            full = np.concatenate([density, density[: n - n_query]])
            dw_p = PARALLEL.pair_kernel_gradients(x, y, sl, n_query, off_p, nb_p, kind)
            dw_s = SERIAL.pair_kernel_gradients(x, y, sl, n_query, off_p, nb_p, kind)
            assert all(np.array_equal(a, b) for a, b in zip(dw_p, dw_s))
            corr_p = PARALLEL.gradient_correction(x, y, mass, full, n_query, off_p, nb_p, *dw_p)
            corr_s = SERIAL.gradient_correction(x, y, mass, full, n_query, off_p, nb_p, *dw_p)
            assert np.array_equal(corr_p, corr_s)
            mdw_p = PARALLEL.mass_weighted_gradients(mass, n_query, off_p, nb_p, *dw_p)
            mdw_s = SERIAL.mass_weighted_gradients(mass, n_query, off_p, nb_p, *dw_p)
            assert all(np.array_equal(a, b) for a, b in zip(mdw_p, mdw_s))
            u_air, v_air = rng.normal(0.0, 10.0, (2, n))
            tilt_x, tilt_y = rng.normal(0.0, 1e-5, (2, n))
            h = rng.uniform(0.05, 2.0, n)
            b_p = PARALLEL.explicit_acceleration(u_air, v_air, tilt_x, tilt_y, h, 2.1e-3, n)
            b_s = SERIAL.explicit_acceleration(u_air, v_air, tilt_x, tilt_y, h, 2.1e-3, n)
            assert np.array_equal(b_p[0], b_s[0]) and np.array_equal(b_p[1], b_s[1])
    finally:
        numba.set_num_threads(threads)


def _bilinear_numpy(coast, field, x, y):
    """The interpolation written with numpy arrays (the form the sampler replaced)."""
    land = coast.land
    ny, nx = field.shape
    fx = (x - land.x0) / land.dx - 0.5
    fy = (y - land.y0) / land.dy - 0.5
    i0 = np.clip(np.floor(fx).astype(np.int64), 0, max(nx - 2, 0))
    j0 = np.clip(np.floor(fy).astype(np.int64), 0, max(ny - 2, 0))
    i1 = np.minimum(i0 + 1, nx - 1)
    j1 = np.minimum(j0 + 1, ny - 1)
    tx = np.clip(fx - i0, 0.0, 1.0)
    ty = np.clip(fy - j0, 0.0, 1.0)
    return ((1 - tx) * (1 - ty) * field[j0, i0] + tx * (1 - ty) * field[j0, i1]
            + (1 - tx) * ty * field[j1, i0] + tx * ty * field[j1, i1])


def test_coast_sample_matches_numpy_and_a_straight_coast():
    # land west of x = 10 km on a 1 km raster: s = x - 10 km in the interior, normal (-1, 0)
    nx, ny, cell = 40, 20, 1000.0
    centres = (np.arange(nx) + 0.5) * cell
    signed = np.tile(centres - 10_000.0, (ny, 1))
    land = LandRaster(0.0, 0.0, cell, cell, (signed < 0).astype(np.uint8), np.abs(signed))
    coast = CoastField(land)
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.uniform(-5e3, 45e3, 400), [np.nan]])
    y = np.concatenate([rng.uniform(-5e3, 25e3, 400), [1e3]])
    s, n_x, n_y = coast.sample(x, y)
    inside = coast.inside(x, y)
    assert np.array_equal(s[inside], _bilinear_numpy(coast, coast.signed, x[inside], y[inside]))
    assert np.all(s[~inside] == OUTSIDE) and np.all(n_x[~inside] == 0) and np.all(n_y[~inside] == 0)
    interior = inside & (x > 1500.0) & (x < 38_500.0)
    # linear field: bilinear interpolation is exact up to rounding of 1e4 m magnitudes (1e-9 m)
    assert np.allclose(s[interior], x[interior] - 10_000.0, rtol=0, atol=1e-9)
    assert np.allclose(n_x[interior], -1.0, rtol=0, atol=1e-12) and np.all(n_y[interior] == 0)


@pytest.mark.parametrize("name, value, message", [
    ("u", np.nan, "ParticleState.u has non-finite values"),
    ("smoothing_length", np.inf, "ParticleState.smoothing_length has non-finite values"),
    ("floe_thickness", 0.0, "ParticleState.floe_thickness must be > 0"),
    ("mass", -1.0, "ParticleState.mass must be > 0"),
])
def test_state_check_names_the_field_and_ignores_retired(name, value, message):

    state = lattice_state(4, 4, 2000.0, 0.35)
    model = DynamicsModel(IceParams(), make_rheology("free-drift"), neighbour_skin=0.0)
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=10.0)
    getattr(state, name)[5] = value
    state.alive[5] = False                      # a retired particle's values are not checked
    model.step(state, forcing, 60.0)
    state.alive[5] = True
    with pytest.raises(StateError, match=message):
        model.step(state, forcing, 60.0)
    # the same verdict through the numpy path (an array that is not float64)
    setattr(state, "lat", state.lat.astype(np.float32))
    with pytest.raises(StateError, match=message):
        model.step(state, forcing, 60.0)


def _limit_numpy(coast, x, y, u, v, margin, dt):
    s, nx, ny = coast.sample(x, y)
    normal = u * nx + v * ny
    cap = (s - margin) / dt
    hit = (normal > cap) & (np.hypot(nx, ny) > 0.5)
    excess = np.where(hit, normal - cap, 0.0)
    return u - excess * nx, v - excess * ny, hit


def _enforce_numpy(coast, x, y, margin):
    x, y = x.copy(), y.copy()
    for _ in range(4):
        s, nx, ny = coast.sample(x, y)
        bad = (s < 0.5 * margin) & (np.hypot(nx, ny) > 0.5)
        if not bad.any():
            break
        push = margin[bad] - s[bad]
        x[bad] -= push * nx[bad]
        y[bad] -= push * ny[bad]
    return x, y


def test_coast_limit_and_push_match_numpy_on_a_real_shaped_coast():
    """A bay with a corner (land west of 10 km and south of 5 km): the compiled velocity
    cap and push-off-land agree exactly with the array formulation, every particle ends
    in water at least half its margin from the coast, none is capped twice."""

    nx, ny, cell = 60, 40, 500.0
    xc = (np.arange(nx) + 0.5) * cell
    yc = (np.arange(ny) + 0.5) * cell
    gx, gy = np.meshgrid(xc, yc)
    signed = np.minimum(gx - 10_000.0, gy - 5_000.0)
    land = LandRaster(0.0, 0.0, cell, cell, (signed < 0).astype(np.uint8), np.abs(signed))
    bounds = Boundaries(land=land)
    coast = bounds.coast
    rng = np.random.default_rng(11)
    x = rng.uniform(6e3, 25e3, 500)
    y = rng.uniform(2e3, 18e3, 500)
    u, v = rng.normal(0.0, 0.5, (2, 500))
    sl = np.full(500, 2000.0)
    margin = bounds.margin_fraction * sl
    ue, ve, hit = _limit_numpy(coast, x, y, u, v, margin, 60.0)
    uk, vk = u.copy(), v.copy()
    count = bounds.limit_velocity(x.copy(), y.copy(), uk, vk, sl, 60.0)
    assert count == int(hit.sum()) > 0
    assert np.array_equal(uk, ue) and np.array_equal(vk, ve)
    xe, ye = _enforce_numpy(coast, x, y, margin)
    xk, yk = x.copy(), y.copy()
    bounds.enforce_positions(xk, yk, sl)
    assert np.array_equal(xk, xe) and np.array_equal(yk, ye)
    assert not np.array_equal(xk, x)               # some particles started on land
    s_after, _, _ = coast.sample(xk, yk)
    assert np.all(s_after >= 0.5 * margin)


def test_coast_ghosts_match_the_array_formulation():
    """The compiled coast-only ghost pass gives exactly the ghosts of the masked array
    formulation it replaced (parents in point order, x + 2 s n, I - 2 n n^T)."""

    nx, ny, cell = 60, 40, 500.0
    xc = (np.arange(nx) + 0.5) * cell
    yc = (np.arange(ny) + 0.5) * cell
    gx, gy = np.meshgrid(xc, yc)
    signed = np.minimum(gx - 10_000.0, gy - 5_000.0)      # a cornered coast
    land = LandRaster(0.0, 0.0, cell, cell, (signed < 0).astype(np.uint8), np.abs(signed))
    bounds = Boundaries(land=land)
    rng = np.random.default_rng(21)
    x = rng.uniform(9e3, 25e3, 300)
    y = rng.uniform(4e3, 18e3, 300)
    radius = rng.uniform(3e3, 9e3, 300)
    parent, ghost_x, ghost_y, reflection = bounds.ghosts(x, y, radius)
    s, n_x, n_y = bounds.coast.sample(x, y)
    near = np.flatnonzero((s < radius) & (np.hypot(n_x, n_y) > 0.5))
    assert 0 < near.size < x.size
    assert parent.dtype == np.int64 and np.array_equal(parent, near)
    assert np.array_equal(ghost_x, (x + 2 * s * n_x)[near]) and np.array_equal(ghost_y, (y + 2 * s * n_y)[near])
    expected = np.column_stack([1 - 2 * n_x * n_x, -2 * n_x * n_y, 1 - 2 * n_y * n_y])[near]
    assert np.array_equal(reflection, expected)
    none = bounds.ghosts(x + 1e6, y + 1e6, radius)          # off the raster: no ghosts
    assert [a.shape for a in none] == [(0,), (0,), (0,), (0, 3)]
    walls = (8e3, 3e3, 28e3, 19e3)                           # walls and coast: the walls' ghosts, then the coast's
    both = Boundaries(land=land, walls=walls).ghosts(x, y, radius)
    walls_only = Boundaries(walls=walls).ghosts(x, y, radius)
    assert walls_only[0].size > 0
    for got, first, second in zip(both, walls_only, (parent, ghost_x, ghost_y, reflection)):
        assert got.dtype == second.dtype and np.array_equal(got, np.concatenate([first, second]))


def test_serial_and_parallel_paths_of_a_step_agree_to_rounding():
    """mEVP against a wall with gradient correction, 49 particles, 30 steps of 300 s, once on
    the serial kernels (the default below parallel_threshold) and once on the parallel ones
    (parallel_threshold=0). Only the density summation's order differs (2 (n + 1) eps per
    sum), so the iterations are the same and the states agree to rounding."""

    runs = []
    for threshold in (4000, 0):
        state = lattice_state(7, 7, 2000.0, 0.4, concentration=0.9, x0=1000.0, y0=1000.0)
        model = DynamicsModel(IceParams(), make_rheology("viscous-plastic"), gradient_correction=True,
                              walls=(0.0, 0.0, 20000.0, 40000.0), parallel_threshold=threshold)
        model.initialise(state)
        rng = np.random.default_rng(1)
        forcing = uniform_forcing(state.n, u_air=rng.normal(-8.0, 2.0, state.n), v_air=rng.normal(3.0, 2.0, state.n))
        iterations = [model.step(state, forcing, 300.0).iterations for _ in range(30)]
        runs.append((state, iterations, model.boundaries.ghosts(state.x, state.y, 3.0 * state.smoothing_length)[0]))
    (serial, it_serial, ghosts), (parallel, it_parallel, _) = runs
    assert it_serial == it_parallel and ghosts.size > 0          # the wall's ghosts take part
    # measured differences are 3e-16 relative (x, y, l, M) and 1e-15 m/s (u, v); the bounds
    # leave three orders of magnitude for rounding to grow through the nonlinear iterations,
    # and stay far below the mEVP tolerance (1e-6 m/s)
    for name in ("x", "y", "smoothing_length", "mass_density", "floe_thickness"):
        assert np.allclose(getattr(serial, name), getattr(parallel, name), rtol=1e-12, atol=0.0), name
    for name in ("u", "v"):
        assert np.allclose(getattr(serial, name), getattr(parallel, name), rtol=0.0, atol=1e-12), name
