"""Model construction, bad input and the boundary behaviours of DynamicsModel."""
import numpy as np
import pytest

from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.boundaries_raster import LandRaster
from solver.errors import StateError, UnstableError
from solver.forcing import DynamicsForcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import RHEOLOGIES, FreeDrift, ViscousPlastic, make_rheology


def test_registry_and_bad_names():
    assert RHEOLOGIES["free-drift"] is FreeDrift
    assert RHEOLOGIES["viscous-plastic"] is ViscousPlastic
    with pytest.raises(ValueError, match="'elastic'"):
        make_rheology("elastic")
    with pytest.raises(ValueError, match="'iterations'"):
        make_rheology("viscous-plastic", iterations=3)
    with pytest.raises(ValueError, match="method"):
        make_rheology("viscous-plastic", method="implicit")
    with pytest.raises(ValueError, match="replacement_pressure"):
        IceParams(replacement_pressure="none")
    with pytest.raises(ValueError, match="kernel"):
        DynamicsModel(IceParams(), make_rheology("free-drift"), kernel="cubic")


def test_explicit_vp_refused_at_seed_time_step():
    """Explicit VP at dt = 60 s and 2 km spacing is far above its ~1e-3 s limit."""
    state = lattice_state(8, 8, 2000.0, 0.35)
    model = DynamicsModel(IceParams(), make_rheology("viscous-plastic", method="explicit"))
    model.initialise(state)
    with pytest.raises(UnstableError, match="explicit viscous-plastic step is unstable at dt = 60"):
        model.step(state, uniform_forcing(state.n, u_air=10.0), 60.0)


def test_bad_forcing_named():
    state = lattice_state(3, 3, 2000.0, 0.35)
    model = DynamicsModel(IceParams(), make_rheology("free-drift"))
    model.initialise(state)
    forcing = DynamicsForcing.still(state.n)
    forcing.u_air = np.zeros(4)
    with pytest.raises(StateError, match="u_air"):
        model.step(state, forcing, 60.0)
    forcing = DynamicsForcing.still(state.n)
    forcing.v_water[2] = np.nan
    with pytest.raises(StateError, match="v_water"):
        model.step(state, forcing, 60.0)
    with pytest.raises(ValueError, match="dt"):
        model.step(state, DynamicsForcing.still(state.n), -1.0)
    ssh = DynamicsModel(IceParams(tilt="ssh"), make_rheology("free-drift"))
    ssh.initialise(state)
    with pytest.raises(StateError, match="ssh_grad_x"):
        ssh.step(state, DynamicsForcing.still(state.n), 60.0)


def test_open_boundary_retires_and_counts_mass():
    state = lattice_state(6, 2, 2000.0, 0.35, concentration=0.5)
    model = DynamicsModel(IceParams(), make_rheology("free-drift"), open_boundary=(-1e4, -1e4, 12500.0, 1e4))
    model.initialise(state)
    state.u[:] = 1.0  # 60 m per step
    mass0 = state.mass.sum()
    retired = 0
    retired_mass = 0.0
    forcing = uniform_forcing(state.n, u_water=1.0)
    for _ in range(40):
        d = model.step(state, forcing, 60.0)
        retired += d.retired_count
        retired_mass += d.retired_mass
    assert retired == np.count_nonzero(~state.alive) > 0
    # mass accounting: alive + retired = initial, to rounding
    assert abs(d.total_mass + retired_mass - mass0) <= 1e-12 * mass0
    assert np.all(state.x[state.alive] <= 12500.0)


def test_particles_never_enter_land_and_retired_are_skipped():
    """Onshore wind against a coast at x = 20 km: particles stop short of land."""
    cell = 250.0
    nx, ny = 160, 80
    x0, y0 = -10000.0, -10000.0
    xc = x0 + (np.arange(nx) + 0.5) * cell
    land = np.broadcast_to((xc >= 20000.0).astype(np.uint8), (ny, nx)).copy()
    distance = np.broadcast_to(np.abs(xc - 20000.0), (ny, nx)).copy()
    raster = LandRaster(x0, y0, cell, cell, land, distance)
    state = lattice_state(8, 4, 2000.0, 0.3, concentration=0.6)
    state.alive[0] = False
    x_dead = state.x[0]
    model = DynamicsModel(IceParams(), make_rheology("free-drift"), land=raster)
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=20.0)
    for _ in range(300):
        d = model.step(state, forcing, 120.0)
    alive = state.alive
    assert np.all(state.x[alive] < 20000.0)
    assert d.limited_count > 0
    assert state.x[0] == x_dead  # retired particles are not moved
    assert np.all(np.isfinite(state.u[alive]))


def test_derived_interval_refresh_matches_every_step():
    """Free drift with derived fields every 5 steps: the same trajectory while no floe
    ridges, stale densities between refreshes, and refresh_derived restores exactly
    the every-step values (same lists, same positions, same arithmetic)."""
    rng = np.random.default_rng(4)
    base = lattice_state(12, 12, 2000.0, 0.3, concentration=0.8)
    forcing = uniform_forcing(base.n, u_air=rng.normal(5, 2, base.n), v_air=rng.normal(-3, 2, base.n))
    states = []
    for interval in (1, 5):
        state = base.copy()
        model = DynamicsModel(IceParams(), make_rheology("free-drift"), derived_interval=interval)
        model.initialise(state)
        for _ in range(3):
            model.step(state, forcing, 60.0)
        states.append((state, model))
    (every, _), (lagged, model) = states
    assert np.array_equal(every.x, lagged.x) and np.array_equal(every.v, lagged.v)
    assert not np.array_equal(every.mass_density, lagged.mass_density)
    model.refresh_derived(lagged)
    for name in ("mass_density", "mean_thickness", "concentration", "floe_thickness", "smoothing_length"):
        assert np.array_equal(getattr(every, name), getattr(lagged, name)), name
    with pytest.raises(ValueError, match="derived_interval"):
        DynamicsModel(IceParams(), make_rheology("viscous-plastic"), derived_interval=5)
    with pytest.raises(ValueError, match="derived_interval"):
        DynamicsModel(IceParams(), make_rheology("free-drift"), derived_interval=0)


def _layer_after_a_launch(chosen: str | None, preamble: str = "") -> list[str]:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if chosen:
        env["NUMBA_THREADING_LAYER"] = chosen
    script = (preamble + "import numpy as np, numba, solver\n"
              "from solver.sph import mass_density_summation\n"
              "x = np.zeros(2); mass_density_summation(x, x, x + 1, x + 1, 2, np.zeros(3, np.int64), "
              "np.zeros(0, np.int32), 0)\n"
              "print(numba.config.THREADING_LAYER, numba.threading_layer(), solver.THREADING_LAYER_FALLBACK)")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    return out.stdout.strip().split(maxsplit=2)


@pytest.mark.parametrize("chosen, expected", [(None, "tbb"), ("workqueue", "workqueue"), ("omp", "omp"),
                                              ("tbb", "tbb")])
def test_threading_layer_default_respects_the_user(chosen, expected):
    """Importing solver picks the tbb layer (docs/bench/threading-layer.md), loading the
    pinned wheel's library that is not on the loader's path, unless NUMBA_THREADING_LAYER
    chose one; the layer is the one the first kernel launch uses."""
    assert _layer_after_a_launch(chosen) == [expected, expected, "None"]


def test_threading_layer_falls_back_to_workqueue_with_the_reason():
    """Without a loadable tbb (here: the package made unfindable) the solver runs on
    workqueue and says why, for run.json."""
    hide = ("import importlib.metadata as m, ctypes\n"
            "def missing(name): raise m.PackageNotFoundError(name)\n"
            "m.distribution = missing\n")
    layer, launched, reason = _layer_after_a_launch(None, hide)
    assert (layer, launched) == ("workqueue", "workqueue")
    assert reason == "the tbb package is not installed"
