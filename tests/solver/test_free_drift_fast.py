"""The fused free-drift step (solver/free_drift_fast.py) against the general step,
its refusals and errors, and bit-identical continuation from a checkpoint."""
import math

import numpy as np
import pytest

import solver.model as model_module
from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.errors import StateError, UnstableError
from solver.forcing import DynamicsForcing
from solver.free_drift_fast import fused_free_drift_step
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

# The fused pass compiles the semi-implicit update with the fast-math flags of
# solver.momentum.free_drift_update (contraction to FMA among them), but around a different
# neighbourhood of operations (forcing and position update in the same loop), so
# single operations may round differently: a few ulp per step, growing linearly over
# the 30 steps here. Relative 1e-12 is 1e4 ulp; a wrong term (a missing tilt or
# a lagged current, ~1e-3 relative) is far above it.
RTOL = 1e-12
COMPARED = ("x", "y", "u", "v", "smoothing_length", "mass_density", "floe_thickness", "concentration",
            "mean_thickness")


def _case(n_side=14, tilt="from-currents", seed=4):
    rng = np.random.default_rng(seed)
    state = lattice_state(n_side, n_side, 2000.0, 0.3, concentration=0.8, lat=55.0)
    state.lat += rng.uniform(-1, 1, state.n)
    forcing = uniform_forcing(state.n, u_air=rng.normal(6, 3, state.n), v_air=rng.normal(-3, 3, state.n),
                              u_water=0.1, v_water=-0.05)
    forcing.dudt_water = rng.normal(0, 2e-5, state.n)
    forcing.dvdt_water = rng.normal(0, 2e-5, state.n)
    if tilt == "ssh":
        forcing.ssh_grad_x = rng.normal(0, 1e-6, state.n)
        forcing.ssh_grad_y = rng.normal(0, 1e-6, state.n)
    return state, forcing


def _run(state, forcing, steps, fused, monkeypatch, **kwargs):
    monkeypatch.setattr(model_module, "fused_free_drift_step", fused_free_drift_step if fused
                        else (lambda *args: None))
    tilt = kwargs.pop("tilt", "from-currents")
    model = DynamicsModel(IceParams(tilt=tilt), make_rheology("free-drift"), **kwargs)
    model.initialise(state)
    diags = [model.step(state, forcing, 60.0) for _ in range(steps)]
    return model, diags


def _close(a, b, name):
    scale = np.maximum(np.abs(a), np.abs(b))
    assert np.all(np.abs(a - b) <= RTOL * np.maximum(scale, np.max(scale) * 1e-3)), name


@pytest.mark.parametrize("tilt, interval, threshold", [("from-currents", 1, 4000), ("ssh", 5, 0),
                                                       ("none", 5, 4000)])
def test_fused_step_matches_general_step(monkeypatch, tilt, interval, threshold):
    """Serial (below the threshold) and parallel passes, every-step and lagged density,
    the three tilt options; the run crosses neighbour rebuilds (skin 0.3 l, 30 steps of
    about 30 m against a 300 m trigger) and a ridging spot (one particle squeezed)."""
    results = []
    for fused in (False, True):
        state, forcing = _case(tilt=tilt)
        state.x[20] = state.x[21] - 300.0        # three in 600 m: hbar ~ 1.4 x 0.24 m > h = 0.3 m,
        state.x[22] = state.x[21] + 300.0        # so the ridging rule h = max(h, hbar) acts
        model, diags = _run(state, forcing, 30, fused, monkeypatch, tilt=tilt, derived_interval=interval,
                            parallel_threshold=threshold)
        model.refresh_derived(state)
        results.append((state, diags))
    (general, dg), (fused, df) = results
    for name in COMPARED:
        _close(getattr(general, name), getattr(fused, name), name)
    assert np.all(fused.floe_thickness >= general.floe_thickness.min())
    assert fused.floe_thickness[21] > 0.31   # the squeezed particles ridged in both runs
    for a, b in zip(dg, df):
        assert (a.iterations, a.substeps, a.retired_count) == (b.iterations, b.substeps, b.retired_count)
        # sums over the particles in another order (the pass's prange reduction against
        # numpy's pairwise sums) on states equal to RTOL: 1e-10 allows both
        for field in ("kinetic_energy", "total_mass", "momentum_x", "momentum_y", "cfl"):
            assert getattr(a, field) == pytest.approx(getattr(b, field), rel=1e-10, abs=1e-300), field
        # the residual is the last Newton change of the drag speed, at rounding level
        # (1e-9 m/s would be a Newton iteration stopped early): equal only to that level
        assert a.residual == pytest.approx(b.residual, abs=1e-12)
        assert a.residual < 1e-9


def test_fused_step_runs_and_rebuilds(monkeypatch):
    """The fused path does the steps (not the general one), and rebuilds lists when the
    skin is used up at a refresh."""
    calls = {"fused": 0}

    def counting(*args):
        out = fused_free_drift_step(*args)
        calls["fused"] += out is not None
        return out

    monkeypatch.setattr(model_module, "fused_free_drift_step", counting)
    state, forcing = _case()
    model = DynamicsModel(IceParams(), make_rheology("free-drift"), derived_interval=3)
    model.initialise(state)
    model.step(state, forcing, 60.0)                # builds the lists (general step)
    built = model._cache["x_built"]
    for _ in range(40):
        model.step(state, forcing, 60.0)
    assert calls["fused"] == 40
    assert model._cache["x_built"] is not built     # ~1.2 km moved: rebuilt at least once


def test_skin_displacement_bounds():
    """The Verlet test's displacement (solver.neighbours.skin_displacement): a common
    drift uses none of the skin, opposite moves use their full length."""
    from solver.neighbours import skin_displacement

    # every particle 700 m east and 300 m north: the box is a point
    assert skin_displacement(math.hypot(700.0, 300.0), 700.0, 700.0, 300.0, 300.0) == 0.0
    # two particles 100 m apart, moving 50 m away from each other: 50 m each way from the mean
    assert skin_displacement(50.0, -50.0, 50.0, 0.0, 0.0) == pytest.approx(50.0, rel=1e-15)
    # one particle still, one 80 m east: either bound gives 40-80 m, the box 40 m
    assert skin_displacement(80.0, 0.0, 80.0, 0.0, 0.0) == pytest.approx(40.0, rel=1e-15)


@pytest.mark.parametrize("fused", [False, True])
def test_common_drift_keeps_the_lists(monkeypatch, fused):
    """Ice that drifts as one body (uniform wind, current and thickness: every particle
    has the same velocity) keeps its lists however far it goes (here about 1 km against a
    rebuild trigger of at most 0.15 l = 300 m, which the test of every particle's own
    displacement fired), in the fused and in the general step, and the lists stay
    complete: the density of the last refresh is the one summed on lists built afresh at
    the final positions with the same smoothing lengths (to rounding: the same pairs in
    another order; a pair missing from the kept lists would change it by ~1e-3)."""
    from solver.neighbours import build_neighbours
    from solver.sph import mass_density_summation

    state, forcing = _case()
    state.lat[:] = 55.0
    forcing = uniform_forcing(state.n, u_air=8.0, v_air=-4.0, u_water=0.3, v_water=-0.1)
    model, _ = _run(state, forcing, 1, fused, monkeypatch, derived_interval=3)
    built = model._cache["x_built"]
    start = state.x.copy()
    for _ in range(41):                              # the last step is a refresh (41 + 1 = 14 x 3)
        model.step(state, forcing, 60.0)
    assert np.min(np.abs(state.x - start)) > 900.0
    assert model._cache["x_built"] is built          # never rebuilt
    work = model._cache["work"]
    idx = model._cache["index"]
    n = work.n_real
    assert np.array_equal(work.x[:n], state.x[idx])
    offsets, neighbours = build_neighbours(work.x, work.y, work.smoothing_length, n, model.kind)
    fresh = mass_density_summation(work.x, work.y, work.mass, work.smoothing_length, n, offsets, neighbours,
                                   model.kind)
    _close(work.mass_density[:n], fresh, "mass_density")


def test_open_boundary_retires_in_fused_step(monkeypatch):
    state, forcing = _case(n_side=8)
    forcing.u_water[:] = 1.0
    box = (-1e4, -1e4, 20000.0, 1e5)    # the 8 x 8 lattice spans 0-14 km: 100 s per km at 1 m/s
    mass0 = state.mass.sum()
    model, first = _run(state, forcing, 1, True, monkeypatch, open_boundary=box)
    retired, retired_mass = first[0].retired_count, first[0].retired_mass
    for _ in range(150):
        d = model.step(state, forcing, 60.0)
        retired += d.retired_count
        retired_mass += d.retired_mass
    assert retired == np.count_nonzero(~state.alive) > 0
    assert abs(d.total_mass + retired_mass - mass0) <= 1e-12 * mass0   # mass accounting to rounding
    assert np.all(state.x[state.alive] <= box[2])


def test_fused_step_refuses_bad_input_with_the_general_errors(monkeypatch):
    state, forcing = _case(n_side=6)
    model, _ = _run(state, forcing, 2, True, monkeypatch)
    before = state.copy()
    bad = DynamicsForcing(**{k: np.array(v, copy=True) if v is not None else None
                             for k, v in vars(forcing).items()})
    bad.dvdt_water[3] = np.inf
    with pytest.raises(StateError, match="dvdt_water"):
        model.step(state, bad, 60.0)
    state.u[5] = np.nan
    with pytest.raises(StateError, match="ParticleState.u"):
        model.step(state, forcing, 60.0)
    state.u[5] = before.u[5]
    for name in ("x", "y", "u", "v", "mass_density"):   # nothing was written by the refused steps
        assert np.array_equal(getattr(state, name), getattr(before, name)), name
    blow = DynamicsForcing(**{k: np.array(v, copy=True) if v is not None else None
                              for k, v in vars(forcing).items()})
    blow.u_air[0] = 1e160     # |U_a| U_a overflows: the velocity becomes infinite
    with pytest.raises(UnstableError, match="non-finite ice velocity"):
        model.step(state, blow, 60.0)


def test_fused_step_hands_substeps_to_the_general_step(monkeypatch):
    state, forcing = _case(n_side=6)
    model, _ = _run(state, forcing, 2, True, monkeypatch)
    state.u[:] = 40.0     # 2400 m per step against l ~ 2000 m and max_cfl 0.5
    d = model.step(state, forcing, 60.0)
    assert d.substeps > 1 and any("substeps" in w for w in d.warnings)


@pytest.mark.parametrize("interval, change_step", [(1, 8), (7, 8), (7, 3)])
def test_checkpoint_continues_bit_identically(monkeypatch, interval, change_step):
    """Stop after 9 steps, restore into a fresh model, go on: the same to the bit as the
    uninterrupted run. The mass changes outside the model (as in a thermodynamic step)
    after step ``change_step``: just before the checkpoint (the restored model must see
    the change and refresh) or earlier (the checkpoint falls between refreshes)."""
    state, forcing = _case()
    model, _ = _run(state, forcing, 0, True, monkeypatch, derived_interval=interval)
    for step in range(9):
        model.step(state, forcing, 60.0)
        if step == change_step:
            state.mass[::5] *= 0.999
    saved_state = state.copy()
    saved = model.checkpoint_arrays()
    for step in range(9, 30):
        model.step(state, forcing, 60.0)
    counter = saved["steps_since_refresh"][0]
    assert counter == 0 if interval == 1 else 0 < counter < interval   # stopped between refreshes
    restored = saved_state.copy()
    again = DynamicsModel(IceParams(), make_rheology("free-drift"), derived_interval=interval)
    again.restore_arrays(restored, {k: v.copy() for k, v in saved.items()})
    for step in range(9, 30):
        again.step(restored, forcing, 60.0)
    for name, value in state.arrays().items():
        assert np.array_equal(value, getattr(restored, name), equal_nan=True), name
    if change_step < 8:
        # without the arrays a fresh model rebuilds and refreshes at once, off the schedule
        plain = saved_state.copy()
        fresh = DynamicsModel(IceParams(), make_rheology("free-drift"), derived_interval=interval)
        fresh.restore_arrays(plain, {})
        for step in range(9, 30):
            fresh.step(plain, forcing, 60.0)
        assert not np.array_equal(plain.mass_density, state.mass_density)


def test_checkpoint_arrays_checked():
    state, forcing = _case(n_side=5)
    model = DynamicsModel(IceParams(), make_rheology("free-drift"), derived_interval=4)
    model.initialise(state)
    model.step(state, forcing, 60.0)
    saved = model.checkpoint_arrays()
    with pytest.raises(StateError, match="lacks mass_density"):
        model.restore_arrays(state, {k: v for k, v in saved.items() if k != "mass_density"})
    saved["x_built"] = saved["x_built"][:-1]
    with pytest.raises(StateError, match="x_built"):
        model.restore_arrays(state, saved)
    mevp = DynamicsModel(IceParams(), make_rheology("viscous-plastic"))
    mevp.initialise(state)
    mevp.step(state, forcing, 60.0)
    assert mevp.checkpoint_arrays() == {}    # rebuilt from the state at every step
