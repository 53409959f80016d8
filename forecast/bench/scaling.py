"""Benchmark ``icedrift bench scaling``: dynamics cost per particle-step from 49 to 1,000,000 particles.

Each size runs in its own process under ``/usr/bin/time -v`` (peak resident memory of
the whole process, as issue 7 asks), after one warm-up step that loads the compiled
kernels from numba's cache. The particles sit on a square lattice at 2 km spacing,
jittered by 0.2 spacing, with a wind of 10 m/s turning across the patch (so that the
ice deforms and the rheology has work to do), viscous-plastic mEVP, dt 60 s.

The step cost splits into a fixed part (neighbour search, kernel gradients, density
summation, boundaries: once per step) and a part per pseudo-iteration (strain rate,
stress, stress divergence over every pair): each size is stepped with the mEVP
iteration count pinned to 10 and to 60, and the two costs give
    t_step(k iterations) = t_fixed + k t_iteration.
The default solver stops on its tolerance; its iteration count for the same patch is
reported beside (``default_iterations``).

Each size is measured in two configurations. ``default_*`` (and ``pinned_*``,
``iteration_*``, ``fixed_*``) keep the solver's own defaults (``make_rheology
("viscous-plastic")``: the increment rule at 1e-6 m/s, c~ 0.5, no gradient correction),
as in every earlier run of this bench. ``forecast_*`` use the forecast's: the stress
solver, kernel and gradient correction that forecast.simulation.build_model makes from
the default ``[numerics]`` of forecast.scene (the error rule at 5e-5 m/s, c~ 0.2 with its
fallback to 0.5 and the stall test, the active set, gradient correction on), built by
the mapping build_model uses (:func:`forecast_dynamics`,
:func:`forecast.simulation.stress_solver`); the physics (IceParams) stays the solver's
in both, so the configurations differ by their numerics only. The scene-level steps
around the solve (the free-drift skip and the redo of a step that ends above
``mevp_adapt_residual``, forecast/skips.py) are not run: ``forecast_splitter_would_redo``
counts the measured steps the redo would have taken. Per forecast step the solve's
``stats`` give the iterations (fallback included), whether the solve at c~ 0.2 was redone
at the fallback c~ (``forecast_fallbacks``), whether that solve ended on the stall test
(``forecast_stalls``) or on the cap (``forecast_first_capped``), and whether the final
solve still ended above the error bound (``forecast_unmet``).

Every time is taken as wall time and as process CPU time (all threads): on a shared machine the CPU time is the steadier one,
and CPU / 2 is the wall time of an idle 2-core machine when both threads are busy.

Run one size by hand with ``python -m forecast.bench.scaling N STEPS [TURN_LENGTH_M]``
(TURN_LENGTH_M: the wind turns by pi/2 over this length instead of over the patch, so
that the deformation scale stays fixed while the patch grows).
"""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time

import numpy as np

from . import benchmark

SIZES = (49, 400, 2_500, 10_000, 40_000, 160_000, 1_000_000)
QUICK_SIZES = (49, 2_500, 40_000)
SPACING_M = 2000.0      # m, the seed's spacing
DT = 60.0               # s, the seed's dynamics step
PINNED = (10, 60)       # mEVP pseudo-iterations per step for the fixed/iteration split


def _patch(n: int):
    from forecast.verify.dynamics_common import lattice_state

    side = max(2, int(round(math.sqrt(n))))
    state = lattice_state(side, side, SPACING_M, thickness=0.3, concentration=0.95, lat=40.0)
    rng = np.random.default_rng(5)
    state.x += rng.uniform(-0.2, 0.2, state.n) * SPACING_M
    state.y += rng.uniform(-0.2, 0.2, state.n) * SPACING_M
    return state


def _forcing(state, turn_length: float | None = None):
    """10 m/s wind turning by pi/2 over ``turn_length`` (m) along y; None: over the patch
    (the bench's forcing, whose deformation scale grows with the patch)."""
    from solver.forcing import DynamicsForcing

    size = max(float(state.x.max() - state.x.min()), SPACING_M) if turn_length is None else float(turn_length)
    turn = np.pi / 2 * (state.y - state.y.min()) / size
    z = np.zeros(state.n)
    return DynamicsForcing(10.0 * np.cos(turn), 10.0 * np.sin(turn), z.copy(), z.copy(), z.copy(), z.copy())


def _model(iterations: int | None):
    from solver.model import DynamicsModel
    from solver.params import IceParams
    from solver.rheology import make_rheology

    if iterations is None:
        rheology = make_rheology("viscous-plastic")
    else:
        # tolerance 1e-30 m/s is never reached: exactly ``iterations`` pseudo-iterations run
        rheology = make_rheology("viscous-plastic", min_iterations=iterations, max_iterations=iterations,
                                 tolerance=1e-30)
    return DynamicsModel(IceParams(), rheology)


def forecast_dynamics():
    """(rheology, kernel, gradient_correction) of the dynamics model that
    forecast.simulation.build_model builds from the default ``[numerics]`` of
    forecast.scene (its own mapping, :func:`forecast.simulation.stress_solver`)."""
    from forecast.scene import Numerics
    from forecast.simulation import stress_solver

    num = Numerics()
    return stress_solver("viscous-plastic", num), num.kernel, num.gradient_correction


def _forecast_model(iterations: int | None):
    """The forecast's dynamics model (:func:`forecast_dynamics`) on the solver's physics;
    with ``iterations``, exactly that many pseudo-iterations: the error bound is never met
    and neither the fallback nor the stall test redoes the solve."""
    import dataclasses

    from solver.model import DynamicsModel
    from solver.params import IceParams

    rheology, kernel, corrected = forecast_dynamics()
    if iterations is not None:
        rheology = dataclasses.replace(rheology, min_iterations=iterations, max_iterations=iterations,
                                       error_tolerance=1e-30, tolerance=1e-30, fallback_alpha_scale=None,
                                       stall_window=0, active_set_bound=rheology.tolerance)
    return DynamicsModel(IceParams(), rheology, kernel=kernel, gradient_correction=corrected)


def _record_solves(model) -> list:
    """Wrap ``model.rheology.solve`` so that each call appends its ``stats`` (with the
    iterations) to the returned list."""
    rheology = model.rheology
    solve = type(rheology).solve
    log: list = []

    def recorded(work, dt, params, history=None, stats=None):
        stats = {} if stats is None else stats
        result = solve(rheology, work, dt, params, history, stats)
        log.append({"iterations": int(result[0]), "residual": float(result[1]),
                    **{k: v for k, v in stats.items() if k != "error_history"}})
        return result

    object.__setattr__(rheology, "solve", recorded)   # the instance only (a frozen dataclass)
    return log


CONFIGURATIONS = (
    # label, model factory, pinned iterations (None: the configuration's own stopping rule)
    ("pinned_low", _model, PINNED[0]), ("pinned_high", _model, PINNED[1]), ("default", _model, None),
    ("forecast_pinned_low", _forecast_model, PINNED[0]), ("forecast_pinned_high", _forecast_model, PINNED[1]),
    ("forecast", _forecast_model, None),
)


def measure(n: int, steps: int, turn_length: float | None = None) -> dict:
    """Time ``steps`` dynamics steps of an n-particle patch, pinned and default iterations,
    with the solver's defaults and with the forecast's numerics; ``turn_length``: see
    ``_forcing`` (None, the bench's: the wind turns over the patch)."""
    import gc
    import resource

    from forecast.scene import Numerics

    warm = _patch(49)
    for factory in (_model, _forecast_model):
        model = factory(PINNED[0])
        model.initialise(warm)
        model.step(warm, _forcing(warm), DT)  # loads (or compiles) every kernel once
    out: dict = {"turn_length_m": turn_length}
    redo_limit = max(Numerics().mevp_adapt_residual, Numerics().mevp_tolerance)
    for label, factory, iterations in CONFIGURATIONS:
        state = _patch(n)
        forcing = _forcing(state, turn_length)
        model = factory(iterations)
        model.initialise(state)
        model.step(state, forcing, DT)  # first step: allocations at this size
        log = _record_solves(model) if label == "forecast" else None
        counts, residuals = [], []
        start = time.perf_counter()
        cpu_start = time.process_time()
        for _ in range(steps):
            diag = model.step(state, forcing, DT)
            counts.append(diag.iterations)
            residuals.append(diag.residual)
        out[f"{label}_step_s"] = (time.perf_counter() - start) / steps
        out[f"{label}_step_cpu_s"] = (time.process_time() - cpu_start) / steps
        out[f"{label}_iterations"] = float(np.mean(counts))
        if label == "forecast":
            cap = model.rheology.max_iterations
            out["forecast_steps"] = steps
            out["forecast_iterations_per_step"] = [int(c) for c in counts]
            out["forecast_solves"] = len(log)
            out["forecast_fallbacks"] = sum(1 for r in log if r.get("fallback_iterations", 0) > 0)
            out["forecast_stalls"] = sum(1 for r in log if r.get("stalled", False))
            # the solve at c~ 0.2 ran to the cap (then redone), and the final solve ended above the bound
            out["forecast_first_capped"] = sum(1 for r in log if r.get("fallback_iterations", 0) >= cap)
            out["forecast_unmet"] = sum(1 for r in log if not r.get("error_estimate", 0.0) < model.rheology.error_tolerance)
            out["forecast_fallback_iterations"] = sum(int(r.get("fallback_iterations", 0)) for r in log)
            out["forecast_error_estimate_max"] = max((float(r.get("error_estimate", float("nan"))) for r in log),
                                                     default=float("nan"))
            out["forecast_error_tolerance"] = float(model.rheology.error_tolerance)
            out["forecast_alpha_scale"] = float(model.rheology.alpha_scale)
            out["forecast_max_iterations"] = int(cap)
            out["forecast_active_fraction"] = float(np.mean([r.get("active", 0) / max(r.get("active", 0)
                                                             + r.get("inactive", 0), 1) for r in log]))
            out["forecast_residual_max"] = float(np.max(residuals))
            out["forecast_splitter_would_redo"] = int(sum(1 for r in residuals if r > redo_limit))
            out["forecast_neighbours_per_particle"] = diag.neighbour_count
        else:
            out["neighbours_per_particle"] = diag.neighbour_count
        out["particles"] = state.n
        # the process's peak resident memory so far (Linux: kB), which configuration sets the peak
        out[f"{label}_peak_rss_mb_so_far"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        del model, state, forcing
        gc.collect()
    k_low, k_high = PINNED
    per_iteration = (out["pinned_high_step_s"] - out["pinned_low_step_s"]) / (k_high - k_low)
    out["iteration_s"] = per_iteration
    out["fixed_s"] = out["pinned_low_step_s"] - k_low * per_iteration
    cpu_per_iteration = (out["pinned_high_step_cpu_s"] - out["pinned_low_step_cpu_s"]) / (k_high - k_low)
    out["iteration_cpu_ns_per_particle"] = 1e9 * cpu_per_iteration / out["particles"]
    out["default_cpu_us_per_particle_step"] = 1e6 * out["default_step_cpu_s"] / out["particles"]
    out["default_us_per_particle_step"] = 1e6 * out["default_step_s"] / out["particles"]
    out["iteration_ns_per_particle"] = 1e9 * per_iteration / out["particles"]
    out["fixed_us_per_particle"] = 1e6 * out["fixed_s"] / out["particles"]
    f_cpu_iteration = (out["forecast_pinned_high_step_cpu_s"] - out["forecast_pinned_low_step_cpu_s"]) / (k_high - k_low)
    out["forecast_iteration_cpu_ns_per_particle"] = 1e9 * f_cpu_iteration / out["particles"]
    out["forecast_fixed_cpu_us_per_particle"] = 1e6 * (out["forecast_pinned_low_step_cpu_s"]
                                                       - k_low * f_cpu_iteration) / out["particles"]
    out["forecast_cpu_us_per_particle_step"] = 1e6 * out["forecast_step_cpu_s"] / out["particles"]
    out["forecast_us_per_particle_step"] = 1e6 * out["forecast_step_s"] / out["particles"]
    return out


def peak_rss_mb(time_v_output: str) -> float | None:
    """Maximum resident set size (MB) from ``/usr/bin/time -v`` output, or None."""
    match = re.search(r"Maximum resident set size \(kbytes\):\s*(\d+)", time_v_output)
    return int(match.group(1)) / 1024.0 if match else None


def cpu_seconds(time_v_output: str) -> float | None:
    """User + system CPU seconds of the child (all threads) from ``/usr/bin/time -v``."""
    user = re.search(r"User time \(seconds\):\s*([\d.]+)", time_v_output)
    system = re.search(r"System time \(seconds\):\s*([\d.]+)", time_v_output)
    if not (user and system):
        return None
    return float(user.group(1)) + float(system.group(1))


def run_in_process(n: int, steps: int, timeout: float, turn_length: float | None = None) -> dict:
    """``measure(n, steps, turn_length)`` in a child process under /usr/bin/time -v, with its peak memory."""
    command = [sys.executable, "-m", "forecast.bench.scaling", str(n), str(steps)]
    if turn_length is not None:
        command.append(repr(float(turn_length)))
    if os.path.exists("/usr/bin/time"):
        command = ["/usr/bin/time", "-v"] + command
    try:
        proc = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"particles": n, "error": f"did not finish within {timeout:g} s"}
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        return {"particles": n, "error": f"exit {proc.returncode}: {proc.stderr.strip()[-300:]}"}
    result = json.loads(lines[-1])
    result["peak_rss_mb"] = peak_rss_mb(proc.stderr)
    result["process_cpu_s"] = cpu_seconds(proc.stderr)
    result["load_1min"] = os.getloadavg()[0]
    result["utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return result


def steps_for(n: int) -> int:
    """Measured steps per configuration at n particles (after one untimed first step)."""
    return 5 if n <= 10_000 else (3 if n <= 160_000 else 1)


@benchmark("scaling")
def scaling_benchmark(quick: bool) -> dict:
    sizes = QUICK_SIZES if quick else SIZES
    rows = []
    for n in sizes:
        steps = steps_for(n)
        rows.append(run_in_process(n, steps, timeout=3600.0))
    done = [r for r in rows if "error" not in r]
    result: dict = {"load_average": os.getloadavg(), "rows": rows}
    if done:
        per = [r["iteration_ns_per_particle"] for r in done]
        result["iteration_ns_per_particle_min"] = min(per)
        result["iteration_ns_per_particle_at_largest"] = per[-1]
        result["largest"] = done[-1]["particles"]
        result["forecast_iterations_at_smallest"] = done[0]["forecast_iterations"]
        result["forecast_iterations_at_largest"] = done[-1]["forecast_iterations"]
        result["forecast_cpu_us_per_particle_step_at_largest"] = done[-1]["forecast_cpu_us_per_particle_step"]
        result["forecast_fallbacks"] = sum(r["forecast_fallbacks"] for r in done)
        result["forecast_stalls"] = sum(r["forecast_stalls"] for r in done)
    return result


if __name__ == "__main__":
    print(json.dumps(measure(int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]) if len(sys.argv) > 3 else None)))
