"""The fused small-set workspace rebuild (``small_sets.rebuild_small``) gives the workspace,
the cache and the state of the general ``DynamicsModel._prepare`` path to the bit, and a
run on it steps to the bit of a run on the general path."""
import dataclasses

import numba
import numpy as np
import pytest

from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.boundaries_raster import LandRaster
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology
from solver.small_sets import load_velocity_stress


def _coast():
    nx, ny, cell = 60, 40, 500.0
    xc = (np.arange(nx) + 0.5) * cell
    yc = (np.arange(ny) + 0.5) * cell
    gx, gy = np.meshgrid(xc, yc)
    signed = np.minimum(gx - 4_000.0, gy - 3_000.0)      # a cornered coast west and south of the patch
    return LandRaster(0.0, 0.0, cell, cell, (signed < 0).astype(np.uint8), np.abs(signed))


def _model(rheology, coast, corrected, fused=True):
    model = DynamicsModel(IceParams(), make_rheology(rheology), gradient_correction=corrected,
                          land=_coast() if coast else None)
    if not fused:
        model._rebuild_small = lambda state, raster=None: None       # the general path only
    return model


def _state():
    state = lattice_state(7, 7, 2000.0, 0.4, concentration=0.9, x0=5000.0, y0=4000.0)
    rng = np.random.default_rng(3)
    state.x += rng.uniform(-300.0, 300.0, state.n)    # an irregular patch: unequal densities
    state.y += rng.uniform(-300.0, 300.0, state.n)
    state.alive[5] = False                             # a retired particle is left out
    return state


def _same(a, b, where):
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True), where
    else:
        assert a == b, where


def _assert_same_workspace(fused, general):
    for field in dataclasses.fields(fused._cache["work"]):
        _same(getattr(fused._cache["work"], field.name), getattr(general._cache["work"], field.name), field.name)
    assert fused._cache.keys() == general._cache.keys()
    for key in fused._cache:
        if key != "work":
            _same(fused._cache[key], general._cache[key], key)


@pytest.mark.parametrize("rheology,coast,corrected", [("viscous-plastic", True, True),
                                                     ("viscous-plastic", True, False),
                                                     ("viscous-plastic", False, True),
                                                     ("free-drift", True, False)])
def test_fused_rebuild_is_the_general_path_to_the_bit(rheology, coast, corrected):
    fused, general = _model(rheology, coast, corrected), _model(rheology, coast, corrected, fused=False)
    states = [_state(), _state()]
    calls = []
    original = fused._rebuild_small
    fused._rebuild_small = lambda state, raster=None: calls.append(1) or original(state, raster)
    for model, state in zip((fused, general), states):
        model.initialise(state)
        model._cache = None
        model._prepare(state)
    assert calls, "the fused rebuild did not run"
    if coast:
        assert fused._cache["work"].ghost_parent.size > 0           # the coast's ghosts take part
    _assert_same_workspace(fused, general)
    for name in ("mass_density", "mean_thickness", "concentration", "floe_thickness", "smoothing_length",
                 "reference_mass_density"):
        _same(getattr(states[0], name), getattr(states[1], name), name)
    # and a run on the fused path steps to the bit of one on the general path
    rng = np.random.default_rng(11)
    u_air, v_air = rng.normal(-6.0, 2.0, states[0].n), rng.normal(-4.0, 2.0, states[0].n)
    for _ in range(8):
        diags = [model.step(state, uniform_forcing(state.n, u_air=u_air, v_air=v_air), 600.0)
                 for model, state in zip((fused, general), states)]
        assert diags[0].iterations == diags[1].iterations
    for name, array in states[0].arrays().items():
        _same(array, getattr(states[1], name), name)
    _assert_same_workspace(fused, general)


def test_fused_rebuild_is_not_used_where_it_does_not_apply():
    """Walls, large sets (the parallel kernels) and the free-drift Verlet skin keep the
    general path."""
    state = _state()
    walls = DynamicsModel(IceParams(), make_rheology("viscous-plastic"), walls=(0.0, 0.0, 3e4, 3e4))
    large = DynamicsModel(IceParams(), make_rheology("viscous-plastic"), parallel_threshold=10)
    skin = DynamicsModel(IceParams(), make_rheology("free-drift"))
    assert skin.neighbour_skin > 0
    for model in (walls, large, skin):
        assert model._rebuild_small(state) is None
    assert _model("viscous-plastic", True, True)._rebuild_small(state) is not None


@pytest.mark.parametrize("rheology", ["viscous-plastic", "free-drift"])
def test_fused_substep_is_the_general_path_to_the_bit(rheology):
    """A run on the fused small-set substep (``_substep_small``) against one on the general
    path (every fused pass off), with the coast limiting velocities, pushing particles off
    land and an open boundary retiring particles: the same state to the bit."""
    runs = []
    for fused in (True, False):
        model = DynamicsModel(IceParams(), make_rheology(rheology), gradient_correction=True, land=_coast(),
                              open_boundary=(0.0, 0.0, 30_000.0, 17_000.0))
        calls = []
        if fused:
            original = model._substep_small
            model._substep_small = lambda *a: calls.append(1) or original(*a)
        else:
            model._small_raster = lambda state: None
        state = _state()
        model.initialise(state)
        rng = np.random.default_rng(5)
        # onshore (south-west) wind: particles reach the coast; a drift north-east leaves
        # through the open boundary's north edge
        limited = retired = 0
        for step in range(30):
            sign = -1.0 if step < 15 else 1.0
            forcing = uniform_forcing(state.n, u_air=sign * rng.normal(25.0, 2.0, state.n),
                                      v_air=sign * rng.normal(25.0, 2.0, state.n))
            diag = model.step(state, forcing, 900.0)
            limited += diag.limited_count
            retired += diag.retired_count
        runs.append((state, limited, retired, bool(calls)))
    (a, limited_a, retired_a, used), (b, limited_b, retired_b, unused) = runs
    assert used and not unused
    assert limited_a == limited_b and retired_a == retired_b
    assert limited_a > 0 and retired_a > 0, (limited_a, retired_a)     # both boundaries act
    for name, array in a.arrays().items():
        _same(array, getattr(b, name), name)


@pytest.mark.parametrize("options", [
    {"stopping": "error", "alpha_scale": 0.2},                                  # the scene defaults
    {"stopping": "error", "alpha_scale": 0.2, "error_tolerance": 1e-9, "max_iterations": 120},   # redone at c~ 0.5
    {"active_set_bound": 2e-2},                                                 # a larger active-set bound
    {"method": "evp", "evp_subcycles": 60},
])
def test_one_call_solve_is_the_python_sequence_to_the_bit(options, monkeypatch):
    """``ViscousPlastic.solve`` on one thread (``solve_serial``, one compiled call) against
    its Python sequence with the same serial kernels (reached by reporting two threads to
    the module): the same velocities, stresses, iterations, statistics and warnings."""
    import types

    import solver.rheology.viscous_plastic as vp

    results = []
    for fused in (True, False):
        if not fused:
            monkeypatch.setattr(vp, "numba", types.SimpleNamespace(get_num_threads=lambda: 2))
            monkeypatch.setattr(vp, "pseudo_iterations", vp.pseudo_iterations_serial)
            monkeypatch.setattr(vp, "stress_speed_bounds", vp.stress_speed_bounds_serial)
        model = DynamicsModel(IceParams(), make_rheology("viscous-plastic", **options), gradient_correction=True,
                              land=_coast())
        state = _state()
        state.floe_thickness[:7] = 0.02                  # a thin row
        state.x[48], state.y[48] = 27e3, 17e3            # a lone floe: no neighbours, left at free drift
        model.initialise(state)
        rng = np.random.default_rng(9)
        log = []
        for _ in range(6):
            forcing = uniform_forcing(state.n, u_air=rng.normal(-10.0, 3.0, state.n),
                                      v_air=rng.normal(-6.0, 3.0, state.n))
            work = model._prepare(state)
            stats: dict = {}
            history = np.zeros(2000)
            model._load_forcing(work, state, forcing, model._cache["index"], 1800.0)
            idx = model._cache["index"]
            load_velocity_stress(idx, state.u, state.v, state.s11, state.s22, state.s12, work.ghost_parent,
                                 work.ghost_reflection, work.u, work.v, work.u_old, work.v_old, work.s11, work.s22,
                                 work.s12)
            threads = numba.get_num_threads()
            numba.set_num_threads(1)          # as in a small-set step: the one-thread path
            try:
                done, residual, warnings = model.rheology.solve(work, 1800.0, model.params, history, stats)
            finally:
                numba.set_num_threads(threads)
            log.append((done, residual, warnings, stats, history.copy(), work.u.copy(), work.v.copy(),
                        work.s11.copy(), work.s22.copy(), work.s12.copy()))
            model.step(state, forcing, 1800.0)
        results.append(log)
        monkeypatch.undo()
    for a, b in zip(*results):
        assert a[0] == b[0] and a[2] == b[2]
        _same(np.float64(a[1]), np.float64(b[1]), "residual")
        assert a[3].keys() == b[3].keys()
        for key in a[3]:
            _same(np.asarray(a[3][key]), np.asarray(b[3][key]), key)
        for got, expected in zip(a[4:], b[4:]):
            _same(got, expected, "arrays")
    first = results[0]
    if options.get("error_tolerance") == 1e-9:
        assert any(stats["fallback_iterations"] > 0 for _, _, _, stats, *_ in first)
    if options.get("method") != "evp":
        assert all(stats["inactive"] > 0 for _, _, _, stats, *_ in first)
