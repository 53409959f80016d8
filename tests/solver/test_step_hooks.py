"""The per-step glue of ``DynamicsModel.step``: the forcing read from one (6, n) block, the
state's shapes checked once per set of arrays, and numba's thread count, each giving the
same results and the same errors as before."""
import numba
import numpy as np
import pytest

from forecast.verify.dynamics_common import uniform_forcing
from solver.errors import StateError
from solver.forcing import DynamicsForcing
from solver.model import FORCING_FIELDS, DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

from .test_fused_rebuild import _coast, _same, _state


def _forcings(n, steps, seed=11):
    rng = np.random.default_rng(seed)
    blocks = []
    for step in range(steps):
        sign = -1.0 if step < steps // 2 else 1.0
        forcing = uniform_forcing(n, u_air=sign * rng.normal(25.0, 2.0, n), v_air=sign * rng.normal(25.0, 2.0, n))
        block = np.empty((6, n))
        for row, name in zip(block, FORCING_FIELDS):
            row[:] = getattr(forcing, name)
        blocks.append(block)
    return blocks


@pytest.mark.parametrize("rheology,parallel_threshold", [("viscous-plastic", 4000), ("free-drift", 4000),
                                                          ("viscous-plastic", 1)])
def test_a_forcing_block_steps_to_the_bit_of_its_arrays(rheology, parallel_threshold):
    """A run given each step's forcing as the rows of a (6, n) block (the forecast's way)
    against one given copies of the six arrays: the same state and diagnostics to the bit,
    on the small-set path and (parallel_threshold 1) the general one."""
    runs = []
    for with_block in (True, False):
        model = DynamicsModel(IceParams(), make_rheology(rheology), gradient_correction=True, land=_coast(),
                              open_boundary=(0.0, 0.0, 30_000.0, 17_000.0), parallel_threshold=parallel_threshold)
        state = _state()
        model.initialise(state)
        diags = []
        for block in _forcings(state.n, 20):
            if with_block:
                diag = model.step(state, DynamicsForcing(*block), 900.0, block=block)
            else:
                diag = model.step(state, DynamicsForcing(*(row.copy() for row in block)), 900.0)
            diags.append((diag.iterations, diag.residual, diag.limited_count, diag.retired_count, diag.cfl,
                          diag.kinetic_energy, tuple(diag.warnings)))
        runs.append((state, diags))
    (a, diags_a), (b, diags_b) = runs
    assert diags_a == diags_b
    for name, array in a.arrays().items():
        _same(array, getattr(b, name), name)


def test_a_bad_block_is_ignored_and_bad_forcing_still_named():
    model = DynamicsModel(IceParams(), make_rheology("viscous-plastic"), land=_coast())
    state = _state()
    model.initialise(state)
    block = _forcings(state.n, 1)[0]
    forcing = DynamicsForcing(*block)
    # a block of another shape or type is not read: the forcing's arrays are
    model.step(state.copy(), forcing, 900.0, block=block[:, :-1])
    model.step(state.copy(), forcing, 900.0, block=block.astype(np.float32))
    model.step(state.copy(), forcing, 900.0, block=np.asfortranarray(block))
    bad = block.copy()
    bad[3, 7] = np.nan
    with pytest.raises(StateError, match="DynamicsForcing.v_water has non-finite values"):
        model.step(state.copy(), DynamicsForcing(*bad), 900.0, block=bad)
    short = DynamicsForcing(*block)
    short.u_water = short.u_water[:-1]
    with pytest.raises(StateError, match=r"DynamicsForcing.u_water must have shape"):
        model.step(state.copy(), short, 900.0)


def test_state_checks_after_arrays_are_replaced_or_values_change():
    """The shapes are checked again when the state's arrays are replaced, the values every
    step, with the messages of the full check."""
    model = DynamicsModel(IceParams(), make_rheology("viscous-plastic"), land=_coast())
    state = _state()
    model.initialise(state)
    forcing = DynamicsForcing(*_forcings(state.n, 1)[0])
    model.step(state, forcing, 900.0)
    keep = state.mass
    state.mass = np.concatenate([keep, keep[:1]])
    with pytest.raises(StateError, match=r"ParticleState.mass has shape \(50,\), expected \(49,\)"):
        model.step(state, forcing, 900.0)
    state.mass = keep
    model.step(state, forcing, 900.0)
    state.floe_thickness[3] = -1.0
    with pytest.raises(StateError, match="ParticleState.floe_thickness must be > 0 at alive particles"):
        model.step(state, forcing, 900.0)
    state.floe_thickness[3] = 0.4
    state.u[2] = np.inf
    with pytest.raises(StateError, match="ParticleState.u has non-finite values at alive particles"):
        model.step(state, forcing, 900.0)
    state.u[2] = 0.0
    state.lat = state.lat.astype(np.float32)          # a replaced array of another type: numpy checks
    state.lat[0] = np.nan
    with pytest.raises(StateError, match="ParticleState.lat has non-finite values at alive particles"):
        model.step(state, forcing, 900.0)


def test_the_thread_count_is_one_inside_a_small_step_and_restored():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("one numba thread")
    seen = []
    model = DynamicsModel(IceParams(), make_rheology("viscous-plastic"), land=_coast())
    original = model._step
    model._step = lambda *a: seen.append(numba.get_num_threads()) or original(*a)
    state = _state()
    model.initialise(state)
    forcing = DynamicsForcing(*_forcings(state.n, 1)[0])
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(2)
        model.step(state, forcing, 900.0)
        assert numba.get_num_threads() == 2
        model.parallel_threshold = 1                   # a large set: the caller's count
        model.step(state, forcing, 900.0)
        assert numba.get_num_threads() == 2
    finally:
        numba.set_num_threads(before)
    assert seen == [1, 2]
