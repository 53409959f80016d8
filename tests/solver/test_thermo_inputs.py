"""Registry, parameters and bad input of the column models: clear errors naming the problem."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from forecast.verify.thermo import column_state, uniform_forcing
from solver.errors import StateError
from solver.forcing import ThermoForcing
from solver.thermo import DEFAULT_THERMO, THERMO_MODELS, ThermoParams, make_thermo

# Tolerances of 1e-12 to 1e-15 (relative) or 1e-15 (absolute) are floating-point rounding of
# closed forms evaluated in a different order; every looser tolerance has its own comment.


def test_registry_names_and_default():
    assert set(THERMO_MODELS) == {"zero-layer", "multi-layer"}
    assert DEFAULT_THERMO == "multi-layer"  # the choice recorded in docs/bench/thermo.md
    for name in THERMO_MODELS:
        assert make_thermo(name, ThermoParams(), 4).name == name


def test_unknown_model_name_is_named():
    with pytest.raises(ValueError, match="'two-layer'"):
        make_thermo("two-layer", ThermoParams(), 1)


@pytest.mark.parametrize("field, value", [("conductivity", 0.0), ("albedo_ice", 1.5), ("layers", 0),
                                          ("surface_mode", "fixed"), ("ocean_heat_flux", np.nan)])
def test_bad_parameter_is_named(field, value):
    with pytest.raises(ValueError, match=field):
        ThermoParams(**{field: value})


def test_missing_forcing_is_named():
    state = column_state(2, 0.2, 0.8)
    forcing = ThermoForcing(air_temperature=np.full(2, -5.0), wind_speed=np.full(2, 3.0))
    with pytest.raises(StateError, match="specific_humidity.*fill_missing"):
        make_thermo("zero-layer", ThermoParams(), 2).step(state, forcing, 600.0)


def test_nan_forcing_is_named_with_its_index():
    state = column_state(3, 0.2, 0.8)
    forcing = uniform_forcing(3, -5.0, humidity=1e-3)
    forcing = replace(forcing, wind_speed=np.array([1.0, 2.0, np.nan]))
    with pytest.raises(StateError, match="wind_speed.*first index 2"):
        make_thermo("multi-layer", ThermoParams(), 3).step(state, forcing, 600.0)


def test_missing_density_summation_is_named():
    state = column_state(2, 0.2, 0.8)
    state.mass_density[0] = np.nan
    with pytest.raises(StateError, match="mass_density.*SPH density summation"):
        make_thermo("zero-layer", ThermoParams(), 2).step(state, uniform_forcing(2, -5.0, humidity=1e-3), 600.0)


def test_wrong_size_and_bad_time_step():
    column = make_thermo("zero-layer", ThermoParams(), 5)
    state = column_state(2, 0.2, 0.8)
    forcing = uniform_forcing(2, -5.0, humidity=1e-3)
    with pytest.raises(StateError, match="5 particles"):
        column.step(state, forcing, 600.0)
    with pytest.raises(StateError, match="time step"):
        make_thermo("zero-layer", ThermoParams(), 2).step(state, forcing, -1.0)


def test_inconsistent_mass_is_reported_not_hidden():
    state = column_state(2, 0.2, 0.8)
    state.mass[1] *= 1.01
    diag = make_thermo("zero-layer", ThermoParams(), 2).step(state, uniform_forcing(2, -5.0, humidity=1e-3),
                                                             600.0, cell_area=np.full(2, 4e6))
    assert any("rho_i*A*h*area" in w for w in diag.warnings)


def test_diagnostics_serialise_for_the_run_record():
    state = column_state(2, 0.2, 0.8)
    diag = make_thermo("multi-layer", ThermoParams(), 2).step(state, uniform_forcing(2, -5.0, humidity=1e-3), 600.0)
    record = diag.as_dict()
    assert record["melted_out_count"] == 0 and isinstance(record["budget_residual_relative"], float)
    # budget_residual is external minus the three terms, so re-adding them rounds to a few ulp of the largest: 1e-12
    assert diag.external_heat == pytest.approx(
        diag.phase_change + diag.sensible_storage + diag.heat_to_ocean + diag.budget_residual, rel=1e-12)


def test_non_finite_kernel_result_is_refused_and_state_kept():
    from solver.errors import UnstableError
    from solver.thermo.outputs import O_THICKNESS

    column = make_thermo("zero-layer", ThermoParams(), 2)
    original = column._kernel

    def corrupted(*args):
        original(*args)
        args[-1][1, O_THICKNESS] = np.nan

    column._kernel = corrupted
    state = column_state(2, 0.2, 0.8)
    before = state.copy()
    with pytest.raises(UnstableError, match="first index 1"):
        column.step(state, uniform_forcing(2, -5.0, humidity=1e-3), 600.0)
    np.testing.assert_array_equal(state.mass, before.mass)
