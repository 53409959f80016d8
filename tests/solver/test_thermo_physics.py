"""Physics terms of the column models against analytic answers and invariants."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from forecast.verify.thermo import column_state, uniform_forcing
from solver.thermo import ThermoParams, make_thermo
from solver.thermo.concentration import melt_concentration, new_ice_concentration
from solver.thermo.layers import beer_absorption, remap_layers
from solver.thermo.params import KELVIN, STEFAN_BOLTZMANN
from solver.thermo.surface import ice_albedo, saturation_specific_humidity

MODELS = ("zero-layer", "multi-layer")

# Tolerances of 1e-12 to 1e-15 (relative) or 1e-15 (absolute) are floating-point rounding of
# closed forms evaluated in a different order; every looser tolerance has its own comment.


def test_saturation_humidity_matches_buck_and_its_derivative():
    q0, _ = saturation_specific_humidity(0.0, 101325.0, False)
    e0 = 611.21  # Pa, Buck (1981) at 0 C over water
    assert q0 == pytest.approx(0.622 * e0 / (101325.0 - 0.378 * e0), rel=1e-12)
    for over_ice in (True, False):
        for t in (-25.0, -5.0, 0.0):
            q, dq = saturation_specific_humidity(t, 101325.0, over_ice)
            step = 1e-4
            numeric = (saturation_specific_humidity(t + step, 101325.0, over_ice)[0]
                       - saturation_specific_humidity(t - step, 101325.0, over_ice)[0]) / (2 * step)
            # central difference error ~ step^2 q''' / 6, relative ~1e-9
            assert dq == pytest.approx(numeric, rel=1e-6)


def test_albedo_ramps_from_ocean_to_ice_and_drops_when_melting():
    p = ThermoParams().packed()
    params = ThermoParams()
    # the ramp is exactly 0 (h = 0) or clipped to 1 (h = 1 > ahmax): exact; abs 1e-15 is a few ulp of an albedo
    assert ice_albedo(0.0, False, p) == pytest.approx(params.albedo_ocean, abs=1e-15)
    assert ice_albedo(1.0, False, p) == pytest.approx(params.albedo_ice, abs=1e-15)
    assert ice_albedo(1.0, True, p) == pytest.approx(params.albedo_melting_ice, abs=1e-15)
    half = ice_albedo(0.1, False, p)
    ramp = math.atan(0.4) / math.atan(1.2)
    # the kernel's formula, numba-compiled, against math.atan: a few ulp at most, inside rel 1e-12
    assert half == pytest.approx(params.albedo_ocean * (1 - ramp) + params.albedo_ice * ramp, rel=1e-12)


def test_zero_layer_surface_temperature_solves_conduction_against_sensible_heat():
    # No radiation (eps = 0, no sun) and no latent heat: the balance is linear,
    # k (T_f - T_s) / h + rho_a c_p C_h U (T_a - T_s) = 0.
    params = ThermoParams(emissivity=0.0, latent_transfer=0.0, ocean_heat_flux=0.0)
    state = column_state(1, 0.2, 1.0)
    forcing = uniform_forcing(1, -20.0, wind_speed=8.0, longwave=0.0, humidity=0.0)
    diag = make_thermo("zero-layer", params, 1).step(state, forcing, dt=1.0)
    k_over_h = params.conductivity / 0.2
    transfer = params.air_density * params.air_heat_capacity * params.sensible_transfer * 8.0
    expected = (k_over_h * params.freezing_point + transfer * -20.0) / (k_over_h + transfer)
    # dt = 1 s changes h by 2e-7 m, so the midpoint thickness shifts T_s by ~1e-6 K.
    assert diag.surface_temperature_mean == pytest.approx(expected, abs=1e-5)


def test_zero_layer_surface_clamps_at_melting_point_and_melts_from_the_top():
    params = ThermoParams(ocean_heat_flux=0.0)
    state = column_state(1, 0.5, 1.0)
    forcing = uniform_forcing(1, 8.0, wind_speed=6.0, shortwave=400.0, longwave=300.0, humidity=5e-3)
    diag = make_thermo("zero-layer", params, 1).step(state, forcing, dt=600.0)
    assert diag.surface_temperature_max == params.melting_point
    assert state.floe_thickness[0] < 0.5 and diag.phase_change > 0.0


def test_beer_absorption_sums_to_the_penetrating_flux():
    absorbed = np.empty(5)
    transmitted = beer_absorption(50.0, 1.5, 0.06, absorbed)
    # the same exponent (-1.5 x 5 x 0.06 rounds as -1.5 x 0.3), numba's exp against math.exp: a few ulp at most;
    # the layer sum telescopes to 50 up to 6 roundings
    assert transmitted == pytest.approx(50.0 * math.exp(-1.5 * 0.3), rel=1e-12)
    assert absorbed.sum() + transmitted == pytest.approx(50.0, rel=1e-13)
    assert np.all(np.diff(absorbed) < 0.0)  # Beer's law: less absorbed deeper down


def test_remap_conserves_heat_content():
    thickness = np.array([0.01, 0.1, 0.0, 0.07, 0.02])
    temperature = np.array([-8.0, -6.0, -5.0, -3.0, -1.6])
    new = np.empty(4)
    total = remap_layers(thickness, temperature, 5, new)
    # total is 4 float additions (a few ulp); the heat content re-sums ~10 products and stops within 1e-15 of total
    assert total == pytest.approx(0.2, rel=1e-14)
    assert (new * total / 4).sum() == pytest.approx((thickness * temperature).sum(), rel=1e-13)
    assert np.all(np.diff(new) > 0.0)


def test_hibler_melt_rule_is_the_exact_solution_of_its_ode():
    area_fraction, old_mean, new_mean = 0.8, 0.2, 0.05
    a_exact, h_exact = melt_concentration(area_fraction, old_mean, new_mean)
    # Integrate dA = A / (2 hbar) dhbar with small RK4 steps.
    a, hbar, steps = area_fraction, old_mean, 2000
    dh = (new_mean - old_mean) / steps
    f = lambda a_, h_: a_ / (2 * h_)
    for _ in range(steps):
        k1 = f(a, hbar)
        k2 = f(a + 0.5 * dh * k1, hbar + 0.5 * dh)
        k3 = f(a + 0.5 * dh * k2, hbar + 0.5 * dh)
        k4 = f(a + dh * k3, hbar + dh)
        a += dh * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        hbar += dh
    assert a_exact == pytest.approx(a, rel=1e-10)  # RK4 with 2000 steps: error ~1e-13
    assert a_exact * h_exact == pytest.approx(new_mean, rel=1e-14)
    # exact: growth returns A and hbar' / A unchanged; approx's default rel 1e-6 absorbs nothing
    assert melt_concentration(0.8, 0.2, 0.3) == pytest.approx((0.8, 0.3 / 0.8))  # growth keeps A


def test_hibler_new_ice_concentration():
    a = new_ice_concentration(0.6, 0.01, 0.1)
    assert a == pytest.approx(1 - 0.4 * math.exp(-0.01 / 0.04), rel=1e-14)
    # small volumes: dA = V / h0 (Hibler 1979 eq. 16, per unit total area)
    # linearisation error of the exponential: V / (2 (1 - A) h0) = 1.25e-6 relative
    assert new_ice_concentration(0.6, 1e-7, 0.1) - 0.6 == pytest.approx(1e-6, rel=1e-5)
    assert new_ice_concentration(0.6, 10.0, 0.1) <= 1.0


def open_water_flux(params, forcing):
    """Independent numpy evaluation of the open-water balance at T_f (W/m2)."""
    tf = params.freezing_point
    u = forcing.wind_speed[0]
    e = 611.21 * math.exp(17.502 * tf / (240.97 + tf))
    q_sat = 0.622 * e / (params.surface_pressure - 0.378 * e)
    return ((1 - params.albedo_ocean) * forcing.shortwave_down[0]
            + params.emissivity * (forcing.longwave_down[0] - STEFAN_BOLTZMANN * (tf + KELVIN) ** 4)
            + params.air_density * params.air_heat_capacity * params.sensible_transfer * u * (forcing.air_temperature[0] - tf)
            + params.air_density * params.vaporisation_heat * params.latent_transfer * u * (forcing.specific_humidity[0] - q_sat)
            + params.ocean_heat_flux)


@pytest.mark.parametrize("model", MODELS)
def test_open_water_freezes_and_raises_concentration(model):
    params = ThermoParams()
    state = column_state(1, 0.2, 0.5)
    forcing = uniform_forcing(1, -15.0, wind_speed=10.0, longwave=180.0, humidity=5e-4)
    diag = make_thermo(model, params, 1).step(state, forcing, dt=600.0)
    loss = open_water_flux(params, forcing)
    assert loss < 0.0
    enthalpy = params.ice_density * params.latent_heat
    if model == "multi-layer":
        enthalpy = params.ice_density * (params.latent_heat - params.heat_capacity * params.freezing_point)
    expected = -0.5 * loss * 600.0 / enthalpy * 4.0e6
    # the kernel's and this independent evaluation of the same flux differ by rounding (few ulp, some cancellation)
    assert diag.new_ice_volume == pytest.approx(expected, rel=1e-12)
    assert state.concentration[0] > 0.5


@pytest.mark.parametrize("model", MODELS)
def test_mass_and_area_consistency_after_a_step(model):
    state = column_state(3, [0.1, 0.3, 0.05], [0.9, 0.4, 1.0], area=np.array([1e6, 4e6, 2e6]))
    area = state.mass / state.mass_density
    forcing = uniform_forcing(3, -6.0, wind_speed=5.0, shortwave=150.0, humidity=1.5e-3, cloud=0.4)
    diag = make_thermo(model, ThermoParams(), 3).step(state, forcing, dt=600.0)
    rho = 900.0
    np.testing.assert_allclose(state.mass, rho * state.concentration * state.floe_thickness * area, rtol=1e-14)
    # the area m/M is unchanged, so a second step needs no SPH summation in between
    np.testing.assert_allclose(state.mass / state.mass_density, area, rtol=1e-14)
    # both sum three particles' changes of ~1e5 kg out of ~1e8 kg: rounding ~1e-16 * 1e3
    assert diag.mass_change == pytest.approx(diag.mass_change_from_latent, rel=1e-10)


def test_cell_area_overrides_particle_area():
    state = column_state(2, 0.2, 0.7, area=1e6)
    forcing = uniform_forcing(2, -10.0, wind_speed=4.0, humidity=1e-3)
    make_thermo("zero-layer", ThermoParams(), 2).step(state, forcing, 600.0, cell_area=np.array([1e6, 3e6]))
    ratio = state.mass[1] / state.mass[0]
    # the two particles differ only in cell area: m = rho A h area, a ratio of two products, a few ulp
    assert ratio == pytest.approx(3.0, rel=1e-12)


@pytest.mark.parametrize("model", MODELS)
def test_thin_ice_melts_out_without_negative_values(model):
    state = column_state(2, [0.003, 0.4], [0.3, 0.9])
    forcing = uniform_forcing(2, 6.0, wind_speed=8.0, shortwave=500.0, longwave=320.0, humidity=6e-3)
    column = make_thermo(model, ThermoParams(ocean_heat_flux=50.0), 2)
    diag = column.step(state, forcing, dt=3600.0)
    assert list(diag.melted_out) == [0]
    assert state.mass[0] == 0.0 and state.floe_thickness[0] == 0.0 and state.concentration[0] == 0.0
    assert diag.heat_to_ocean > 0.0
    assert np.all(state.mass >= 0.0) and np.all(np.isfinite(state.floe_thickness))
    assert diag.budget_residual_relative < 1e-6  # the closure asked by issue 3


@pytest.mark.parametrize("model", MODELS)
def test_dead_particles_are_untouched(model):
    state = column_state(3, 0.2, 0.8)
    state.alive[1] = False
    state.mass_density[1] = np.nan  # never read for a retired particle
    before = state.copy()
    forcing = uniform_forcing(3, -12.0, wind_speed=5.0, humidity=1e-3)
    forcing = replace(forcing, air_temperature=np.array([-12.0, np.nan, -12.0]))
    diag = make_thermo(model, ThermoParams(), 3).step(state, forcing, 600.0)
    assert diag.n_active == 2
    assert state.mass[1] == before.mass[1] and state.floe_thickness[1] == before.floe_thickness[1]
    assert state.floe_thickness[0] > before.floe_thickness[0]


def test_multi_layer_and_zero_layer_agree_in_steady_cold():
    # A day at -10 C with wind from 30 cm: the models differ only by heat storage
    # (Stefan number c_i dT / L ~ 0.03 here) and so by a few percent of the growth.
    growth = {}
    for model in MODELS:
        state = column_state(1, 0.3, 1.0)
        forcing = uniform_forcing(1, -10.0, wind_speed=5.0, humidity=1e-3, cloud=0.5)
        column = make_thermo(model, ThermoParams(), 1)
        for _ in range(144):
            column.step(state, forcing, 600.0)
        growth[model] = state.floe_thickness[0] - 0.3
    assert growth["zero-layer"] > 0.0
    # 10%: heat storage of a column starting from a linear profile (few %) plus the
    # 1% larger q(T_f) of the multi-layer enthalpy.
    assert growth["multi-layer"] == pytest.approx(growth["zero-layer"], rel=0.10)


@pytest.mark.parametrize("model", MODELS)
def test_day_long_steps_stay_bounded_and_warn(model):
    # Both schemes are implicit in the conduction: a 1-day step under strong cooling or
    # strong melt gives finite, non-negative ice and a closed budget, with a warning.
    state = column_state(4, [0.001, 0.05, 0.3, 1.0], [0.1, 0.5, 0.9, 1.0])
    forcing = uniform_forcing(4, -30.0, wind_speed=20.0, humidity=2e-4)
    column = make_thermo(model, ThermoParams(), 4)
    diag = column.step(state, forcing, 86400.0)
    assert np.all(np.isfinite(state.floe_thickness)) and np.all(state.floe_thickness > 0.0)
    assert np.all(state.concentration <= 1.0) and diag.budget_residual_relative < 1e-6  # issue 3 closure
    assert any("longer than" in w for w in diag.warnings)
    warm = uniform_forcing(4, 10.0, wind_speed=15.0, shortwave=700.0, longwave=330.0, humidity=7e-3)
    diag = column.step(state, warm, 86400.0)
    assert np.all(state.mass >= 0.0) and np.all(np.isfinite(state.mass))
    assert diag.budget_residual_relative < 1e-6  # issue 3 closure


@pytest.mark.parametrize("model", MODELS)
def test_parallel_kernel_matches_one_particle_at_a_time(model):
    # Columns are independent: the parallel kernel (n >= PARALLEL_THRESHOLD, scratch per
    # chunk) must give each particle exactly what a one-particle serial step gives.
    from solver.thermo.column import PARALLEL_THRESHOLD

    n = PARALLEL_THRESHOLD + 88
    rng = np.random.default_rng(11)
    state = column_state(n, rng.uniform(0.01, 0.6, n), rng.uniform(0.05, 1.0, n))
    forcing = uniform_forcing(n, 0.0, humidity=2e-3)
    forcing = replace(forcing, air_temperature=rng.uniform(-20.0, 6.0, n), wind_speed=rng.uniform(0.0, 12.0, n),
                      shortwave_down=rng.uniform(0.0, 500.0, n))
    picks = [0, 7, n // 2, n - 1]
    singles = []
    for k in picks:
        one = column_state(1, state.floe_thickness[k], state.concentration[k])
        one_forcing = replace(forcing, **{name: getattr(forcing, name)[k:k + 1] for name in (
            "air_temperature", "wind_speed", "specific_humidity", "shortwave_down", "longwave_down")},
            cloud_fraction=None)
        make_thermo(model, ThermoParams(), 1).step(one, one_forcing, 600.0)
        singles.append((one.floe_thickness[0], one.concentration[0]))
    make_thermo(model, ThermoParams(), n).step(state, forcing, 600.0)
    for k, (thickness, concentration) in zip(picks, singles):
        # same arithmetic in both kernels; 1e-13 allows for fused multiply-add differences
        assert state.floe_thickness[k] == pytest.approx(thickness, rel=1e-13)
        assert state.concentration[k] == pytest.approx(concentration, rel=1e-13)


def test_stefan_mode_budget_reports_the_prescribed_flux():
    params = ThermoParams(surface_mode="air-temperature", ocean_heat_flux=0.0)
    state = column_state(1, 0.1, 1.0)
    for model in MODELS:
        trial = state.copy()
        diag = make_thermo(model, params, 1).step(trial, uniform_forcing(1, -10.0, longwave=0.0, humidity=0.0), 600.0)
        assert diag.prescribed_surface < 0.0 and diag.shortwave == 0.0 and diag.sensible == 0.0
        assert diag.budget_residual_relative < 1e-9  # no iteration in this mode: rounding only
