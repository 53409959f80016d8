"""Model, simulation and the run loop (after Oceananigans: model, simulation, writers).

- :class:`ForecastModel` holds the particle state and the physics: the dynamics model,
  the column thermodynamics (or None) and the environment that serves the forcing.
  ``step(iteration, dt, steps)`` advances one dynamics step of ``steps`` base steps
  (the adaptive step of forecast.timestep) and, at every ``thermo_every``-th base step,
  one thermodynamic step (which forecast.timestep may defer and then integrate in one
  longer step).
- :class:`Simulation` holds dt, the stop iteration, and the ordered writers with
  their schedules. ``run()`` is short: step, then write whatever is due.

One dynamics step (shared docs/architecture.md):
1. geographic positions of the particles by the inverse local projection
   (``LocalProjection.geographic``: for large particle sets pyproj's inverse tabulated
   and interpolated, within 1e-7 m), and ``state.lat`` for the Coriolis parameter;
2. wind and water velocity (east/north) from the environment at the middle of the
   step, t_n + dt/2 (the solver's centred convention, solver.model.DynamicsModel.step);
3. rotation of east/north vectors onto the projection's x/y axes:
   (u_x, v_y) = R(alpha) (u_east, v_north), alpha the direction of the image of the
   parallel (``LocalProjection.vector_rotation``; refreshed every thermo_every steps);
4. the dynamics step, then a check that every active particle is finite.
Around the solver (forecast.skips, recorded in run.json ``bookkeeping.skips``): the step
runs as free drift while the stress bound says internal stress cannot matter, a
viscous-plastic step whose mEVP solve ended unconverged is undone and redone with more
iterations, then as substeps, and after a solve redone at the fallback c~ the next steps
solve at that c~ directly for a while.
"""
from __future__ import annotations

import math
import re
import time as wallclock
from dataclasses import dataclass, field, fields, replace
from typing import Callable

import numpy as np
from numba import njit

from forecast.errors import Cancelled, UnstableConfiguration
from forecast.skips import (CHECK_EVERY_S, RelaxationHold, StepSplitter, StressBound, dynamic_records,
                            static_records)
from forecast.timestep import starts_at_multiple
from forecast.writers.base import IterationInterval, Snapshot, Writer
from solver.errors import SolverError
from solver.forcing import DynamicsForcing, ThermoForcing
from solver.small_sets import first_non_finite_alive
from solver.state import ParticleState
from solver.thermo.parameterise import humidity_from_dew_point

WIND = ("eastward_wind", "northward_wind")
AIR_TEMPERATURE = "air_temperature"
DEW_POINT = "dew_point_temperature"
SSH = "sea_surface_height_above_geoid"
SSH_OFFSET_M = 500.0  # m, half the centred-difference span for the sea-surface slope
CHECKED = ("x", "y", "u", "v", "mass", "floe_thickness")  # finite at active particles after each step
THERMO_MEMORY = ("surface_temperature", "layer_temperature")  # column-model arrays carried between steps
OPTIONAL_THERMO = {
    "specific_humidity": "specific_humidity",
    "surface_downwelling_shortwave_flux_in_air": "shortwave_down",
    "surface_downwelling_longwave_flux_in_air": "longwave_down",
    "cloud_area_fraction": "cloud_fraction",
}


def rotate(u_east, v_north, angle):
    """(u_x, v_y) = R(angle)(u_east, v_north): east/north onto projected axes."""
    c, s = np.cos(angle), np.sin(angle)
    return c * u_east - s * v_north, s * u_east + c * v_north


@njit(cache=True)
def _rotate_onto_axes(alive, cos, sin, east0, north0, east1, north1, east2, north2, out):
    """The dynamics forcing's three east/north pairs (east_p, north_p) rotated onto the
    projected axes and scattered to every particle slot: for the k-th alive particle i,

        out[2p, i] = cos_k east_p[k] - sin_k north_p[k]
        out[2p + 1, i] = sin_k east_p[k] + cos_k north_p[k]

    (:func:`rotate`: each term rounded as two products and a sum, as numpy rounds it,
    so the result is the same to the last bit), and 0 at retired slots. ``cos``, ``sin``,
    east_p, north_p: (n_alive,); out: (6, n)."""
    k = 0
    for i in range(alive.shape[0]):
        if alive[i]:
            c, s = cos[k], sin[k]
            out[0, i] = c * east0[k] - s * north0[k]
            out[1, i] = s * east0[k] + c * north0[k]
            out[2, i] = c * east1[k] - s * north1[k]
            out[3, i] = s * east1[k] + c * north1[k]
            out[4, i] = c * east2[k] - s * north2[k]
            out[5, i] = s * east2[k] + c * north2[k]
            k += 1
        else:
            for p in range(6):
                out[p, i] = 0.0


@njit(cache=True)
def _same_points(x, y, kept_x, kept_y):
    """True when (x, y) equal the kept (kept_x, kept_y) element for element (a NaN never
    equals: the positions are then computed again)."""
    n = x.shape[0]
    if kept_x.shape[0] != n or y.shape[0] != n or kept_y.shape[0] != n:
        return False
    for i in range(n):
        if not (x[i] == kept_x[i] and y[i] == kept_y[i]):
            return False
    return True


@dataclass
class Bookkeeping:
    """What the run did, for run.json: counts, budgets, solver statistics, warnings."""

    dynamics_steps: int = 0
    thermodynamic_steps: int = 0
    solver_iterations: int = 0
    max_solver_iterations: int = 0
    max_residual: float = 0.0
    max_cfl: float = 0.0
    melted_out: int = 0
    left_domain: int = 0
    initial_mass_kg: float = 0.0
    parameterised: list[str] = field(default_factory=list)
    warnings: dict[str, int] = field(default_factory=dict)
    #: what the run skipped or adapted, by name: status, reason and counts (forecast.skips)
    skips: dict[str, dict] = field(default_factory=dict)
    free_drift_steps: int = 0          # steps run as free drift by the stress bound
    rheology_steps: int = 0            # steps that ran the stress solver under the bound
    rheology_switches: int = 0
    stress_bound_max_m_s: float = 0.0
    free_drift_now: int = -1           # the bound's current verdict (-1: not evaluated yet)
    split_steps: int = 0               # steps redone as substeps after an unconverged mEVP solve
    split_unresolved: int = 0
    split_hold_left: int = 0           # steps still kept unsplit after an unresolved split (forecast.skips)
    split_skipped: int = 0             # steps above the limit kept unsplit in such a hold
    largest_split: int = 1
    substeps_run: int = 0
    discarded_iterations: int = 0      # mEVP iterations of the undone attempts
    mevp_active_particle_steps: int = 0    # particle-substeps iterated by mEVP
    mevp_inactive_particle_steps: int = 0  # particle-substeps its active set left at free drift
    fallback_solves: int = 0           # mEVP solves redone at the fallback c~ (accepted steps)
    fallback_discarded_iterations: int = 0  # iterations of their first attempts
    relaxation_hold_left: int = 0      # viscous-plastic steps still to solve at the fallback c~ (forecast.skips)
    relaxation_probe: int = 0          # 1: the next step tries the small c~ again after a hold
    held_steps: int = 0
    hold_starts: int = 0
    holds_ended_early: int = 0         # by a held solve that met the error bound before its cap
    hold_probes: int = 0
    hold_probes_redone: int = 0

    def warn(self, message: str) -> None:
        self.warnings[message] = self.warnings.get(message, 0) + 1

    def as_dict(self) -> dict:
        data = {f.name: getattr(self, f.name) for f in fields(self)}
        data["skips"] = {**self.skips, **dynamic_records(self)}
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "Bookkeeping":
        return cls(**data)


class ForecastModel:
    """Particle state plus the physics that moves it."""

    #: forecast.timestep.ThermoCoarsening when column steps may be deferred (timestep.attach)
    thermo_coarsening = None
    #: forecast.timestep.AdaptiveSteps of the simulation that steps this model (set by Simulation.run)
    time_stepper = None

    def __init__(self, state: ParticleState, projection, environment, dynamics, thermo, start: np.datetime64,
                 thermo_every: int, thermo_dt: float, fill_missing: Callable | None = None,
                 thermo_variables: tuple[str, ...] = (), ssh_tilt: bool = False,
                 free_dynamics=None, stress_bound: StressBound | None = None,
                 splitter: StepSplitter | None = None, relaxation_hold: RelaxationHold | None = None):
        self.state = state
        self.relaxation_hold = relaxation_hold
        self.free_dynamics = free_dynamics
        self.stress_bound = stress_bound if free_dynamics is not None else None
        self.splitter = splitter
        self.projection = projection
        self.environment = environment
        self.dynamics = dynamics
        self.thermo = thermo
        self.start = np.datetime64(start, "ms")
        self.thermo_every = thermo_every
        self.thermo_dt = thermo_dt
        self.fill_missing = fill_missing
        self.thermo_variables = thermo_variables
        self.ssh_tilt = ssh_tilt
        self.book = Bookkeeping(initial_mass_kg=float(np.sum(state.mass[state.alive])))
        if self.stress_bound is not None:
            self.book.skips["rheology_active_set"] = self.stress_bound.describe()
        if splitter is not None:
            self.book.skips["mevp_step_splitting"] = splitter.describe()
        if relaxation_hold is not None:
            self.book.skips["mevp_fallback_hold"] = relaxation_hold.describe()
        self._angle = None
        #: (x, y, lon, lat, angle or None) of the last positions computed (:meth:`positions`)
        self._where = None
        self._trig = None        # (angle array, alive mask or None when all alive, cos, sin)
        self._forcing_block = None   # (forcing, its (6, n) block, the block's rows) of dynamics_forcing
        self._saved: dict[str, np.ndarray] = {}
        self._save_pairs = None  # (name, state array, buffer) of the last _save_state
        self._before = None      # (fast?, concentration, floe thickness) before the step (_before_step)
        self._state_names = tuple(state.arrays())   # the state's array fields, in order

    # ------------------------------------------------------------- geography
    def positions(self, rotation: bool = False):
        """lon, lat (degrees) of every particle, and with ``rotation`` the east -> x angle
        there (lon, lat, angle; :meth:`rotation`), by ``LocalProjection.geographic`` (an
        interpolated table of the inverse projection for large particle sets).

        The result of the last call is kept with the positions it was computed at and
        given back while the particles have not moved (the thermodynamic step, the
        adaptive step's forcing bounds, the next dynamics step and the writers all ask at
        the same positions). The arrays given back are shared: callers must not write to
        them."""
        st = self.state
        x, y = st.x, st.y
        kept = self._where
        if kept is not None and (kept[4] is not None or not rotation) and self._unmoved(kept, x, y):
            return (kept[2], kept[3], kept[4]) if rotation else (kept[2], kept[3])
        found = self.projection.geographic(x, y, rotation)
        self._where = (np.array(x, copy=True), np.array(y, copy=True), found[0], found[1],
                       found[2] if rotation else None)
        return found

    @staticmethod
    def _unmoved(kept, x, y) -> bool:
        if (x.dtype == np.float64 and y.dtype == np.float64 and x.ndim == 1 and y.ndim == 1
                and kept[0].dtype == np.float64 and kept[1].dtype == np.float64):
            return _same_points(x, y, kept[0], kept[1])
        return bool(np.array_equal(x, kept[0]) and np.array_equal(y, kept[1]))

    def rotation(self, lon, lat):
        return self.projection.vector_rotation(lon, lat)

    def time_at(self, seconds: float) -> np.datetime64:
        return self.start + np.timedelta64(int(round(seconds * 1000.0)), "ms")

    # ------------------------------------------------------------- forcing
    def dynamics_forcing(self, when: np.datetime64, lon, lat, angle) -> DynamicsForcing:
        """Wind, water velocity and its time rate at the alive particles at ``when``,
        rotated from east/north onto the projected axes by ``angle`` (radians,
        :meth:`rotation`); zero at retired slots."""
        st = self.state
        alive = st.alive
        every = bool(alive.all())
        out = np.empty((6, st.n))
        sampler = getattr(self.environment, "wind_and_water", None)
        fused = sampler(when, lon, lat, alive) if sampler is not None else None   # one compiled pass where it applies
        if fused is not None:
            cos, sin = self._trigonometry(angle, alive, every)
            _rotate_onto_axes(alive, cos, sin, fused[0], fused[1], fused[2], fused[3], fused[4], fused[5], out)
        else:
            lon_a, lat_a = (lon, lat) if every else (lon[alive], lat[alive])
            wind = self.environment.sample(WIND, when, lon_a, lat_a)
            u_w, v_w, dudt, dvdt = self.environment.water_velocity(when, lon_a, lat_a)
            cos, sin = self._trigonometry(angle, alive, every)
            _rotate_onto_axes(alive, cos, sin, *(np.ascontiguousarray(np.ravel(a), dtype=np.float64) for a in
                                                 (wind[WIND[0]], wind[WIND[1]], u_w, v_w, dudt, dvdt)), out)
        rows = tuple(out)
        forcing = DynamicsForcing(*rows)
        self._forcing_block = (forcing, out, rows)
        if self.ssh_tilt:
            forcing.ssh_grad_x, forcing.ssh_grad_y = self.ssh_gradient(when)
        return forcing

    def _block_of(self, forcing: DynamicsForcing):
        """The (6, n) array whose rows are ``forcing``'s six arrays when ``dynamics_forcing``
        built it and they are still those rows (the solver then reads the block), else None."""
        kept = self._forcing_block
        if kept is None or kept[0] is not forcing:
            return None
        rows = kept[2]
        if (forcing.u_air is rows[0] and forcing.v_air is rows[1] and forcing.u_water is rows[2]
                and forcing.v_water is rows[3] and forcing.dudt_water is rows[4] and forcing.dvdt_water is rows[5]):
            return kept[1]
        return None

    def _trigonometry(self, angle, alive, every: bool):
        """cos and sin of ``angle`` at the alive particles, kept while the same angle array
        (refreshed every thermo_every steps) and the same particles come back."""
        kept = self._trig
        if kept is not None and kept[0] is angle and (kept[1] is None if every else
                                                      kept[1] is not None and np.array_equal(kept[1], alive)):
            return kept[2], kept[3]
        at = np.asarray(angle, np.float64) if every else np.asarray(angle, np.float64)[alive]
        cos, sin = np.cos(at), np.sin(at)
        self._trig = (angle, None if every else alive.copy(), cos, sin)
        return cos, sin

    def ssh_gradient(self, when: np.datetime64):
        """d(ssh)/dx, d(ssh)/dy (m/m) by centred differences over +-SSH_OFFSET_M in the projection."""
        st = self.state
        alive = st.alive
        grads = []
        for dx, dy in ((SSH_OFFSET_M, 0.0), (0.0, SSH_OFFSET_M)):
            plus = self.projection.geographic(st.x[alive] + dx, st.y[alive] + dy)
            minus = self.projection.geographic(st.x[alive] - dx, st.y[alive] - dy)
            high = self.environment.sample([SSH], when, *plus)[SSH]
            low = self.environment.sample([SSH], when, *minus)[SSH]
            full = np.zeros(st.n)
            full[alive] = (high - low) / (2.0 * SSH_OFFSET_M)
            grads.append(full)
        return grads[0], grads[1]

    def thermo_forcing(self, when: np.datetime64, lon, lat) -> ThermoForcing:
        alive = self.state.alive
        n = self.state.n
        names = (AIR_TEMPERATURE,) + WIND + tuple(self.thermo_variables)
        values = self.environment.sample(names, when, lon[alive], lat[alive])
        if DEW_POINT in values and "specific_humidity" not in values:
            values["specific_humidity"] = humidity_from_dew_point(values[DEW_POINT])

        def full(a, fill):
            out = np.full(n, fill)
            out[alive] = a
            return out

        speed = np.hypot(values[WIND[0]], values[WIND[1]])
        kwargs = {"air_temperature": full(values[AIR_TEMPERATURE], -1.6), "wind_speed": full(speed, 0.0)}
        for standard, attribute in OPTIONAL_THERMO.items():
            if standard in values:
                kwargs[attribute] = full(values[standard], 0.0)
        forcing = ThermoForcing(**kwargs)
        if self.fill_missing is not None:
            forcing, filled = self.fill_missing(forcing, lat, lon, np.datetime64(when, "s"))
            for name in filled:
                if name not in self.book.parameterised:
                    self.book.parameterised.append(name)
        return forcing

    # ------------------------------------------------------------- stepping
    def step(self, iteration: int, dt: float, steps: int = 1, output_due: bool = True) -> None:
        """Advance from base iteration ``iteration`` to ``iteration + steps`` in one
        dynamics step of ``steps * dt`` seconds (forecast.timestep: the adaptive step;
        ``dt`` is the base step), as free drift when the stress bound allows and split
        when mEVP did not converge (forecast.skips); then the thermodynamics when a
        thermodynamic time is reached, unless the coarsening defers it (never when
        ``output_due``: a writer is due at the new iteration)."""
        st = self.state
        steps = int(steps)
        dynamics = self.dynamics
        if self.stress_bound is not None and self.stress_bound.free_drift(st, iteration, self.book, steps):
            dynamics = self.free_dynamics
        splitter = self.splitter if dynamics is self.dynamics else None
        # after an unresolved split the step is kept whatever its residual: no state to keep for a redo
        split_held = splitter is not None and splitter.holding(self.book)
        saved = self._save_state() if splitter is not None and not split_held else None
        alive_before = st.alive.copy()
        stepper = self.time_stepper
        before = self._before_step(st) if stepper is not None else None
        start = iteration * dt
        end = iteration + steps
        span = steps * dt
        refresh = starts_at_multiple(iteration, steps, self.thermo_every)
        hold = self.relaxation_hold if dynamics is self.dynamics else None
        held = hold is not None and hold.holding(self.book)
        rheology = dynamics.rheology
        if held:
            dynamics.rheology = hold.held
        try:
            diag = self._advance(dynamics, iteration, start, span, refresh_angle=refresh)
            diags = [diag]
            if splitter is not None and splitter.needs_split(diag):
                if split_held:
                    self.book.split_skipped += 1
                    self.book.warn(f"mEVP ended above {splitter.residual_limit:g} m/s; the step was kept unsplit, "
                                   f"as the last split could not meet the limit (tried again after "
                                   f"{splitter.hold_steps} steps)")
                else:
                    diags = self._split(dynamics, splitter, iteration, start, span, saved, diag)
        finally:
            dynamics.rheology = rheology
        if hold is not None:
            hold.after(self.book, diags, held)
        for k, d in enumerate(diags):
            self._record_dynamics(d, alive_before if k == 0 else None)
        if stepper is not None:
            if before[0] is None:
                stepper.after(self.book, steps, len(diags), (before[1][alive_before], before[2][alive_before]),
                              (st.concentration[alive_before], st.floe_thickness[alive_before]))
            else:
                stepper.after_masked(self.book, steps, len(diags), alive_before, before[1], before[2],
                                     st.concentration, st.floe_thickness)
        self.check_finite(end, dt, "dynamics")
        if self.thermo is not None and end % self.thermo_every == 0:
            self._thermo_step(end, dt, output_due)
        self.book.dynamics_steps += 1

    def _thermo_step(self, end: int, dt: float, output_due: bool) -> None:
        """The column step at base iteration ``end``: of thermo_dt seconds, or of the
        pending time the coarsening gives (forecast.timestep; skipped when it defers)."""
        st = self.state
        coarsening = self.thermo_coarsening
        interval = self.thermo_dt if coarsening is None else coarsening.interval(self.book, output_due)
        if interval <= 0.0:
            return
        # with the rotation: the next dynamics step refreshes it at these positions
        lon, lat, _ = self.positions(rotation=True)
        tforcing = self.thermo_forcing(self.time_at(end * dt), lon, lat)
        alive_before = st.alive.copy()
        h_before = st.floe_thickness[alive_before].copy() if coarsening is not None else None
        surface = getattr(self.thermo, "surface_temperature", None)
        t_before = (np.array(surface, float)[alive_before] if coarsening is not None and surface is not None
                    and np.shape(surface) == alive_before.shape else None)
        try:
            tdiag = self.thermo.step(st, tforcing, interval)
        except SolverError as exc:
            raise UnstableConfiguration(f"thermodynamic step at {end * dt / 3600.0:.2f} h: {exc}") from None
        st.alive[np.asarray(tdiag.melted_out, np.int64)] = False
        self.book.melted_out += int(np.count_nonzero(alive_before & ~st.alive))
        self.book.thermodynamic_steps += 1
        for message in getattr(tdiag, "warnings", ()) or ():
            self.book.warn(str(message))
        self.check_finite(end, dt, "thermodynamics")
        if coarsening is not None:
            surface = getattr(self.thermo, "surface_temperature", None)
            t_after = (np.array(surface, float)[alive_before] if t_before is not None and surface is not None
                       else None)
            coarsening.measured(self.book, interval, h_before, st.floe_thickness[alive_before], t_before, t_after)

    def _before_step(self, st):
        """Concentration and floe thickness before a step, for the adaptive step's
        deformation rate: (True, copies) in buffers kept from step to step when the
        compiled comparison applies (float64 (n,) arrays, bool alive), else (None, copies)."""
        kept = self._before
        c, h = st.concentration, st.floe_thickness
        if kept is None or kept[1].shape != c.shape or kept[2].shape != h.shape or kept[1].dtype != c.dtype \
                or kept[2].dtype != h.dtype:
            fast = (c.dtype == np.float64 and h.dtype == np.float64 and c.ndim == 1 and h.shape == c.shape
                    and st.alive.dtype == np.bool_ and st.alive.shape == c.shape) or None
            kept = self._before = (fast, c.copy(), h.copy())
        else:
            np.copyto(kept[1], c)
            np.copyto(kept[2], h)
        return kept

    def _save_state(self) -> dict[str, np.ndarray]:
        """The state before a step the splitter may undo, copied into buffers kept from
        step to step (allocated again only when an array's shape or dtype changes)."""
        buffers = self._saved
        state = self.state
        pairs = self._save_pairs
        if pairs is not None and all(getattr(state, name) is values for name, values, _ in pairs):
            for _, values, kept in pairs:     # the same state arrays as last time: copy into their buffers
                np.copyto(kept, values)
            return buffers
        for name in self._state_names:
            values = getattr(state, name)
            kept = buffers.get(name)
            if kept is None or kept.shape != values.shape or kept.dtype != values.dtype:
                buffers[name] = values.copy()
            else:
                np.copyto(kept, values)
        self._save_pairs = tuple((name, getattr(state, name), buffers[name]) for name in self._state_names
                                 if isinstance(getattr(state, name), np.ndarray))
        if len(self._save_pairs) != len(self._state_names):
            self._save_pairs = None
        return buffers

    def _advance(self, dynamics, iteration: int, start: float, dt: float, refresh_angle: bool = False):
        """One solver step of dt seconds from model time ``start`` (s), forcing at its
        middle; the east/north -> x/y rotation is refreshed when asked (every
        thermo_every steps, as the particles drift)."""
        st = self.state
        if self._angle is None or refresh_angle:
            lon, lat, self._angle = self.positions(rotation=True)
        else:
            lon, lat = self.positions()
        st.lat[:] = lat
        forcing = self.dynamics_forcing(self.time_at(start + 0.5 * dt), lon, lat, self._angle)
        try:
            return dynamics.step(st, forcing, dt, block=self._block_of(forcing))
        except SolverError as exc:
            raise UnstableConfiguration(f"dynamics step {iteration + 1} at "
                                        f"{(start + dt) / 3600.0:.2f} h: {exc}") from None

    def _split(self, dynamics, splitter: StepSplitter, iteration: int, start: float, dt: float, saved, first):
        """Undo the step and redo it with ``splitter.iteration_factor`` times the mEVP
        iteration cap, then as 2, 4, ... substeps with that cap, until every solve ends
        under the limit (or the finest split is reached); the accepted diagnostics."""
        st = self.state
        book = self.book
        book.split_steps += 1
        book.discarded_iterations += int(getattr(first, "iterations", 0) or 0)
        rheology = dynamics.rheology
        dynamics.rheology = replace(rheology, max_iterations=int(rheology.max_iterations * splitter.iteration_factor))
        try:
            for level in range(0, splitter.max_splits + 1):
                for name, values in saved.items():
                    getattr(st, name)[...] = values
                parts = 2 ** level
                diags = [self._advance(dynamics, iteration, start + k * dt / parts, dt / parts) for k in range(parts)]
                book.substeps_run += parts
                book.largest_split = max(book.largest_split, parts)
                if not any(splitter.needs_split(d) for d in diags):
                    return diags
                if level < splitter.max_splits:
                    book.discarded_iterations += sum(int(getattr(d, "iterations", 0) or 0) for d in diags)
        finally:
            dynamics.rheology = rheology
        book.split_unresolved += 1
        book.split_hold_left = splitter.hold_steps
        book.warn(f"mEVP still ended above {splitter.residual_limit:g} m/s with {splitter.iteration_factor:g} times "
                  f"the iteration cap and {2 ** splitter.max_splits} substeps; the finest split was kept")
        return diags

    def _record_dynamics(self, diag, alive_before) -> None:
        book = self.book
        iterations = int(getattr(diag, "iterations", 0) or 0)
        book.solver_iterations += iterations
        book.max_solver_iterations = max(book.max_solver_iterations, iterations)
        residual = getattr(diag, "residual", None)
        if residual is not None and math.isfinite(residual):
            book.max_residual = max(book.max_residual, float(residual))
        book.mevp_active_particle_steps += int(getattr(diag, "mevp_active", 0) or 0)
        book.mevp_inactive_particle_steps += int(getattr(diag, "mevp_inactive", 0) or 0)
        book.fallback_solves += int(getattr(diag, "mevp_fallbacks", 0) or 0)
        book.fallback_discarded_iterations += int(getattr(diag, "mevp_fallback_iterations", 0) or 0)
        cfl = getattr(diag, "cfl", None)
        if cfl is not None and math.isfinite(cfl):
            book.max_cfl = max(book.max_cfl, float(cfl))
        for message in getattr(diag, "warnings", ()) or ():
            book.warn(str(message))
        if alive_before is not None:
            book.left_domain += int(np.count_nonzero(alive_before & ~self.state.alive))

    def check_finite(self, iteration: int, dt: float, stage: str) -> None:
        """Refuse to go on (and so to write NaN products) when an active particle is not finite."""
        st = self.state
        alive = st.alive
        arrays = tuple(getattr(st, name) for name in CHECKED)
        if alive.dtype == np.bool_ and all(a.dtype == np.float64 for a in arrays):
            if first_non_finite_alive(alive, arrays) < 0:   # one compiled pass when all is well
                return
        for name in CHECKED:
            values = getattr(st, name)[alive]
            if not np.all(np.isfinite(values)):
                bad = int(np.count_nonzero(~np.isfinite(values)))
                hours = iteration * dt / 3600.0
                raise UnstableConfiguration(
                    f"the {stage} step became unstable at {hours:.2f} h (iteration {iteration}): {bad} particle(s) "
                    f"have non-finite {name}; reduce numerics.dt_dynamics or use numerics.rheology_method = \"mevp\"")

    # ------------------------------------------------------------- writers' view
    def snapshot(self, iteration: int, dt: float) -> Snapshot:
        st = self.state
        lon, lat, angle = self.positions(rotation=True)
        u_east, v_north = rotate(st.u, st.v, -angle)
        return Snapshot(time=self.time_at(iteration * dt), iteration=iteration, lon=lon.copy(), lat=lat.copy(),
                        x=st.x.copy(),
                        y=st.y.copy(), u_east=u_east, v_north=v_north, mass=st.mass.copy(),
                        floe_thickness=st.floe_thickness.copy(), concentration=st.concentration.copy(),
                        smoothing_length=st.smoothing_length.copy(), alive=st.alive.copy())

    # ------------------------------------------------------------- checkpoints
    def checkpoint_arrays(self) -> dict[str, np.ndarray]:
        """Every array the next step depends on: the particle state, the column model's
        internal temperatures and what the dynamics model keeps between steps (its
        neighbour lists and refresh schedule when it reuses lists; nothing otherwise)."""
        arrays = {f"state.{k}": v for k, v in self.state.arrays().items()}
        for name in THERMO_MEMORY:
            value = getattr(self.thermo, name, None) if self.thermo is not None else None
            if value is not None:
                arrays[f"thermo.{name}"] = value
        if self._angle is not None:
            arrays["model.rotation_angle"] = self._angle
        arrays.update({f"dynamics.{k}": v for k, v in self.dynamics.checkpoint_arrays().items()})
        return arrays

    def restore_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        for name in self.state.arrays():
            getattr(self.state, name)[...] = arrays[f"state.{name}"]
        for name in THERMO_MEMORY:
            key = f"thermo.{name}"
            if key in arrays and self.thermo is not None:
                setattr(self.thermo, name, np.array(arrays[key], dtype=np.float64))
        angle = arrays.get("model.rotation_angle")
        self._angle = None if angle is None else np.array(angle, dtype=np.float64)
        self.dynamics.restore_arrays(self.state, {k[len("dynamics."):]: v for k, v in arrays.items()
                                                  if k.startswith("dynamics.")})


class Simulation:
    """dt, stop iteration and writers; ``run`` steps the model and writes what is due."""

    #: forecast.timestep.AdaptiveSteps when the dynamics step adapts (timestep.attach); None: fixed dt
    time_stepper = None

    def __init__(self, model: ForecastModel, dt: float, stop_iteration: int,
                 writers: list[Writer] | None = None):
        self.model = model
        self.dt = float(dt)
        self.stop_iteration = int(stop_iteration)
        self.writers: list[Writer] = list(writers or [])
        self.iteration = 0
        self.wall_seconds = 0.0
        self._snapshot: Snapshot | None = None

    def snapshot(self) -> Snapshot:
        """The model as writers see it now (computed once per iteration)."""
        if self._snapshot is None or self._snapshot.iteration != self.iteration:
            self._snapshot = self.model.snapshot(self.iteration, self.dt)
        return self._snapshot

    def checkpoint_state(self) -> tuple[dict[str, np.ndarray], dict]:
        return self.model.checkpoint_arrays(), {"book": self.model.book.as_dict(), "iteration": self.iteration}

    def restore(self, iteration: int, arrays: dict[str, np.ndarray], bookkeeping: dict) -> None:
        self.model.restore_arrays(arrays)
        self.model.book = Bookkeeping.from_dict(bookkeeping["book"])
        self.iteration = iteration
        self._snapshot = None

    def _write_due(self) -> None:
        for writer in self.writers:
            if writer.schedule.due(self.iteration, self.stop_iteration):
                writer.write(self)

    def run(self, progress: Callable[[int, int], None] | None = None, cancel: Callable[[], bool] | None = None,
            fresh: bool = True) -> None:
        """Step to the stop iteration. ``fresh``: initialise the writers and write iteration 0."""
        if fresh:
            for writer in self.writers:
                writer.initialise(self)
            self._write_due()
        started = wallclock.perf_counter()
        stepper = self.time_stepper
        self.model.time_stepper = stepper
        while self.iteration < self.stop_iteration:
            if cancel is not None and cancel():
                raise Cancelled(f"cancelled at iteration {self.iteration} of {self.stop_iteration}")
            steps = 1 if stepper is None else stepper.choose(self.model, self.iteration, self._room())
            end = self.iteration + steps
            due = end == self.stop_iteration or any(w.schedule.due(end, self.stop_iteration) for w in self.writers)
            self.model.step(self.iteration, self.dt, steps, output_due=due)
            self.iteration = end
            self._write_due()
            if progress is not None:
                progress(self.iteration, self.stop_iteration)
        self.wall_seconds += wallclock.perf_counter() - started

    def _room(self) -> int:
        """Base steps from the current iteration to the next write, thermodynamic time or the end."""
        it = self.iteration
        marks = [self.stop_iteration]
        for writer in self.writers:
            every = writer.schedule.steps
            marks.append((it // every + 1) * every)
        if self.model.thermo is not None:
            every = self.model.thermo_every
            marks.append((it // every + 1) * every)
        return max(1, min(marks) - it)

    def close(self) -> None:
        for writer in self.writers:
            writer.close(self)


def stress_solver(rheology: str, numerics):
    """The solver rheology of a scene's ``physics.rheology`` and ``[numerics]`` (a
    forecast.scene.Numerics): free drift, or viscous-plastic with the method, stopping rule,
    bounds, iteration cap and relaxation c~ the numerics give. Raises ValueError for a
    combination the solver refuses."""
    from solver.rheology import make_rheology

    if rheology == "free-drift":
        return make_rheology("free-drift")
    num = numerics
    return make_rheology("viscous-plastic", method=num.rheology_method, tolerance=num.mevp_tolerance,
                         max_iterations=num.mevp_max_iterations, evp_subcycles=num.evp_subcycles,
                         stopping=num.mevp_stopping, error_tolerance=num.mevp_error_bound(),
                         alpha_scale=num.mevp_relaxation())


def build_model(scene, inputs, state: ParticleState) -> ForecastModel:
    """The dynamics model, column model and environment of ``scene`` around ``state``.

    Maps the scene's [physics] and [numerics] onto solver.params.IceParams, the rheology
    registry and solver.thermo; a setting the solver refuses is a SceneError naming it.
    """
    from forecast.errors import SceneError
    from forecast.scene import applied_turning_angle
    from solver.errors import SolverError
    from solver.model import DynamicsModel
    from solver.params import IceParams
    from solver.rheology import make_rheology
    from solver.thermo import ThermoParams, make_thermo
    from solver.thermo.parameterise import fill_missing

    phys, num = scene.physics, scene.numerics
    try:
        params = IceParams(
            ice_density=phys.ice_density, air_density=phys.air_density, water_density=phys.water_density,
            air_drag=phys.air_drag, water_drag=phys.water_drag, water_turning_angle_deg=applied_turning_angle(scene),
            ice_strength=phys.ice_strength, strength_concentration_exponent=phys.strength_concentration_exponent,
            ellipse_ratio=phys.ellipse_ratio, delta_min=phys.minimum_deformation,
            replacement_pressure=phys.replacement_pressure, tilt=phys.tilt,
            earth_rotation=IceParams.earth_rotation if phys.coriolis else 0.0)
    except ValueError as exc:
        raise SceneError("physics", str(exc)) from None
    try:
        rheology = stress_solver(phys.rheology, num)
    except ValueError as exc:
        raise SceneError("numerics", str(exc)) from None
    dynamics = DynamicsModel(params, rheology, kernel=num.kernel, gradient_correction=num.gradient_correction,
                             land=inputs.land, open_boundary=inputs.open_boundary)
    try:
        dynamics.initialise(state)
    except SolverError as exc:
        raise UnstableConfiguration(f"the seeded particles cannot be initialised: {exc}") from None
    free_dynamics = stress_bound = splitter = None
    if phys.rheology != "free-drift" and num.free_drift_below_m_s > 0:
        free_dynamics = DynamicsModel(params, make_rheology("free-drift"), kernel=num.kernel,
                                      gradient_correction=num.gradient_correction, land=inputs.land,
                                      open_boundary=inputs.open_boundary)
        free_dynamics.initialise(state)
        stress_bound = StressBound(params, num.free_drift_below_m_s,
                                   max(1, int(round(CHECK_EVERY_S / num.dt_dynamics))))
    if phys.rheology != "free-drift" and num.rheology_method == "mevp" and num.mevp_adapt_residual > 0 \
            and num.max_step_splits > 0:
        splitter = StepSplitter(max(num.mevp_adapt_residual, num.mevp_tolerance), num.max_step_splits)
    thermo = None
    if phys.thermodynamics:
        thermo_params = ThermoParams(ice_density=phys.ice_density, air_density=phys.air_density,
                                     ocean_heat_flux=phys.ocean_heat_flux)
        thermo = make_thermo(num.thermodynamics_model, thermo_params, state.n)
    if inputs.open_boundary is not None and hasattr(inputs.projection, "expect_extent"):
        inputs.projection.expect_extent(inputs.open_boundary)   # the particles stay inside it
    start = np.datetime64(scene.start.replace(tzinfo=None), "ms")
    every = int(round(num.dt_thermodynamics / num.dt_dynamics))
    model = ForecastModel(state, inputs.projection, inputs.environment, dynamics, thermo, start, every,
                         num.dt_thermodynamics, fill_missing if thermo is not None else None,
                         inputs.thermo_variables, ssh_tilt=phys.tilt == "ssh", free_dynamics=free_dynamics,
                         stress_bound=stress_bound, splitter=splitter,
                         relaxation_hold=RelaxationHold.for_rheology(rheology, num.mevp_fallback_hold))
    model.book.skips.update(static_records(scene, inputs, dynamics))
    return model


#: a number standing alone in a warning (not part of a name such as "JZ20-2"): the slots
#: that :func:`warning_summary` merges into ranges
_NUMBER = re.compile(r"(?<![\w.-])-?\d+(?:\.\d+)?(?:e[-+]?\d+)?(?![\w.])")
#: a warning that comes in more than this many variants differing only in their numbers is
#: given as one line with the range of each number; fewer variants are listed one by one
MERGE_VARIANTS = 3


def warning_summary(book: Bookkeeping) -> list[str]:
    """Warnings with their counts, most frequent first.

    Messages that differ only in their numbers ("mEVP stopped at 500 iterations with error
    estimate 0.00108 m/s above ...", one variant per estimate) are merged into one line
    when there are more than :data:`MERGE_VARIANTS` of them: each number that varies is
    given as "lowest to highest", with the total count. A long storm run otherwise prints
    a thousand lines of one warning."""
    groups: dict[str, list[tuple[str, int]]] = {}
    for message, count in book.warnings.items():
        groups.setdefault(_NUMBER.sub("\0", message), []).append((message, count))   # NUL: never in a message
    lines: list[tuple[int, str]] = []
    for template, variants in groups.items():
        if len(variants) <= MERGE_VARIANTS:
            lines += [(count, message) for message, count in variants]
            continue
        tokens = [_NUMBER.findall(message) for message, _ in variants]
        parts = template.split("\0")
        merged = parts[0]
        for slot, tail in enumerate(parts[1:]):
            values = sorted({t[slot] for t in tokens}, key=float)
            merged += values[0] if len(values) == 1 else f"{values[0]} to {values[-1]}"
            merged += tail
        lines.append((sum(count for _, count in variants), merged))
    lines.sort(key=lambda item: -item[0])       # stable: equal counts keep their first-seen order
    return [f"{message} (x{count})" if count > 1 else message for count, message in lines]


__all__ = ["ForecastModel", "Simulation", "Bookkeeping", "IterationInterval", "rotate", "warning_summary"]
