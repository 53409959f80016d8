"""1-D ridging against a wall (PHYSICS.md section 5 case 4; Marquis et al. 2024).

Thin compact ice (A = 1, h = 5 cm) in a strip between free-slip side walls is
blown by a 10 m/s onshore wind against the wall at x = 20 km. It piles up until
plastic equilibrium: with uniaxial compression e11 < 0, e22 = e12 = 0 the Hibler
stress is sigma11 = -P (sqrt(1 + e^-2) + 1) / 2 = -1.059 P, and with P = P0 hbar
the balance d sigma11 / dx + tau_a = 0 gives

    d hbar / dx = tau_a / (1.059 P0),   tau_a = rho_a C_a |U_a| U_a.

Measurement (``ridge_run``): hbar is fitted by a straight line over the particles
in ridged ice (h > h0) more than ``margin`` (2) smoothing lengths from the
ridge's free upwind edge and from the wall (the Gaussian's weight beyond 2 l is
exp(-4) = 1.8 %, so the density deficit of a free edge has faded there; at the wall
the mirror ghosts complete the density), once an hour; the slope is the mean of these fits over
the last ``average_hours`` of the run, and the spread of the hourly fits is reported
with it. The run lasts until the ridge has stopped rearranging: the means of the two
halves of the averaging window agree to ``steady_tolerance`` (relative), checked
every ``average_hours / 2`` after ``min_hours``, up to ``max_hours``.
"""
from __future__ import annotations

import math
import time

import numpy as np

from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

from . import CaseResult, case
from .dynamics_common import lattice_state, uniform_forcing

STRIP_LENGTH = 20000.0   # m, wall at x = STRIP_LENGTH
ROWS = 4                 # particle rows across the strip (side walls mirror them)
WIND = 10.0              # m/s, onshore
INITIAL_THICKNESS = 0.05  # m


def analytic_slope(params: IceParams) -> float:
    """tau_a / (P0 (1 + sqrt(1 + e^-2)) / 2), 1/m (1.473e-5 with the defaults)."""
    tau = params.air_density * params.air_drag * WIND * WIND
    factor = 0.5 * (1.0 + math.sqrt(1.0 + params.ellipse_ratio ** -2))
    return tau / (factor * params.ice_strength)


def fitted_slope(x: np.ndarray, hbar: np.ndarray, floe_thickness: np.ndarray, smoothing_length: np.ndarray,
                 margin: float) -> tuple[float, int]:
    """Least-squares d hbar/dx over the ridged ice (h > 1.001 h0: by the ridging rule
    A = 1 and the ice has yielded in compression; the unridged ice near the free edge
    stays at hbar = h0, rigid, with its stress inside the yield curve) more than
    ``margin`` of their own smoothing lengths from the upwind edge and from the wall;
    returns (slope, particles fitted), NaN below two columns' worth."""
    fit = ((floe_thickness > 1.001 * INITIAL_THICKNESS) & (x > x.min() + margin * smoothing_length)
           & (x < STRIP_LENGTH - margin * smoothing_length))
    if fit.sum() < 2 * ROWS or np.ptp(x[fit]) <= 0.0:
        return math.nan, int(fit.sum())
    return float(np.polyfit(x[fit], hbar[fit], 1)[0]), int(fit.sum())


DT = 60.0  # s: the steady ridge depends on its transient at 300 s (docs/solver.md, "1-D ridging")


def ridge_run(spacing: float, dt: float = DT, tolerance: float = 1e-6, max_iterations: int = 500,
              kernel: str = "gaussian", gradient_correction: bool = False, variable_smoothing: bool = True,
              margin: float = 2.0, average_hours: float = 12.0, min_hours: float = 36.0,
              max_hours: float = 60.0, steady_tolerance: float = 2e-3, delta_min: float | None = None,
              wall_reaction: bool = True) -> dict:
    """Run the ridging strip at ``spacing`` (m) with the given numerics; returns a dict:
    slope (mean of the hourly fits over the last ``average_hours``), spread (their
    standard deviation), error (slope / analytic - 1), drift (relative difference of the
    window's two halves), steady (drift <= steady_tolerance), hours run, mean
    iterations, unconverged (fraction of the window's steps stopped at ``max_iterations``), max |u|
    over the window (m/s), fitted (particles in the last fit), cpu_s."""
    params = IceParams(earth_rotation=0.0) if delta_min is None else IceParams(earth_rotation=0.0,
                                                                              delta_min=delta_min)
    nx = int(round(STRIP_LENGTH / spacing))
    state = lattice_state(nx, ROWS, spacing, INITIAL_THICKNESS, lat=0.0)
    rheology = make_rheology("viscous-plastic", max_iterations=max_iterations, tolerance=tolerance,
                             wall_reaction=wall_reaction)
    model = DynamicsModel(params, rheology, kernel=kernel, gradient_correction=gradient_correction,
                          variable_smoothing=variable_smoothing,
                          walls=(-1.0e7, 0.0, STRIP_LENGTH, ROWS * spacing))
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=WIND)
    per_hour = int(round(3600.0 / dt))
    if per_hour * dt != 3600.0:
        raise ValueError(f"dt must divide one hour, got {dt!r} s")
    window = int(round(average_hours))
    t0 = time.process_time()
    slopes, speeds, iterations, capped = [], [], [], []
    fitted = 0
    hours = 0
    drift = math.inf
    while hours < max_hours:
        for _ in range(per_hour):
            diag = model.step(state, forcing, dt)
            iterations.append(diag.iterations)
            capped.append(diag.iterations >= max_iterations)
        hours += 1
        slope, fitted = fitted_slope(state.x, state.mean_thickness, state.floe_thickness, state.smoothing_length,
                                      margin)
        slopes.append(slope)
        speeds.append(float(np.abs(state.u).max()))
        if hours >= min_hours and hours % max(1, window // 2) == 0:
            recent = np.array(slopes[-window:])
            half = window // 2
            drift = abs(np.mean(recent[half:]) / np.mean(recent[:half]) - 1.0)
            if drift <= steady_tolerance:
                break
    recent = np.array(slopes[-window:])
    expected = analytic_slope(params)
    mean = float(np.mean(recent))
    return {"spacing": spacing, "slope": mean, "spread": float(np.std(recent)), "error": mean / expected - 1.0,
            "expected": expected, "drift": float(drift), "steady": bool(drift <= steady_tolerance),
            "hours": hours, "mean_iterations": float(np.mean(iterations)),
            "unconverged": float(np.mean(capped[-window * per_hour:])), "max_speed": float(max(speeds[-window:])),
            "fitted": fitted, "cpu_s": time.process_time() - t0}


def observed_order(spacings, errors) -> float:
    """Least-squares p in |error| ~ C spacing^p (log-log fit)."""
    return float(np.polyfit(np.log(spacings), np.log(np.maximum(np.abs(errors), 1e-16)), 1)[0])


FULL_SPACINGS = (2000.0, 1400.0, 1000.0, 700.0, 500.0)   # m
ORDER_SPACINGS = 4   # the coarsest four fit the order; at 500 m the error (+0.2 %) has crossed zero


@case("dynamics-ridging")
def ridging_case(quick: bool) -> list[CaseResult]:
    """quick: 1 km (3 CPU s); full: 2, 1.4, 1, 0.7 and 0.5 km (15 CPU s), each run to
    the steady-state criterion with the default mEVP numerics at dt = 60 s, and the
    observed order. Measured (docs/solver.md, "1-D ridging"): -2.1, -1.1, -0.83, -0.44,
    +0.16 %, order 1.4 over 2 to 0.7 km."""
    spacings = [1000.0] if quick else list(FULL_SPACINGS)
    runs = [ridge_run(s) for s in spacings]
    out = []
    for run in runs:
        where = f"spacing {run['spacing']:g} m"
        detail = (f"slope {run['slope']:.4g} +- {run['spread']:.2g} vs {run['expected']:.4g}; {run['hours']} h, "
                  f"max |u| {run['max_speed']:.1e} m/s, {run['mean_iterations']:.0f} it/step, "
                  f"{run['unconverged']:.0%} of the window's steps at max iterations")
        if run["spacing"] <= 1000.0:
            out.append(CaseResult.check(
                "dynamics-ridging", f"relative slope error d hbar/dx, {where}", run["error"],
                # the 1 % at 1 km and finer (measured -0.83 % at 1 km); coarser
                # spacings are reported through the order below
                1e-2, detail))
        out.append(CaseResult.check(
            "dynamics-ridging", f"ridge at rest: drift of the 12-h slope mean between its halves, {where}",
            run["drift"], 2e-3,  # 0.2 %: well below the 1 % target; a creeping ridge drifts > 1 % per 6 h
            f"after {run['hours']} h"))
    if len(runs) > 1:
        errors = [r["error"] for r in runs]
        listing = ", ".join(f"{s:g} m: {e:+.2%}" for s, e in zip(spacings, errors))
        magnitudes = np.abs(errors[:ORDER_SPACINGS])
        out.append(CaseResult.check(
            "dynamics-ridging", "the slope error falls at each refinement (largest ratio |e_fine| / |e_coarse|)",
            float(np.max(magnitudes[1:] / magnitudes[:-1])), 1.0, listing))
        order = observed_order(spacings[:ORDER_SPACINGS], errors[:ORDER_SPACINGS])
        out.append(CaseResult("dynamics-ridging", "observed order of the slope error, 2 to 0.7 km",
                              # at least first order (measured 1.4): the SPH gradient of the
                              # smoothed ridge converges as l, which is proportional to the spacing
                              order, 1.0, order >= 1.0, "error ~ spacing^order, " + listing))
    return out
