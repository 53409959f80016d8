"""The large-set workspace rebuild (``DynamicsModel._prepare`` with the parallel kernels):
the one-pass neighbour search and the fused pair pass (``sph.pair_gradients_fused``,
deferred from the end-of-step rebuild to its first use), written into buffers the
model keeps, give the lists, kernel gradients, mass-weighted
gradients and correction matrices of the separate kernels to the bit, and the buffers
kept from step to step never overwrite the workspace the model holds."""
import numpy as np
import pytest

from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.boundaries_raster import LandRaster
from solver.kernels import GAUSSIAN, WENDLAND
from solver.model import DynamicsModel
from solver.neighbours import build_neighbours
from solver.params import IceParams
from solver.rheology import make_rheology
from solver.sph import gradient_correction, mass_weighted_gradients, pair_gradients_fused, pair_kernel_gradients


def _coast():
    nx, ny, cell = 60, 40, 500.0
    xc = (np.arange(nx) + 0.5) * cell
    yc = (np.arange(ny) + 0.5) * cell
    gx, gy = np.meshgrid(xc, yc)
    signed = np.minimum(gx - 4_000.0, gy - 3_000.0)      # a cornered coast west and south of the patch
    return LandRaster(0.0, 0.0, cell, cell, (signed < 0).astype(np.uint8), np.abs(signed))


def _state():
    state = lattice_state(9, 9, 2000.0, 0.4, concentration=0.9, x0=5000.0, y0=4000.0)
    rng = np.random.default_rng(3)
    state.x += rng.uniform(-300.0, 300.0, state.n)
    state.y += rng.uniform(-300.0, 300.0, state.n)
    state.alive[5] = False
    return state


def _separate(work, kind, corrected):
    """The lists and pair arrays of ``work`` from the separate parallel kernels."""
    n = work.n_real
    offsets, neighbours = build_neighbours(work.x, work.y, work.smoothing_length, n, kind)
    dw_x, dw_y = pair_kernel_gradients(work.x, work.y, work.smoothing_length, n, offsets, neighbours, kind)
    corr = (gradient_correction(work.x, work.y, work.mass, work.mass_density, n, offsets, neighbours, dw_x, dw_y)
            if corrected else np.tile(np.array([1.0, 0.0, 0.0, 1.0]), (n, 1)))
    mdw_x, mdw_y = mass_weighted_gradients(work.mass, n, offsets, neighbours, dw_x, dw_y)
    return dict(offsets=offsets, neighbours=neighbours, dw_x=dw_x, dw_y=dw_y, mdw_x=mdw_x, mdw_y=mdw_y,
                correction=corr)


@pytest.mark.parametrize("kernel,corrected", [("gaussian", True), ("gaussian", False), ("wendland", True)])
def test_large_rebuild_matches_the_separate_kernels_and_keeps_the_held_workspace(kernel, corrected):
    model = DynamicsModel(IceParams(), make_rheology("viscous-plastic"), kernel=kernel,
                          gradient_correction=corrected, land=_coast(), parallel_threshold=1)
    state = _state()
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=12.0, v_air=-6.0)
    kind = GAUSSIAN if kernel == "gaussian" else WENDLAND
    for _ in range(3):
        model.step(state, forcing, 600.0)
        # the end-of-step rebuild leaves the pair pass to the next step's first call
        assert model._cache.get("deferred") is not None and model._cache["work"].dw_x.size == 0
        work = model._prepare(state)
        assert work is model._cache["work"] and "deferred" not in model._cache
        assert work.x.size > work.n_real                     # coast ghosts
        for name, expected in _separate(work, kind, corrected).items():
            got = getattr(work, name)
            assert got.dtype == expected.dtype and got.shape == expected.shape, name
            assert np.array_equal(got, expected), name
        held = {name: getattr(work, name).copy() for name in ("neighbours", "dw_x", "mdw_y", "correction")}
        model._prepare(state)                                # a cache hit: the same workspace
        assert model._cache["work"] is work
        previous = work
    # the next rebuild writes into the other set of buffers: the held workspace is intact
    state.x += 50.0
    model._prepare(state)
    assert model._cache["work"] is not previous
    for name, values in held.items():
        assert np.array_equal(getattr(previous, name), values), name


def test_fused_pair_pass_matches_the_three_kernels_to_the_bit():
    rng = np.random.default_rng(11)
    n_all, n = 2500, 2200
    x = rng.uniform(0.0, 50e3, n_all)
    y = rng.uniform(0.0, 40e3, n_all)
    l = rng.uniform(700.0, 1400.0, n_all)
    m = rng.uniform(1e5, 1e6, n_all)
    dens = rng.uniform(300.0, 900.0, n_all)
    for kind in (GAUSSIAN, WENDLAND):
        offsets, neighbours = build_neighbours(x, y, l, n, kind)
        dw_x, dw_y = pair_kernel_gradients(x, y, l, n, offsets, neighbours, kind)
        corr = gradient_correction(x, y, m, dens, n, offsets, neighbours, dw_x, dw_y)
        mdw_x, mdw_y = mass_weighted_gradients(m, n, offsets, neighbours, dw_x, dw_y)
        out = [np.full(neighbours.size, np.nan) for _ in range(4)] + [np.full((n, 4), np.nan)]
        pair_gradients_fused(x, y, l, m, dens, n, offsets, neighbours, kind, True, *out)
        for got, expected in zip(out, (dw_x, dw_y, mdw_x, mdw_y, corr)):
            assert np.array_equal(got, expected)
