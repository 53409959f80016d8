"""Reduced stability matrix (issue 7 section 2), run in CI; the full matrix is
``icedrift bench stability``. The cells run the forecast's default configuration
(forecast.scene defaults through forecast.simulation.build_model and ForecastModel.step).
Every cell must stay finite and physically bounded, unsafe steps must be adapted or
refused with a message, and the plain explicit VP must fail above its stability limit."""
from __future__ import annotations

import pytest

from forecast.bench.stability import DEFAULTS, Cell, build_forecast_cell, explicit_growth, run_cell
from forecast.scene import Numerics

# side 5 (25 particles) and a few dozen steps per cell keep the whole file to a few seconds
REDUCED = [
    Cell(dt=10.0, wind=20.0, thickness=0.3, concentration=0.9, hours=10 * 10 / 3600.0, side=5),
    Cell(dt=3600.0, wind=40.0, thickness=0.01, concentration=1.0, hours=6.0, side=5),
    Cell(dt=600.0, wind=40.0, thickness=5.0, concentration=0.01, hours=3.0, side=5),
    Cell(dt=600.0, wind=0.0, thickness=0.3, concentration=1.0, tide=2.0, hours=6.0, side=5),
    Cell(dt=60.0, wind=20.0, disorder=0.45, hours=0.5, side=5),
    Cell(dt=600.0, wind=40.0, thickness=0.3, concentration=1.0, coast=True, hours=6.0, side=5),
    Cell(dt=3600.0, wind=15.0, tide=1.0, coast=True, disorder=0.2, hours=48.0, side=5),
    Cell(dt=60.0, wind=10.0, method="evp", hours=0.25, side=5),
    Cell(dt=3600.0, wind=40.0, thickness=0.3, concentration=1.0, coast=True, hours=6.0, side=5,
         gradient_correction=not DEFAULTS.gradient_correction),
]


@pytest.mark.parametrize("cell", REDUCED, ids=[c.label() for c in REDUCED])
def test_default_configuration_stays_bounded(cell):
    result = run_cell(cell)
    assert result.outcome == "ok", result.message
    assert result.finite
    assert result.max_speed <= result.speed_bound, (result.max_speed, result.speed_bound)
    # the patch's KE cannot exceed its KE at the physical speed bound
    assert result.ke_growth <= 1.0
    # particle masses are never changed by the dynamics: only rounding of the sum
    assert result.mass_drift < 1e-12
    # a solve left above the forecast's adaptation limit would have been redone or warned
    assert result.final_residual <= max(DEFAULTS.mevp_adapt_residual, DEFAULTS.mevp_tolerance)


def test_cells_run_the_forecast_defaults():
    """The matrix reads its settings from forecast.scene, so the two cannot drift apart."""
    defaults = Numerics()
    _, model = build_forecast_cell(Cell(dt=600.0, side=5))
    assert model.dynamics.gradient_correction is defaults.gradient_correction
    assert model.dynamics.kernel == defaults.kernel
    assert model.dynamics.rheology.tolerance == defaults.mevp_tolerance
    assert model.dynamics.rheology.max_iterations == defaults.mevp_max_iterations
    assert model.stress_bound.threshold_m_s == defaults.free_drift_below_m_s
    assert model.splitter.max_splits == defaults.max_step_splits
    assert model.thermo is None
    _, flipped = build_forecast_cell(Cell(dt=600.0, side=5, gradient_correction=not defaults.gradient_correction))
    assert flipped.dynamics.gradient_correction is not defaults.gradient_correction


def test_large_step_is_adapted():
    """dt 3600 s with 40 m/s wind on thin compact ice: the solver splits the step by its
    CFL limit (with a warning) and the forecast redoes the unconverged mEVP solve."""
    result = run_cell(Cell(dt=3600.0, wind=40.0, thickness=0.01, concentration=1.0, hours=3.0, side=5))
    assert result.max_substeps > 1
    assert any("substeps" in w for w in result.warnings)
    assert result.redone_steps >= 1
    assert result.unresolved_splits == 0


def test_weak_ice_runs_as_free_drift():
    """Sparse thin ice (A 0.01, h 0.01 m): the stress bound skips the rheology in every step."""
    result = run_cell(Cell(dt=600.0, wind=40.0, thickness=0.01, concentration=0.01, hours=3.0, side=5))
    assert result.outcome == "ok"
    assert result.free_drift_steps == result.steps > 0
    assert result.final_residual == 0.0


def test_explicit_vp_is_refused_at_the_seed_step():
    result = run_cell(Cell(dt=60.0, hours=0.1, side=5, method="explicit"))
    assert result.outcome == "refused"
    assert "mevp" in result.message and "60 s" in result.message


def test_explicit_vp_fails_above_its_limit_only():
    below = explicit_growth(0.5, steps=10, side=6)
    above = explicit_growth(300.0, steps=10, side=6)
    # below the limit a perturbation must not grow (the solver's bound is conservative)
    assert below["peak_growth"] <= 1.0 + 1e-9
    # far above the limit it grows by orders of magnitude before the plastic cap holds it
    assert above["peak_growth"] > 1e3


def test_free_drift_skip_reaches_steady_free_drift_at_the_default_step():
    """At the default dt (60 s) ice skipped to free drift reaches the analytic steady
    free-drift speed (forecast.bench.stability.steady_free_drift)."""
    for thickness in (0.01, 0.3, 5.0):
        cell = Cell(dt=DEFAULTS.dt_dynamics, wind=40.0, thickness=thickness, concentration=0.01, hours=6.0, side=5)
        result = run_cell(cell)
        assert result.free_drift_steps == result.steps
        assert result.free_drift_speed > 0
        # 0.1 %: 6 h at dt 60 s is many drag time scales for every thickness here, and the
        # steady state is a fixed point of the implicit free-drift step
        assert abs(result.final_speed / result.free_drift_speed - 1.0) < 1e-3, thickness


def test_free_drift_skip_reaches_steady_free_drift_at_long_steps():
    """1 cm ice at dt 3600 s in 40 m/s wind (drag number about 1500): the free-drift step
    solves the drag speed at the new velocity, so it reaches steady free drift (with the
    drag speed lagged it stayed at 0.011 m/s instead of 0.665)."""
    result = run_cell(Cell(dt=3600.0, wind=40.0, thickness=0.01, concentration=0.01, hours=24.0, side=5))
    assert result.free_drift_steps == result.steps
    # 0.1 %: the steady state is a fixed point of the implicit step, and 24 steps of a
    # tidal-free, uniform forcing leave only the Crank-Nicolson inertial transient, which
    # the drag (time scale h / (C_w |V|) of seconds here) damps within the first step
    assert abs(result.final_speed / result.free_drift_speed - 1.0) < 1e-3
