"""The column-model interface shared by the zero-layer and multi-layer models.

Consistency with SPH (shared PHYSICS.md section 1): a particle stands for the area
a_k = m_k / M_k (M_k = state.mass_density, or the caller's ``cell_area``), holding ice
of concentration A_k and floe thickness h_k, so its ice volume is m_k / rho_i = A_k h_k a_k.
A step computes A' and h' and sets
    state.floe_thickness = h',  state.mass = rho_i A' h' a_k,
and, so that a further column step without an SPH summation in between sees the same
area, state.concentration = A', state.mean_thickness = A' h', state.mass_density =
rho_i A' h'. The next SPH summation replaces these derived fields and gives A' back.
Ice that is gone gets mass 0 and is listed in ``ThermoDiagnostics.melted_out``; the
caller retires those particles. Particles with alive False are not touched.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from solver.errors import StateError, UnstableError
from solver.forcing import ThermoForcing
from solver.state import ParticleState

from .diagnostics import ThermoDiagnostics
from .outputs import (N_OUTPUTS, O_CONCENTRATION, O_CONDUCTIVE, O_LATENT, O_LONGWAVE,
                      O_MEAN_THICKNESS, O_NEW_ICE, O_OCEAN, O_PRESCRIBED, O_SENSIBLE,
                      O_SHORTWAVE, O_STORAGE, O_SURFACE_T, O_THICKNESS, O_TO_OCEAN,
                      O_UNCONVERGED)
from .params import ThermoParams

REQUIRED_FORCING = ("air_temperature", "wind_speed", "specific_humidity", "shortwave_down",
                    "longwave_down")
PARALLEL_THRESHOLD = 512  # particles; below this the serial kernel avoids the thread start-up
LONG_STEP = 21600.0  # s; beyond this the lagged albedo and explicit layer thickness lose accuracy
BUDGET_WARNING = 1e-6  # relative energy residual above which a step warns (issue 3 closure)
MASS_CONSISTENCY = 1e-9  # relative; m_k against rho_i A_k h_k a_k, rounding of M_k = rho_i A_k h_k


def _as_column(value, n: int) -> np.ndarray:
    """``value`` as a contiguous float64 (n,) array, read-only (a view of the caller's
    array, as np.broadcast_to gives it; the same view without numpy's broadcasting
    machinery when it is one already)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (n,) \
            and value.flags.c_contiguous:
        view = value.view()
        view.flags.writeable = False
        return view
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)))


@njit(cache=True)
def _forcing_clean(alive, air, wind, humidity, shortwave, longwave):
    """True when the five forcing arrays are finite at every alive particle and the wind
    speed and shortwave flux are >= 0 there (the checks of ColumnModel._forcing_arrays)."""
    for k in range(alive.shape[0]):
        if alive[k]:
            if not (math.isfinite(air[k]) and math.isfinite(wind[k]) and math.isfinite(humidity[k])
                    and math.isfinite(shortwave[k]) and math.isfinite(longwave[k])):
                return False
            if wind[k] < 0.0 or shortwave[k] < 0.0:
                return False
    return True


class ColumnModel:
    """Base of the column models: validation, particle areas, state update, budget."""

    name = "column"

    def __init__(self, params: ThermoParams, n_particles: int | None = None):
        if not isinstance(params, ThermoParams):
            raise TypeError(f"params must be a ThermoParams, got {type(params).__name__}")
        self.params = params
        self.packed = params.packed()
        self.n_particles = None
        self.surface_temperature = None   # degC per particle, NaN until first stepped
        if n_particles is not None:
            self._allocate(int(n_particles))

    def _allocate(self, n: int) -> None:
        if n < 0:
            raise ValueError(f"n_particles must be >= 0, got {n}")
        self.n_particles = n
        self.surface_temperature = np.full(n, np.nan)

    def _kernel(self, active, concentration, thickness, forcing, dt, out) -> None:
        raise NotImplementedError

    def step(self, state: ParticleState, forcing: ThermoForcing, dt: float,
             cell_area: np.ndarray | None = None) -> ThermoDiagnostics:
        """Advance the ice of every alive particle by dt seconds (see the module docstring).

        forcing must be complete (``solver.thermo.parameterise.fill_missing`` fills the
        optional inputs). Raises StateError for NaN or mis-sized inputs, naming them.
        """
        if self.n_particles is None:
            self._allocate(state.n)
        if state.n != self.n_particles:
            raise StateError(f"thermodynamics was built for {self.n_particles} particles, "
                             f"the state has {state.n}")
        if not (np.isfinite(dt) and dt > 0.0):
            raise StateError(f"thermodynamic time step must be a finite number > 0 s, got {dt!r}")
        arrays = self._forcing_arrays(forcing, state)
        active = state.alive & (state.mass > 0.0)
        area = self._particle_area(state, cell_area, active)
        concentration = np.clip(np.where(active, state.concentration, 0.0), 0.0, 1.0)
        thickness = np.where(active, state.floe_thickness, 0.0)
        old_mean = concentration * thickness
        warnings: list[str] = []
        if dt > LONG_STEP:
            warnings.append(f"thermodynamic step {dt:g} s is longer than {LONG_STEP:g} s: the schemes stay "
                            "bounded but the albedo lag and layer thickness lose accuracy")
        implied_mass = self.params.ice_density * old_mean * area
        mismatch = np.abs(implied_mass - state.mass) > MASS_CONSISTENCY * np.maximum(state.mass, 1e-300)
        mismatch &= active
        if mismatch.any():
            warnings.append(f"{int(mismatch.sum())} particles: mass differs from rho_i*A*h*area "
                            f"(first index {int(np.flatnonzero(mismatch)[0])}); the step keeps "
                            "A*h*area and the mass change includes the difference")
        out = np.empty((state.n, N_OUTPUTS))
        self._kernel(active, concentration, thickness, arrays, float(dt), out)
        result = out[active][:, (O_CONCENTRATION, O_THICKNESS, O_MEAN_THICKNESS)]
        bad = ~np.isfinite(result).all(axis=1) | (result < 0.0).any(axis=1)
        if bad.any():
            first = int(np.flatnonzero(active)[np.flatnonzero(bad)[0]])
            raise UnstableError(f"{self.name} column step of {dt:g} s gave non-finite or negative ice at "
                                f"{int(bad.sum())} particles (first index {first}); state left unchanged")
        diagnostics = self._apply(state, active, area, old_mean, out, float(dt), warnings)
        if diagnostics.budget_residual_relative > BUDGET_WARNING:
            diagnostics.warnings.append(f"energy budget residual {diagnostics.budget_residual_relative:.2e} "
                                        f"of the fluxes exceeds {BUDGET_WARNING:g}")
        return diagnostics

    def _forcing_arrays(self, forcing: ThermoForcing, state: ParticleState) -> dict:
        arrays = {}
        alive = state.alive
        n = state.n
        for name in REQUIRED_FORCING:
            value = getattr(forcing, name)
            if value is None:
                raise StateError(f"ThermoForcing.{name} is missing: fill it with "
                                 "solver.thermo.parameterise.fill_missing first")
            arrays[name] = _as_column(value, n)
        if alive.dtype == np.bool_ and alive.shape == (n,) and _forcing_clean(
                alive, arrays["air_temperature"], arrays["wind_speed"], arrays["specific_humidity"],
                arrays["shortwave_down"], arrays["longwave_down"]):
            return arrays      # one compiled pass found every value finite and the two >= 0 at alive particles
        for name in REQUIRED_FORCING:
            bad = alive & ~np.isfinite(arrays[name])
            if bad.any():
                raise StateError(f"ThermoForcing.{name} is not finite at {int(bad.sum())} alive "
                                 f"particles (first index {int(np.flatnonzero(bad)[0])})")
        if (arrays["wind_speed"][alive] < 0.0).any() or (arrays["shortwave_down"][alive] < 0.0).any():
            raise StateError("ThermoForcing.wind_speed and shortwave_down must be >= 0")
        return arrays

    def _particle_area(self, state: ParticleState, cell_area, active) -> np.ndarray:
        if cell_area is not None:
            area = np.broadcast_to(np.asarray(cell_area, dtype=np.float64), (state.n,)).copy()
            source = "cell_area"
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                area = state.mass / state.mass_density
            source = "state.mass / state.mass_density"
        for name, values in (("state.concentration", state.concentration),
                             ("state.floe_thickness", state.floe_thickness), (source, area)):
            bad = active & ~(np.isfinite(values) & (values > 0.0))
            if bad.any():
                raise StateError(f"{name} must be finite and > 0 for particles with ice; "
                                 f"{int(bad.sum())} are not (first index {int(np.flatnonzero(bad)[0])}); "
                                 "run the SPH density summation before the column step")
        return np.where(active, area, 0.0)

    def _apply(self, state, active, area, old_mean, out, dt, warnings) -> ThermoDiagnostics:
        p = self.params
        new_mean = out[:, O_MEAN_THICKNESS]
        new_mass = p.ice_density * new_mean * area
        mass_change = float(np.sum((new_mass - state.mass)[active]))
        volume_change = float(np.sum(((new_mean - old_mean) * area)[active]))
        totals = {name: float(np.dot(out[:, column], area)) for name, column in (
            ("shortwave", O_SHORTWAVE), ("longwave", O_LONGWAVE), ("sensible", O_SENSIBLE),
            ("latent", O_LATENT), ("ocean", O_OCEAN), ("prescribed_surface", O_PRESCRIBED),
            ("conductive", O_CONDUCTIVE), ("sensible_storage", O_STORAGE),
            ("heat_to_ocean", O_TO_OCEAN), ("new_ice_volume", O_NEW_ICE))}
        phase_change = -p.latent_heat * p.ice_density * volume_change
        external = sum(totals[k] for k in ("shortwave", "longwave", "sensible", "latent", "ocean",
                                           "prescribed_surface"))
        residual = external - phase_change - totals["sensible_storage"] - totals["heat_to_ocean"]
        scale = sum(abs(totals[k]) for k in ("shortwave", "longwave", "sensible", "latent", "ocean",
                                             "prescribed_surface", "sensible_storage", "heat_to_ocean"))
        scale += abs(phase_change)
        relative = abs(residual) / scale if scale > 0.0 else 0.0

        index = np.flatnonzero(active)
        state.floe_thickness[index] = out[index, O_THICKNESS]
        state.concentration[index] = out[index, O_CONCENTRATION]
        state.mean_thickness[index] = new_mean[index]
        state.mass_density[index] = p.ice_density * new_mean[index]
        state.mass[index] = new_mass[index]
        gone = np.flatnonzero(state.alive & (state.mass <= 0.0))

        unconverged = int(out[:, O_UNCONVERGED].sum())
        if unconverged:
            warnings.append(f"surface temperature did not converge at {unconverged} particles "
                            f"in {p.max_iterations} iterations")
        surface = out[index, O_SURFACE_T]
        surface = surface[np.isfinite(surface)]
        stats = (float(surface.min()), float(surface.mean()), float(surface.max())) if surface.size \
            else (np.nan, np.nan, np.nan)
        return ThermoDiagnostics(
            dt=dt, phase_change=phase_change, budget_residual=residual,
            budget_residual_relative=relative, mass_change=mass_change,
            mass_change_from_latent=-phase_change / p.latent_heat, volume_change=volume_change,
            surface_temperature_min=stats[0], surface_temperature_mean=stats[1],
            surface_temperature_max=stats[2], n_active=int(index.size), melted_out=gone,
            warnings=warnings, **totals)
