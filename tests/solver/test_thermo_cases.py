"""The thermodynamics verification cases (forecast/verify/thermo.py) as tests."""
from __future__ import annotations

import numpy as np
import pytest

from forecast.verify import thermo as cases
from solver.thermo import THERMO_MODELS, ThermoParams

# Tolerances of 1e-12 to 1e-15 (relative) or 1e-15 (absolute) are floating-point rounding of
# closed forms evaluated in a different order; every looser tolerance has its own comment.


def test_zero_layer_stefan_limit_within_one_percent():
    thickness, stefan = cases.stefan_limit("zero-layer", days=30.0, dt=3600.0)
    # The midpoint conduction thickness makes Stefan's law exact at a fixed surface
    # temperature; 1e-9 leaves room for rounding over 720 steps, far inside the 1% asked.
    assert thickness == pytest.approx(stefan, rel=1e-9)
    assert abs(thickness - stefan) / stefan < 0.01


def test_multi_layer_without_heat_capacity_is_stefan():
    thickness, stefan = cases.stefan_limit("multi-layer", days=30.0, dt=3600.0, heat_capacity=0.0)
    # With c_i = 0 the layer profile is linear as in Stefan's law; the only error is the
    # explicit thickness in the conduction over a step (first order in dt): < 1%.
    assert abs(thickness - stefan) / stefan < 0.01


def test_multi_layer_heat_capacity_slows_growth_as_neumann_says():
    thickness, stefan = cases.stefan_limit("multi-layer", days=30.0, dt=3600.0)
    relative = (thickness - stefan) / stefan
    # Heat storage can only slow growth; the size is bounded in verify/thermo.py (2%).
    assert -cases.STEFAN_TOLERANCE_LAYERS < relative < 0.0


@pytest.mark.parametrize("model", sorted(THERMO_MODELS))
def test_still_air_growth_between_zubov_lebedev_and_stefan(model):
    thickness, zubov, lebedev, stefan = cases.still_air_growth(model)
    assert zubov < thickness < stefan
    assert lebedev < thickness


@pytest.mark.parametrize("model", sorted(THERMO_MODELS))
def test_warm_sunny_days_thin_ice_and_lower_concentration(model):
    thickness, concentration, state, lowest, finite = cases.warm_sunny_days(model, days=3.0)
    survivors = state.mass > 0.0
    assert finite and lowest >= 0.0
    assert survivors.any() and not survivors.all()
    assert np.all(state.floe_thickness[survivors] < thickness[survivors])
    assert np.all(state.concentration[survivors] < concentration[survivors])
    gone = ~survivors
    assert np.all(state.floe_thickness[gone] == 0.0) and np.all(state.concentration[gone] == 0.0)


@pytest.mark.parametrize("model", sorted(THERMO_MODELS))
def test_energy_budget_closes_and_mass_follows_latent_heat(model):
    residual, mass, melted = cases.budget_run(model, steps=48)
    assert residual < cases.BUDGET_TOLERANCE
    assert mass < cases.MASS_TOLERANCE
    assert melted > 0  # the mixed population includes ice that melts out


def test_registered_cases_pass_quick():
    for run in (cases.stefan_case, cases.still_air_case, cases.warm_sunny_case, cases.budget_case):
        results = run(True)
        assert results and all(r.passed for r in results), [r for r in results if not r.passed]


def test_zubov_lebedev_and_stefan_curves_match_their_formulae():
    params = ThermoParams()
    # Stefan from zero thickness: sqrt(2 k_i / (rho_i L) * 86400 s) = 3.416 cm (C day)^-1/2
    # with k_i = 2.03 and rho_i = 900 (PHYSICS.md quotes 3.38, which rho_i = 917 gives; k_i = 2.0
    # gives 3.39); 1e-5 m is the rounding of the quoted 3.416.
    assert cases.stefan_thickness(0.0, params.freezing_point - 1.0, 86400.0, params) == pytest.approx(0.03416, abs=1e-5)
    # Zubov from 0 with 100 degree days: H^2 + 50 H = 800 -> H = 13.72 cm.
    zubov = cases.zubov_thickness(0.0, params.freezing_point - 100.0, 86400.0, params)
    assert zubov == pytest.approx((-50 + np.sqrt(2500 + 3200)) / 200.0, rel=1e-12)
    # Lebedev from 0 with 100 degree days: h = 1.33 * 100^0.58 = 1.33 * 14.4544 = 19.224 cm
    # (1e-5 m is the rounding of the quoted figures)
    lebedev = cases.lebedev_thickness(0.0, params.freezing_point - 100.0, 86400.0, params)
    assert lebedev == pytest.approx(0.19224, abs=1e-5)
    # started from a thickness, the curve continues from the degree days that give it
    assert cases.lebedev_thickness(lebedev, params.freezing_point, 86400.0, params) == pytest.approx(lebedev,
                                                                                                        rel=1e-12)
