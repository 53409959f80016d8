"""The dynamics verification cases (forecast/verify/dynamics*.py) as tests, in quick mode."""
import pytest

from forecast.verify import discover

CASES = sorted(name for name in discover() if name.startswith("dynamics"))


@pytest.mark.parametrize("name", CASES)
def test_case_passes(name):
    results = discover()[name](True)
    assert results, f"case {name} returned no results"
    failed = [f"{r.quantity}: {r.measured:.3g} > {r.tolerance:.3g}" for r in results if not r.passed]
    assert not failed, failed


def test_ridging_fit_recovers_a_linear_profile_and_skips_unridged_ice():
    """fitted_slope on an exact linear hbar: the slope to rounding, with the unridged
    (h = h0) ice and the margins left out."""
    import numpy as np

    from forecast.verify.dynamics_ridging import INITIAL_THICKNESS, ROWS, STRIP_LENGTH, fitted_slope

    x = np.repeat(np.linspace(8000.0, STRIP_LENGTH - 100.0, 60), ROWS)
    slope = 1.5e-5
    hbar = np.maximum(INITIAL_THICKNESS, INITIAL_THICKNESS + slope * (x - 11000.0))
    floe = hbar.copy()
    l = np.full(x.size, 500.0)
    fitted, count = fitted_slope(x, hbar, floe, l, 2.0)
    assert abs(fitted / slope - 1.0) < 1e-9  # exact line: rounding of polyfit
    ridged = (floe > 1.001 * INITIAL_THICKNESS) & (x < STRIP_LENGTH - 1000.0)
    assert count == int(ridged.sum())


def test_mehlmann_rejects_a_jitter_that_leaves_the_cell():
    from forecast.verify.dynamics_mehlmann import run_mehlmann

    with pytest.raises(ValueError, match="jitter"):
        run_mehlmann(64000.0, 0.5, jitter=0.5)


def test_mehlmann_mass_relaxation_removes_the_jitter_density_noise():
    """16 km jittered box: the fixed-point mass passes bring hbar to the target H(x, y)."""
    import numpy as np

    from forecast.verify.dynamics_common import lattice_state
    from forecast.verify.dynamics_mehlmann import BOX, mehlmann_params, relax_masses
    from solver.model import DynamicsModel
    from solver.rheology import make_rheology

    spacing = 16000.0
    n = int(BOX / spacing)
    state = lattice_state(n, n, spacing, 0.3, lat=90.0)
    rng = np.random.default_rng(5)
    state.x += rng.uniform(-0.25, 0.25, state.n) * spacing
    state.y += rng.uniform(-0.25, 0.25, state.n) * spacing
    target = 0.3 + 0.005 * np.sin(0.06e-3 * state.x)
    state.mass[:] = 900.0 * target * spacing ** 2
    state.floe_thickness[:] = target
    model = DynamicsModel(mehlmann_params(), make_rheology("viscous-plastic"), walls=(0.0, 0.0, BOX, BOX))
    model.initialise(state)
    before = float(np.std(state.mean_thickness / target - 1.0))
    relax_masses(model, state, target)
    after = float(np.std(state.mean_thickness / target - 1.0))
    # measured 7.5 % -> 0.9 % at 8 km; ask for a factor 3 at 16 km
    assert after < before / 3.0, (before, after)


def test_band_orientation_of_a_synthetic_shear_line():
    """A straight shear band at 30 deg through a disordered set of points: the band
    cells' orientation is 30 deg within the 8 km smoothing's resolution."""
    import numpy as np

    from forecast.bench.verify_convergence import shear_orientation

    box = 512.0e3
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, box, 20000)
    y = rng.uniform(0.0, box, 20000)
    angle = np.radians(30.0)
    distance = np.abs(-(x - box / 2) * np.sin(angle) + (y - box / 2) * np.cos(angle))
    shear = 1e-7 + 1e-5 * np.exp(-(distance / 8000.0) ** 2)
    band = shear_orientation(x, y, shear, box)
    offset = np.abs((band - 30.0 + 90.0) % 180.0 - 90.0)
    assert np.median(offset) < 5.0, np.median(offset)  # 5 deg: grid and smoothing resolution
