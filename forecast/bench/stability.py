"""Benchmark ``icedrift bench stability``: the numerical stability matrix (issue 7 section 2).

Each cell is a square patch of SPH particles (2 km spacing, the seed's) driven by a
uniform wind along +x and an M2 tidal current along x, with tilt from currents,
Coriolis at 40 N and the seed's viscous-plastic parameters. It runs the product's
default configuration: a scene whose [physics] and [numerics] are the defaults of
forecast.scene (only dt, and where a cell says so the rheology method or the gradient
correction, are set; thermodynamics off, this is a dynamics matrix), built by
forecast.simulation.build_model and stepped by ForecastModel.step, so the scene-level
free-drift skip and the mEVP non-convergence adaptation of forecast/skips.py act as in
a forecast. The forcing comes from an analytic environment (:class:`PatchEnvironment`)
through the scene's local projection centred at 0 E, 40 N. The matrix crosses:
    dt 10..3600 s, wind 0..40 m/s, floe thickness 0.01..5 m, concentration 0.01..1,
    tidal current 0..2 m/s, random particle disorder (positions jittered by up to
    0.45 spacing), ice driven against a coast (a land raster east of the patch),
    and 30-day runs.
For every cell it records: whether the solver refused the configuration (and its
message), NaN/Inf in the state, the maximum ice speed against a physical bound, the
kinetic-energy growth (the largest KE of the patch over 0.5 m_total U_bound^2, with
U_bound the speed bound below: a blow-up exceeds 1, a bounded run stays below),
the relative mass drift, the last mEVP residual (m/s), the iterations, the solver's
CFL substeps, the steps the forecast ran as free drift or redid (forecast/skips.py),
and the warnings. Where the wind blows over still open water long enough (ten
spin-up times, :func:`steady_free_drift`), the mean speed at the end is compared with
the steady free-drift speed: a uniform patch reaches it with or without internal
stress, so falling short means a step that does not converge. A group of cells
repeats the compact-ice crossing with the gradient correction off (the solver class's
own default).

Cells, their results and how they are built: forecast.bench.stability_cells.

The physical speed bound is |U_tide| + 1.5 sqrt(rho_a C_a / (rho_w C_w)) |U_a| + 0.1 m/s:
free drift without Coriolis is sqrt(rho_a C_a / (rho_w C_w)) |U_a| = 1.66 % of the wind
(PHYSICS.md section 5 case 1); the factor 1.5 and 0.1 m/s allow for the transient when
the wind starts on ice at rest (ice in a current moves with the current).

The plain explicit VP of the seed is shown separately (:func:`explicit_growth`, at solver
level, since a scene cannot switch the explicit step's guard off): a small
perturbation of ice at rest decays below its stability limit and grows by orders of
magnitude above it, and the default guard refuses the explicit method above
dt_c = M l^2 / (c zeta_max (1 + e^-2)) (solver.rheology.viscous_plastic).
"""
from __future__ import annotations

import json
import os
import re
import time
from dataclasses import asdict, replace

import numpy as np

from forecast.errors import UnstableConfiguration
from solver.errors import SolverError, UnstableError
from solver.forcing import DynamicsForcing

from . import benchmark
from .stability_cells import (DEFAULTS, Cell, CellResult, build_cell, build_forecast_cell, cell_scene, speed_bound,
                              steady_free_drift, tidal_forcing)

PROGRESS = os.environ.get("ICEDRIFT_BENCH_PROGRESS")  # optional JSON-lines file, one row per finished cell


SUBSTEPS = re.compile(r"split into (\d+) substeps")


def run_cell(cell: Cell) -> CellResult:
    """Step ``cell`` to its end (or to the refusal) and measure it: the forecast model
    (ForecastModel.step, the product's path), or the solver's when the explicit guard is off."""
    if not cell.check_stability:
        return _run_solver_cell(cell)
    result = CellResult(cell.label(), "ok", speed_bound=speed_bound(cell))
    steady, spin_up = steady_free_drift(cell)
    # only uniform wind over still open water has that steady state; ten spin-up times
    # leave tanh(10) = 1 - 4e-9 of it
    if not (cell.tide or cell.coast) and steady > 0 and cell.hours * 3600.0 >= 10.0 * spin_up:
        result.free_drift_speed = steady
    start = time.perf_counter()
    try:
        state, model = build_forecast_cell(cell)
    except (SolverError, UnstableConfiguration) as exc:
        return replace(result, outcome="refused", message=str(exc))
    mass0 = float(state.mass[state.alive].sum())
    steps = max(1, int(round(cell.hours * 3600.0 / cell.dt)))
    ke_max = 0.0
    book = model.book
    for n in range(steps):
        rheology_before = book.rheology_steps
        book.max_residual = 0.0  # so that it holds this step's largest solve residual (substeps, splits)
        try:
            model.step(n, float(cell.dt))
        except UnstableConfiguration as exc:
            _stopped(result, state, str(exc), n)
            break
        result.steps = n + 1
        ran_rheology = model.stress_bound is None or book.rheology_steps > rheology_before
        history = model.dynamics.last_residual_history
        # the free-drift skip's steps run no mEVP (their residual is the drag solve's)
        result.final_residual = float(history[-1]) if ran_rheology and history.size else 0.0
        if ran_rheology:
            result.max_residual = max(result.max_residual, book.max_residual)
        alive = state.alive
        speed2 = state.u[alive] ** 2 + state.v[alive] ** 2
        result.max_speed = max(result.max_speed, float(np.sqrt(np.max(speed2, initial=0.0))))
        ke_max = max(ke_max, 0.5 * float(np.sum(state.mass[alive] * speed2)))
    result.max_iterations = book.max_solver_iterations
    result.free_drift_steps = book.free_drift_steps
    result.redone_steps = book.split_steps
    result.largest_split = book.largest_split
    result.unresolved_splits = book.split_unresolved
    for message in book.warnings:
        found = SUBSTEPS.search(message)
        if found:
            result.max_substeps = max(result.max_substeps, int(found.group(1)))
    result.warnings = sorted({_generic(w) for w in book.warnings})
    return _finish(result, state, mass0, ke_max, start)


def _stopped(result: CellResult, state, message: str, n: int) -> None:
    finite = bool(np.all(np.isfinite(state.u)) and np.all(np.isfinite(state.v)))
    blew = "non-finite" in message or "diverged" in message
    result.outcome = "blew-up" if blew else "refused"
    result.finite = finite and not blew
    result.message = message
    result.steps = n


def _finish(result: CellResult, state, mass0: float, ke_max: float, start: float) -> CellResult:
    alive = state.alive
    arrays_finite = all(bool(np.all(np.isfinite(getattr(state, name)[alive])))
                        for name in ("x", "y", "u", "v", "mass", "floe_thickness", "concentration"))
    result.finite = result.finite and arrays_finite
    if result.outcome == "ok" and not arrays_finite:
        result.outcome = "blew-up"
    if result.outcome == "ok" and alive.any():
        result.final_speed = float(np.mean(np.hypot(state.u[alive], state.v[alive])))
    if result.outcome == "ok":
        result.ke_growth = ke_max / (0.5 * mass0 * result.speed_bound ** 2)
        result.mass_drift = abs(float(state.mass[alive].sum()) / mass0 - 1.0)
    result.wall_s = time.perf_counter() - start
    return result


def _run_solver_cell(cell: Cell) -> CellResult:
    """``cell`` stepped by the solver's DynamicsModel directly (the explicit VP with its guard off)."""
    result = CellResult(cell.label(), "ok", speed_bound=speed_bound(cell))
    start = time.perf_counter()
    state, model = build_cell(cell)
    mass0 = float(state.mass[state.alive].sum())
    steps = max(1, int(round(cell.hours * 3600.0 / cell.dt)))
    ke_max = 0.0
    warnings: set[str] = set()
    for n in range(steps):
        forcing = tidal_forcing(state.n, cell.wind, cell.tide, (n + 0.5) * cell.dt)
        try:
            diag = model.step(state, forcing, float(cell.dt))
        except UnstableError as exc:
            _stopped(result, state, str(exc), n)
            break
        result.steps = n + 1
        result.max_iterations = max(result.max_iterations, diag.iterations)
        result.max_substeps = max(result.max_substeps, diag.substeps)
        result.final_residual = float(diag.residual)
        result.max_residual = max(result.max_residual, float(diag.residual))
        warnings.update(_generic(w) for w in diag.warnings)
        alive = state.alive
        result.max_speed = max(result.max_speed, float(np.max(np.hypot(state.u[alive], state.v[alive]), initial=0.0)))
        ke_max = max(ke_max, diag.kinetic_energy)
    result.warnings = sorted(warnings)
    return _finish(result, state, mass0, ke_max, start)


def _generic(message: str) -> str:
    """A warning with its numbers dropped, so that one kind counts once."""
    words = [w for w in message.split() if not any(ch.isdigit() for ch in w)]
    return " ".join(words)


def explicit_limit(cell: Cell) -> float:
    """The plain explicit VP step's stability limit (s) for the patch of ``cell``."""
    state, model = build_cell(replace(cell, method="explicit"))
    work = model._prepare(state)
    return model.rheology.stable_explicit_dt(work, model.params)


def matrix(quick: bool) -> list[Cell]:
    """The matrix. The crossing of dt, wind, thickness and concentration runs 100 steps
    per cell (quick: 40) up to 24 h; the tide, disorder and coast cells run 300 steps up
    to 24 h (quick: 100 steps up to 6 h); the long cells run 30 days (quick: 2 days); the
    last group repeats compact ice (A 1, h 0.3 m) at wind 10 and 40 m/s, and against the
    coast, with the gradient correction flipped from the default."""
    dts = (10.0, 60.0, 600.0, 3600.0)
    winds = (0.0, 10.0, 40.0)
    thicknesses = (0.01, 0.3, 5.0)
    concentrations = (0.01, 0.5, 1.0) if not quick else (0.01, 1.0)
    side = 6 if quick else 8
    steps, extra_steps, extra_cap = (40, 100, 6.0) if quick else (100, 300, 24.0)
    cells = []
    for dt in dts:
        hours = min(24.0, steps * dt / 3600.0)
        for wind in winds:
            for thickness in thicknesses:
                for concentration in concentrations:
                    cells.append(Cell(dt=dt, wind=wind, thickness=thickness, concentration=concentration,
                                      hours=hours, side=side))

    def extra(dt):
        return min(extra_cap, extra_steps * dt / 3600.0)

    for tide in (0.5, 1.0, 2.0):
        for dt in (60.0, 600.0, 3600.0):
            cells.append(Cell(dt=dt, wind=10.0, tide=tide, hours=extra(dt), side=side))
    for disorder in (0.2, 0.45):
        for dt in (60.0, 600.0):
            cells.append(Cell(dt=dt, wind=20.0, disorder=disorder, hours=extra(dt), side=side))
    for wind in (10.0, 40.0):
        for dt in (60.0, 600.0, 3600.0):
            cells.append(Cell(dt=dt, wind=wind, thickness=0.3, concentration=1.0, coast=True,
                              hours=extra(dt), side=side))
    days = 2.0 if quick else 30.0
    for dt in (1800.0, 3600.0):
        cells.append(Cell(dt=dt, wind=15.0, tide=1.0, coast=True, disorder=0.2, hours=24.0 * days, side=side))
    cells.append(Cell(dt=60.0, wind=10.0, method="evp", hours=extra(60.0), side=side))
    # the gradient correction flipped (off: the solver class's default, the matrix's first run)
    flipped = not DEFAULTS.gradient_correction
    for dt in dts:
        for wind in winds[1:]:
            cells.append(Cell(dt=dt, wind=wind, thickness=0.3, concentration=1.0, hours=min(24.0, steps * dt / 3600.0),
                              side=side, gradient_correction=flipped))
    for dt in (600.0, 3600.0):
        cells.append(Cell(dt=dt, wind=40.0, thickness=0.3, concentration=1.0, coast=True, hours=extra(dt),
                          side=side, gradient_correction=flipped))
    return cells


def explicit_growth(factor: float, steps: int = 20, side: int = 8) -> dict:
    """Growth of a 1e-9 m/s random velocity perturbation of compact ice at rest (h 0.3 m,
    A 1, positions jittered by 0.2 spacing, no forcing) under the seed's plain explicit VP
    step at dt = factor x its stability limit (guard off). At rest Delta < Delta_min, so
    the stress is linear-viscous with zeta_max and linear stability theory applies: the
    perturbation decays below the limit and grows above it, until the plastic cap
    (|sigma| <= P) saturates it at a noise level proportional to dt."""
    cell = Cell(wind=0.0, thickness=0.3, concentration=1.0, side=side, method="explicit",
                check_stability=False, disorder=0.2)
    limit = explicit_limit(cell)
    state, model = build_cell(cell)
    rng = np.random.default_rng(3)
    state.u[:] = 1e-9 * rng.standard_normal(state.n)
    state.v[:] = 1e-9 * rng.standard_normal(state.n)
    amplitude0 = float(np.sqrt(np.mean(state.u ** 2 + state.v ** 2)))
    still = DynamicsForcing.still(state.n)
    peak = 1.0
    finite = True
    for _ in range(steps):
        try:
            model.step(state, still, factor * limit)
        except UnstableError:
            finite = False
            break
        peak = max(peak, float(np.sqrt(np.mean(state.u ** 2 + state.v ** 2))) / amplitude0)
    return {"factor": factor, "dt_s": factor * limit, "limit_s": limit, "steps": steps,
            "peak_growth": peak, "final_rms_speed": float(np.sqrt(np.mean(state.u ** 2 + state.v ** 2))),
            "finite": finite}


EXPLICIT_FACTORS = (0.5, 1.0, 5.0, 10.0, 15.0, 20.0, 30.0, 100.0, 1000.0)


def explicit_demonstration(quick: bool) -> dict:
    """explicit_growth over EXPLICIT_FACTORS and at the seed's 60 s, and the guard's refusal."""
    factors = (0.5, 10.0, 30.0, 100.0) if quick else EXPLICIT_FACTORS
    rows = [explicit_growth(f) for f in factors]
    limit = rows[0]["limit_s"]
    rows.append(explicit_growth(60.0 / limit))
    refused = run_cell(Cell(dt=60.0, hours=1.0, side=6, method="explicit", check_stability=True))
    return {"growth": rows, "guard_outcome": refused.outcome, "guard_message": refused.message}


@benchmark("stability")
def stability_benchmark(quick: bool) -> dict:
    cells = matrix(quick)
    rows = []
    for cell in cells:
        rows.append(run_cell(cell))
        if PROGRESS:
            with open(PROGRESS, "a") as fh:
                fh.write(json.dumps(asdict(rows[-1])) + "\n")
    explicit = explicit_demonstration(quick)
    blown = [r.label for r in rows if r.outcome == "blew-up" or not r.finite]
    unbounded = [r.label for r in rows if r.outcome == "ok" and not r.bounded]
    refused = [f"{r.label}: {r.message}" for r in rows if r.outcome == "refused"]
    adapted = [r.label for r in rows if r.max_substeps > 1]
    unconverged = [r.label for r in rows if any("mEVP stopped" in w for w in r.warnings)]
    redone = [r.label for r in rows if r.redone_steps]
    # 2 %: the steady state is a fixed point of a converged implicit step (the mEVP cells
    # reach it to 1e-4); more than that is a step that does not converge to it
    slow = [f"{r.label}: {r.final_speed:.3g} of {r.free_drift_speed:.3g} m/s" for r in rows
            if r.outcome == "ok" and r.free_drift_speed > 0 and r.final_speed < 0.98 * r.free_drift_speed]
    return {
        "defaults": {"numerics": DEFAULTS.model_dump(), "physics": cell_scene(cells[0]).physics.model_dump()},
        "cells": len(rows),
        "default_blew_up": len(blown),
        "default_blew_up_cells": blown,
        "unbounded_speed_or_energy": unbounded,
        "refused": refused,
        "adapted_substeps": len(adapted),
        "mevp_not_converged_cells": len(unconverged),
        "redone_cells": redone,
        "below_steady_free_drift": slow,
        "unresolved_after_finest_split": [r.label for r in rows if r.unresolved_splits],
        "free_drift_cells": sum(1 for r in rows if r.free_drift_steps == r.steps and r.steps),
        "max_final_residual": max((r.final_residual for r in rows if r.outcome == "ok"), default=0.0),
        "max_mass_drift": max((r.mass_drift for r in rows), default=0.0),
        "max_ke_growth": max((r.ke_growth for r in rows if r.outcome == "ok"), default=0.0),
        "explicit_vp": explicit,
        "rows": [asdict(r) for r in rows],
    }


def matrix_markdown(result: dict) -> str:
    """The matrix as a markdown table (for docs/bench/stability.md)."""
    head = ("| cell | outcome | max speed m/s (bound) | KE / KE bound | mass drift | last (largest) mEVP residual m/s "
            "| max iterations | CFL substeps | free-drift steps | redone steps (largest split) "
            "| end speed / steady free drift |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in result["rows"]:
        lines.append(f"| {r['label']} | {r['outcome']} | {r['max_speed']:.3g} ({r['speed_bound']:.3g}) "
                     f"| {r['ke_growth']:.3g} | {r['mass_drift']:.1e} | {r['final_residual']:.2e} "
                     f"({r['max_residual']:.2e}) | {r['max_iterations']} | {r['max_substeps']} "
                     f"| {r['free_drift_steps']}/{r['steps']} | {r['redone_steps']} ({r['largest_split']}) "
                     f"| {f'{r_ratio:.4g}' if (r_ratio := _ratio(r)) is not None else '-'} |")
    return head + "\n".join(lines) + "\n"


def _ratio(row: dict) -> float | None:
    """End speed over steady free drift, or None where the cell does not reach it."""
    return row["final_speed"] / row["free_drift_speed"] if row["free_drift_speed"] else None
