"""Verification of the column thermodynamics (shared PHYSICS.md sections 4 and 5.6).

Cases: the Stefan limit, growth in still air between Zubov's and Lebedev's curves and
Stefan's, warm sunny days, and the energy/mass budget. The same functions back
tests/solver/test_thermo*.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from solver.forcing import ThermoForcing
from solver.state import ParticleState
from solver.thermo import THERMO_MODELS, ThermoParams, make_thermo
from solver.thermo.parameterise import fill_missing

from . import CaseResult, case

PARTICLE_AREA = 4.0e6   # m2, a seed particle (0.02 degrees, about 2 km square)
BOHAI_LAT = 40.6        # degrees N, JZ9-3 work area
BOHAI_LON = 121.8       # degrees E


def column_state(n: int, floe_thickness, concentration, area=PARTICLE_AREA,
                 ice_density=900.0) -> ParticleState:
    """A ParticleState of n particles with consistent derived fields (as after an SPH
    summation): M = rho_i A h and m = M * area."""
    thickness = np.broadcast_to(np.asarray(floe_thickness, dtype=np.float64), (n,)).copy()
    fraction = np.broadcast_to(np.asarray(concentration, dtype=np.float64), (n,)).copy()
    density = ice_density * fraction * thickness
    state = ParticleState.create(
        x=np.zeros(n), y=np.zeros(n), lat=np.full(n, BOHAI_LAT), mass=density * area,
        floe_thickness=thickness, smoothing_length=np.full(n, 2000.0))
    state.concentration[:] = fraction
    state.mean_thickness[:] = fraction * thickness
    state.mass_density[:] = density
    state.reference_mass_density[:] = density
    return state


def uniform_forcing(n: int, air_temperature, wind_speed=0.0, shortwave=0.0, longwave=None,
                    humidity=None, cloud=0.0) -> ThermoForcing:
    """Column forcing, completed by ``fill_missing`` where longwave/humidity are None."""
    forcing = ThermoForcing(
        air_temperature=np.full(n, float(air_temperature)), wind_speed=np.full(n, float(wind_speed)),
        specific_humidity=None if humidity is None else np.full(n, float(humidity)),
        shortwave_down=np.full(n, float(shortwave)),
        longwave_down=None if longwave is None else np.full(n, float(longwave)),
        cloud_fraction=np.full(n, float(cloud)))
    completed, _ = fill_missing(forcing, np.full(n, BOHAI_LAT), np.full(n, BOHAI_LON),
                                np.datetime64("1999-02-08T06:00:00"))
    return completed


def stefan_thickness(initial, air_temperature, seconds, params: ThermoParams):
    """Stefan's law h^2 = h0^2 + (2 k_i / (rho_i L)) (T_f - T_a) t (shared PHYSICS.md 4)."""
    rate = 2.0 * params.conductivity / (params.ice_density * params.latent_heat)
    return np.sqrt(initial ** 2 + rate * (params.freezing_point - air_temperature) * seconds)


def zubov_thickness(initial, air_temperature, seconds, params: ThermoParams):
    """Zubov's H^2 + 50 H = 8 FDD (H cm, FDD degC days below T_f), started from the
    freezing-degree days that give the initial thickness (returns m)."""
    initial_cm = 100.0 * initial
    degree_days = (initial_cm ** 2 + 50.0 * initial_cm) / 8.0
    degree_days = degree_days + (params.freezing_point - air_temperature) * seconds / 86400.0
    return (-50.0 + np.sqrt(2500.0 + 32.0 * degree_days)) / 200.0


def lebedev_thickness(initial, air_temperature, seconds, params: ThermoParams):
    """Lebedev's h = 1.33 FDD^0.58 (h cm, FDD degC days below T_f; shared PHYSICS.md 4),
    started from the freezing-degree days that give the initial thickness (returns m)."""
    degree_days = (100.0 * initial / 1.33) ** (1.0 / 0.58)
    degree_days = degree_days + (params.freezing_point - air_temperature) * seconds / 86400.0
    return 1.33 * degree_days ** 0.58 / 100.0


def run_columns(model: str, params: ThermoParams, state: ParticleState, forcing_at, dt: float,
                steps: int):
    """Step ``steps`` times; forcing_at(step) gives the forcing. Returns the diagnostics."""
    column = make_thermo(model, params, state.n)
    return [column.step(state, forcing_at(i), dt) for i in range(steps)]


def stefan_limit(model: str, days: float = 30.0, dt: float = 600.0, initial=0.02,
                 air_temperature=-10.0, heat_capacity: float = 2100.0):
    """Surface held at T_a, no other fluxes: (model thickness, Stefan thickness) in m.
    heat_capacity (J/kg/K) matters to the multi-layer model only."""
    params = ThermoParams(surface_mode="air-temperature", ocean_heat_flux=0.0, heat_capacity=heat_capacity)
    state = column_state(1, initial, 1.0)
    forcing = uniform_forcing(1, air_temperature, longwave=0.0, humidity=0.0)
    steps = int(round(days * 86400.0 / dt))
    run_columns(model, params, state, lambda i: forcing, dt, steps)
    return float(state.floe_thickness[0]), float(stefan_thickness(initial, air_temperature, steps * dt, params))


def still_air_growth(model: str, hours: float = 96.0, dt: float = 600.0, initial=0.10,
                     air_temperature=-10.0):
    """Full surface balance, no wind, no sun, no ocean heat, clear-sky longwave
    (Koenig-Langlo and Augstein 1994 with C = 0): (model, Zubov, Lebedev, Stefan)
    thickness in m. Zubov's and Lebedev's empirical curves, fitted to observed growth
    under snow and weather, bound snow-free growth from below; Stefan's law, with the
    surface at the air temperature, bounds it from above."""
    params = ThermoParams(ocean_heat_flux=0.0)
    state = column_state(1, initial, 1.0)
    forcing = uniform_forcing(1, air_temperature, wind_speed=0.0, shortwave=0.0, cloud=0.0)
    steps = int(round(hours * 3600.0 / dt))
    run_columns(model, params, state, lambda i: forcing, dt, steps)
    seconds = steps * dt
    return (float(state.floe_thickness[0]), float(zubov_thickness(initial, air_temperature, seconds, params)),
            float(lebedev_thickness(initial, air_temperature, seconds, params)),
            float(stefan_thickness(initial, air_temperature, seconds, params)))


def warm_sunny_days(model: str, days: float = 4.0, dt: float = 600.0, n: int = 8):
    """+5 C, 5 m/s wind, 300 W/m2 shortwave from 06 to 18 h: per particle thickness and
    concentration at start and end, the minimum of every state value over the run, and
    whether any value was NaN."""
    params = ThermoParams()
    thickness = np.linspace(0.05, 0.40, n)
    concentration = np.linspace(0.3, 1.0, n)
    state = column_state(n, thickness, concentration)
    day = uniform_forcing(n, 5.0, wind_speed=5.0, shortwave=300.0, humidity=4.0e-3, cloud=0.3)
    night = replace(day, shortwave_down=np.zeros(n))
    steps = int(round(days * 86400.0 / dt))
    column = make_thermo(model, params, n)
    lowest = np.inf
    finite = True
    for i in range(steps):
        hour = (i * dt / 3600.0) % 24.0
        diag = column.step(state, day if 6.0 <= hour < 18.0 else night, dt)
        values = np.concatenate([state.mass, state.floe_thickness, state.concentration])
        finite &= bool(np.all(np.isfinite(values))) and np.isfinite(diag.budget_residual)
        lowest = min(lowest, float(values.min()))
    return thickness, concentration, state, lowest, finite


def budget_run(model: str, steps: int = 72, dt: float = 600.0, n: int = 64, seed: int = 3):
    """A mixed population (thin to thick ice, open water, cold to warm air, day and night,
    calm to windy) stepped ``steps`` times: (max relative residual, max relative mass
    mismatch, number of particles that melted out)."""
    rng = np.random.default_rng(seed)
    params = ThermoParams()
    state = column_state(n, rng.uniform(0.01, 0.6, n), rng.uniform(0.05, 1.0, n),
                         area=rng.uniform(1e6, 8e6, n))
    base = uniform_forcing(n, 0.0, humidity=2e-3)
    base = replace(base, air_temperature=rng.uniform(-20.0, 8.0, n), wind_speed=rng.uniform(0.0, 15.0, n),
                   specific_humidity=rng.uniform(2e-4, 5e-3, n), longwave_down=rng.uniform(150.0, 320.0, n))
    sunlit = rng.uniform(0.0, 600.0, n)
    column = make_thermo(model, params, n)
    worst_residual = 0.0
    worst_mass = 0.0
    for i in range(steps):
        forcing = replace(base, shortwave_down=sunlit if (i // 36) % 2 == 0 else np.zeros(n))
        mass_before = state.mass[state.alive].sum()
        diag = column.step(state, forcing, dt)
        state.alive[diag.melted_out] = False
        worst_residual = max(worst_residual, diag.budget_residual_relative)
        scale = max(abs(diag.mass_change), 1e-12 * mass_before)
        worst_mass = max(worst_mass, abs(diag.mass_change - diag.mass_change_from_latent) / scale)
    return worst_residual, worst_mass, int((~state.alive).sum())


STEFAN_TOLERANCE = 0.01    # relative, issue 3 (zero-layer: exact for a fixed surface temperature)
# Relative, multi-layer with c_i = 2100: Stefan's law neglects the heat the ice stores.
# Neumann's exact solution is thinner by about St/6 = 0.9% (Stefan number St = c_i dT / L
# = 0.053), and ice frozen at T_f releases rho_i (L - c_i T_f), 1% more than rho_i L
# (Bitz and Lipscomb 1999 enthalpy), about 0.5% in thickness: 2% bounds both.
STEFAN_TOLERANCE_LAYERS = 0.02
BUDGET_TOLERANCE = 1e-6    # relative residual per step, issue 3
MASS_TOLERANCE = 1e-9      # relative; mass and latent heat agree to rounding of sums over particles


@case("thermo-stefan")
def stefan_case(quick: bool) -> list[CaseResult]:
    dt = 3600.0 if quick else 600.0
    results = []
    for model, capacity, tolerance in (("zero-layer", 2100.0, STEFAN_TOLERANCE),
                                       ("multi-layer", 0.0, STEFAN_TOLERANCE),
                                       ("multi-layer", 2100.0, STEFAN_TOLERANCE_LAYERS)):
        thickness, stefan = stefan_limit(model, dt=dt, heat_capacity=capacity)
        label = model if model == "zero-layer" else f"{model} (c_i = {capacity:g})"
        results.append(CaseResult.check(
            "thermo-stefan", f"{label}: relative error against Stefan, 30 d at -10 C from 2 cm",
            (thickness - stefan) / stefan, tolerance, f"model {thickness:.4f} m, Stefan {stefan:.4f} m"))
    return results


@case("thermo-still-air")
def still_air_case(quick: bool) -> list[CaseResult]:
    dt = 1800.0 if quick else 600.0
    results = []
    for model in THERMO_MODELS:
        thickness, zubov, lebedev, stefan = still_air_growth(model, dt=dt)
        lower = max(zubov, lebedev)
        position = (thickness - lower) / (stefan - lower)
        results.append(CaseResult.check(
            "thermo-still-air", f"{model}: |position - 0.5| between the higher of Zubov and Lebedev (0) "
            "and Stefan (1), 96 h at -10 C",
            position - 0.5, 0.5, f"model {thickness:.4f} m, Zubov {zubov:.4f} m, Lebedev {lebedev:.4f} m, "
            f"Stefan {stefan:.4f} m, position {position:.3f}"))
    return results


@case("thermo-warm-sunny")
def warm_sunny_case(quick: bool) -> list[CaseResult]:
    days = 2.0 if quick else 4.0
    results = []
    for model in THERMO_MODELS:
        thickness, concentration, state, lowest, finite = warm_sunny_days(model, days=days)
        survivors = state.mass > 0.0
        not_thinner = int(np.sum(state.floe_thickness[survivors] >= thickness[survivors]))
        not_lower = int(np.sum(state.concentration[survivors] >= concentration[survivors]))
        bad = not_thinner + not_lower + (0 if finite else 1) + (1 if lowest < 0.0 else 0)
        results.append(CaseResult.check(
            "thermo-warm-sunny", f"{model}: particles not thinning or not losing concentration, "
            "negative or NaN values", bad, 0,
            f"{int(survivors.sum())} of {thickness.size} particles keep ice after {days:g} d; "
            f"minimum value {lowest:.3g}"))
    return results


@case("thermo-budget")
def budget_case(quick: bool) -> list[CaseResult]:
    steps = 36 if quick else 144
    results = []
    for model in THERMO_MODELS:
        residual, mass, melted = budget_run(model, steps=steps)
        results.append(CaseResult.check("thermo-budget", f"{model}: worst relative energy residual per step",
                                        residual, BUDGET_TOLERANCE, f"{melted} particles melted out"))
        results.append(CaseResult.check("thermo-budget", f"{model}: mass change against latent heat / L",
                                        mass, MASS_TOLERANCE))
    return results
