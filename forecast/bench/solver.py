"""Solver benchmarks (issue 2): mEVP throughput, neighbour build, long free drift,
JIT cold start, explicit-VP stability, and the Mehlmann box figure.

Run with ``icedrift bench solver-...``; results are recorded in docs/bench/solver.md.
Each timing reports wall seconds, the process CPU seconds of all threads, and the
1-minute load average: on a shared machine the CPU time (divided by the two cores
when both threads are busy) is what the code costs, the wall time what it took.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from . import benchmark


def _load() -> float:
    return round(os.getloadavg()[0], 1)


def _compact_state(n_side: int, spacing: float = 2000.0):
    from forecast.verify.dynamics_common import lattice_state

    rng = np.random.default_rng(3)
    state = lattice_state(n_side, n_side, spacing, thickness=0.5, lat=40.0)
    state.x += rng.uniform(-0.1, 0.1, state.n) * spacing
    state.y += rng.uniform(-0.1, 0.1, state.n) * spacing
    return state


@benchmark("solver-mevp-throughput")
def mevp_throughput(quick: bool) -> dict:
    """Particle-iterations per second of the mEVP pseudo-iterations (neighbour lists
    and kernel gradients built once, outside the timing), 50,000 particles."""
    from solver.model import DynamicsModel
    from solver.params import IceParams
    from solver.rheology import make_rheology
    from forecast.verify.dynamics_common import uniform_forcing

    n_side = 100 if quick else 224
    spacing = 2000.0
    out = {}
    for kernel in ("gaussian", "wendland"):
        state = _compact_state(n_side, spacing)
        iterations = 50 if quick else 200
        rheology = make_rheology("viscous-plastic", tolerance=1e-30, max_iterations=iterations, min_iterations=1)
        model = DynamicsModel(IceParams(), rheology, kernel=kernel,
                              walls=(-spacing, -spacing, (n_side + 1) * spacing, (n_side + 1) * spacing))
        model.initialise(state)
        forcing = uniform_forcing(state.n, u_air=10.0, v_air=-5.0)
        model.step(state, forcing, 60.0)  # compile and warm up
        work = model._prepare(state)
        model._load_forcing(work, state, forcing, model._cache["index"], 60.0)
        n = work.n_real
        work.u_old[:] = work.u[:n]
        work.v_old[:] = work.v[:n]
        t0 = time.perf_counter()
        c0 = time.process_time()
        done, _, _ = rheology.solve(work, 60.0, model.params)
        elapsed = time.perf_counter() - t0
        cpu = time.process_time() - c0
        pairs = work.neighbours.size / n
        out[kernel] = {
            "particles": n, "iterations": done, "seconds": round(elapsed, 4), "cpu_seconds": round(cpu, 4),
            "load_average": _load(),
            "particle_iterations_per_s": round(n * done / elapsed),
            "particle_iterations_per_cpu_s_x2": round(2 * n * done / cpu),
            "neighbours_per_particle": round(pairs, 1),
            "ns_per_pair_visit": round(elapsed / (n * done * 2 * pairs) * 1e9, 3),
        }
    return out


@benchmark("solver-neighbours")
def neighbour_build(quick: bool) -> dict:
    """Cell-list neighbour build for 1,000,000 particles (jittered lattice, l = spacing)."""
    from solver.kernels import GAUSSIAN, WENDLAND
    from solver.neighbours import build_neighbours

    n_side = 300 if quick else 1000
    rng = np.random.default_rng(5)
    xs, ys = np.meshgrid(np.arange(n_side) * 1000.0, np.arange(n_side) * 1000.0)
    x = (xs.ravel() + rng.uniform(-200, 200, xs.size)).copy()
    y = (ys.ravel() + rng.uniform(-200, 200, ys.size)).copy()
    sl = np.full(x.size, 1000.0)
    out = {"particles": x.size}
    for name, kind in (("gaussian", GAUSSIAN), ("wendland", WENDLAND)):
        build_neighbours(x[:1000], y[:1000], sl[:1000], 1000, kind)
        best = np.inf
        best_cpu = np.inf
        for _ in range(3):
            t0 = time.perf_counter()
            c0 = time.process_time()
            offsets, neighbours = build_neighbours(x, y, sl, x.size, kind)
            best = min(best, time.perf_counter() - t0)
            best_cpu = min(best_cpu, time.process_time() - c0)
        out[name] = {"seconds_best_of_3": round(best, 4), "cpu_seconds_best_of_3": round(best_cpu, 4),
                     "load_average": _load(), "neighbours_per_particle": round(neighbours.size / x.size, 2)}
    return out


def _threads() -> dict:
    import numba

    return {"threading_layer": numba.threading_layer(), "threads": numba.get_num_threads()}


def _free_drift_run(interval: int, steps: int):
    """99,856 particles of free drift with per-particle winds for ``steps`` steps of 60 s
    (density every ``interval`` steps, refreshed for output at the end)."""
    from solver.model import DynamicsModel
    from solver.params import IceParams
    from solver.rheology import make_rheology
    from forecast.verify.dynamics_common import lattice_state, uniform_forcing

    state = lattice_state(316, 316, 2000.0, 0.3, concentration=0.8, lat=40.0)
    rng = np.random.default_rng(9)
    forcing = uniform_forcing(state.n, u_air=rng.normal(5, 2, state.n), v_air=rng.normal(-3, 2, state.n),
                              u_water=0.2, v_water=0.0)
    model = DynamicsModel(IceParams(), make_rheology("free-drift"), derived_interval=interval)
    model.initialise(state)
    model.step(state, forcing, 60.0)
    t0 = time.perf_counter()
    c0 = time.process_time()
    for _ in range(steps):
        model.step(state, forcing, 60.0)
    model.refresh_derived(state)
    elapsed = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return state, {
        "particles": state.n, "steps": steps, "seconds": round(elapsed, 2), "cpu_seconds": round(cpu, 2),
        "load_average": _load(), "cpu_ms_per_step": round(cpu / steps * 1e3, 3),
        "projected_96h_cpu_seconds": round(cpu / steps * 5760, 1), "ms_per_step": round(elapsed / steps * 1e3, 3),
        "projected_96h_seconds": round(elapsed / steps * 5760, 1), **_threads()}


@benchmark("solver-free-drift-96h")
def free_drift_96h(quick: bool) -> dict:
    """96 h of free drift of 100,000 particles at dt = 60 s, forcing arrays given.
    Two hours with the derived fields every step (interval 1) and hourly (interval 60,
    refreshed for output with ``refresh_derived``), with the largest difference between
    the two; without --quick also the whole 96 h (5760 steps) at the hourly interval."""
    out = {}
    finals = {}
    for interval in (1, 60):
        finals[interval], out[f"interval_{interval}_2h"] = _free_drift_run(interval, 120)
    every, hourly = finals[1], finals[60]
    out["max_position_difference_m"] = float(np.max(np.hypot(every.x - hourly.x, every.y - hourly.y)))
    out["max_relative_density_difference"] = float(
        np.max(np.abs(every.mass_density - hourly.mass_density) / every.mass_density))
    if not quick:
        _, out["interval_60_96h"] = _free_drift_run(60, 5760)
    return out


def _skin_run(steps: int, box_test: bool) -> dict:
    """``steps`` free-drift steps of 60 s of the 99,856-particle lattice under a wind that
    varies smoothly over the ice (5-7 m/s east, 3-2 m/s south across it) and a 0.2 m/s
    current; the neighbour-list rebuilds counted. ``box_test`` False puts back the Verlet test
    on each particle's own displacement (``skin_displacement`` returning max |d_i|)."""
    import solver.free_drift_fast as fused
    import solver.model as model_module
    from solver.model import DynamicsModel
    from solver.neighbours import skin_displacement
    from solver.params import IceParams
    from solver.rheology import make_rheology
    from forecast.verify.dynamics_common import lattice_state, uniform_forcing

    test = skin_displacement if box_test else (lambda moved, *box: moved)
    builds = {"n": 0}
    build = model_module.build_neighbours_one_pass

    def counted(*args):
        builds["n"] += 1
        return build(*args)

    saved = (model_module.skin_displacement, fused.skin_displacement, model_module.build_neighbours_one_pass)
    model_module.skin_displacement = fused.skin_displacement = test
    model_module.build_neighbours_one_pass = counted
    try:
        state = lattice_state(316, 316, 2000.0, 0.3, concentration=0.8, lat=40.0)
        forcing = uniform_forcing(state.n, u_air=5.0 + 2.0 * state.x / state.x.max(),
                                  v_air=-3.0 + 1.0 * state.y / state.y.max(), u_water=0.2, v_water=0.0)
        model = DynamicsModel(IceParams(), make_rheology("free-drift"), derived_interval=60)
        model.initialise(state)
        model.step(state, forcing, 60.0)
        builds["n"] = 0
        t0 = time.perf_counter()
        c0 = time.process_time()
        for _ in range(steps):
            model.step(state, forcing, 60.0)
        elapsed = time.perf_counter() - t0
        cpu = time.process_time() - c0
    finally:
        model_module.skin_displacement, fused.skin_displacement, model_module.build_neighbours_one_pass = saved
    return {"rebuilds": builds["n"], "steps": steps, "ms_per_step": round(elapsed / steps * 1e3, 2),
            "cpu_ms_per_step": round(cpu / steps * 1e3, 2), "load_average": _load()}


@benchmark("solver-free-drift-skin")
def free_drift_skin(quick: bool) -> dict:
    """The Verlet-skin test on a smoothly drifting lattice (docs/bench/free-drift-machine.md,
    change 2): neighbour rebuilds and time per step with the displacements' bounding box
    against each particle's own displacement, two alternating pairs (one with --quick)."""
    steps = 300 if quick else 1500
    out = {}
    for round_ in range(1 if quick else 2):
        for name, box_test in (("own_displacement", False), ("bounding_box", True)):
            out[f"{name}_{round_ + 1}"] = _skin_run(steps, box_test)
    return out


@benchmark("solver-free-drift-flags")
def free_drift_flags(quick: bool) -> dict:
    """Milliseconds per call of the free-drift drag-speed update (``free_drift_velocity`` in a
    ``prange`` loop, 100,000 particles, the threads numba runs) compiled with each fast-math
    flag set: why ``FREE_DRIFT_FASTMATH`` leaves out "reassoc" (docs/bench/free-drift-machine.md,
    change 1). Best of 20 calls (5 with --quick) after one that compiles."""
    import math

    from numba import njit, prange

    from solver.momentum import FREE_DRIFT_FASTMATH, free_drift_velocity

    def compiled(flags):
        @njit(parallel=True, fastmath=flags)
        def update(u, v, bx, by, uw, vw, wc, h, f, ct, st, dt, ou, ov):
            res = 0.0
            for k in prange(u.shape[0]):
                a, b, c = free_drift_velocity(u[k], v[k], bx[k], by[k], uw[k], vw[k], wc, h[k], f[k], ct, st, dt)
                ou[k] = a
                ov[k] = b
                res += c
            return res
        return update

    n = 100_000
    rng = np.random.default_rng(1)
    turn = math.radians(25.0)
    args = (rng.normal(0, 0.1, n), rng.normal(0, 0.1, n), rng.normal(0, 1e-3, n), rng.normal(0, 1e-3, n),
            np.full(n, 0.2), np.zeros(n), 6e-3, np.full(n, 0.3), np.full(n, 1e-4), math.cos(turn), math.sin(turn),
            60.0, np.empty(n), np.empty(n))
    sets = {"FREE_DRIFT_FASTMATH": set(FREE_DRIFT_FASTMATH), "with reassoc (the set before)": {*FREE_DRIFT_FASTMATH, "reassoc"},
            "reassoc, no contract": {*FREE_DRIFT_FASTMATH, "reassoc"} - {"contract"}, "none": False}
    out = {}
    for name, flags in sets.items():
        update = compiled(flags)
        update(*args)
        times = []
        for _ in range(5 if quick else 20):
            t0 = time.perf_counter()
            update(*args)
            times.append(time.perf_counter() - t0)
        out[name] = {"flags": sorted(flags) if flags else [], "ms_best": round(1e3 * min(times), 2),
                     "ms_median": round(1e3 * float(np.median(times)), 2)}
    out["load_average"] = _load()
    out.update(_threads())
    return out


@benchmark("solver-small-step")
def small_step(quick: bool) -> dict:
    """CPU microseconds per step for the seed-sized set (7 x 7 particles): free drift,
    and viscous-plastic mEVP with 20 and 500 pseudo-iterations per step."""
    from solver.model import DynamicsModel
    from solver.params import IceParams
    from solver.rheology import make_rheology
    from forecast.verify.dynamics_common import lattice_state, uniform_forcing

    def mevp(iterations):
        return make_rheology("viscous-plastic", max_iterations=iterations, min_iterations=iterations,
                             tolerance=1e-30)

    out = {}
    for label, rheology, steps in (("free_drift", make_rheology("free-drift"), 2000),
                                   ("mevp_20_iterations", mevp(20), 1000),
                                   ("mevp_500_iterations", mevp(500), 100)):
        steps = steps // 10 if quick else steps
        state = lattice_state(7, 7, 2000.0, 0.35, concentration=0.9)
        model = DynamicsModel(IceParams(), rheology)
        model.initialise(state)
        forcing = uniform_forcing(state.n, u_air=8.0, v_air=-3.0, u_water=0.05)
        model.step(state, forcing, 60.0)
        t0 = time.perf_counter()
        c0 = time.process_time()
        for _ in range(steps):
            model.step(state, forcing, 60.0)
        out[label] = {"steps": steps, "cpu_us_per_step": round((time.process_time() - c0) / steps * 1e6, 1),
                      "wall_us_per_step": round((time.perf_counter() - t0) / steps * 1e6, 1),
                      "load_average": _load()}
    return out


_COLD_SCRIPT = """
import time
t0 = time.perf_counter()
from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology
state = lattice_state(7, 7, 2000.0, 0.35)
model = DynamicsModel(IceParams(), make_rheology("viscous-plastic"))
model.initialise(state)
model.step(state, uniform_forcing(state.n, u_air=8.0), 60.0)
print(time.perf_counter() - t0)
"""


@benchmark("solver-cold-start")
def cold_start(quick: bool) -> dict:
    """Seconds from a fresh interpreter to the end of the first VP step: with an empty
    numba cache (compile everything) and with the cache filled (cache=True)."""
    out = {}
    with tempfile.TemporaryDirectory() as cache_dir:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
        for label in ("empty_cache_s", "warm_cache_s"):
            res = subprocess.run([sys.executable, "-c", _COLD_SCRIPT], env=env, capture_output=True,
                                 text=True, check=True)
            out[label] = round(float(res.stdout.strip().splitlines()[-1]), 2)
    return out


@benchmark("solver-explicit-stability")
def explicit_stability(quick: bool) -> dict:
    """Why the seed's explicit VP is not used: its limit at 2 km, and what happens above it."""
    from solver.model import DynamicsModel
    from solver.params import IceParams
    from solver.rheology import make_rheology
    from forecast.verify.dynamics_common import uniform_forcing

    out = {}
    state = _compact_state(10)
    model = DynamicsModel(IceParams(), make_rheology("viscous-plastic", method="explicit", check_stability=False))
    model.initialise(state)
    work = model._prepare(state)
    limit = model.rheology.stable_explicit_dt(work, model.params)
    out["stable_dt_s"] = float(f"{limit:.3g}")
    forcing = uniform_forcing(state.n, u_air=10.0)
    for factor in (0.9, 10.0, 100.0, 60.0 / limit):
        trial = state.copy()
        m = DynamicsModel(IceParams(), make_rheology("viscous-plastic", method="explicit", check_stability=False))
        m.initialise(trial)
        dt = factor * limit
        peak = 0.0
        steps = 300
        with np.errstate(all="ignore"):
            for _ in range(steps):
                try:
                    m.step(trial, forcing, dt)
                except Exception as exc:  # the blow-up is the measurement
                    peak = float("inf")
                    out[f"dt_{dt:.3g}s_error"] = type(exc).__name__
                    break
                peak = max(peak, float(np.max(np.hypot(trial.u, trial.v))))
        out[f"dt_{dt:.3g}s_({factor:.3g}x_limit)_max_speed_300_steps"] = peak
    # the plastic cap bounds the stress, so explicit VP far above its limit does not
    # overflow: it turns into stress-driven velocity noise. Compare with mEVP at 60 s.
    trial = state.copy()
    m = DynamicsModel(IceParams(), make_rheology("viscous-plastic"))
    m.initialise(trial)
    peak = 0.0
    for _ in range(300):
        m.step(trial, forcing, 60.0)
        peak = max(peak, float(np.max(np.hypot(trial.u, trial.v))))
    out["mevp_dt_60s_max_speed_300_steps"] = peak
    return out


@benchmark("solver-mehlmann")
def mehlmann(quick: bool) -> dict:
    """Mehlmann et al. (2021) box at 8 km for 2 days; writes docs/figures/mehlmann_box.png."""
    from forecast.verify.dynamics_mehlmann import intermittency, run_mehlmann

    spacing, hours = (16000.0, 12.0) if quick else (8000.0, 48.0)
    t0 = time.perf_counter()
    state, model, history = run_mehlmann(spacing, hours)
    elapsed = time.perf_counter() - t0
    divergence, shear = model.strain_rates(state)
    path = Path(__file__).resolve().parents[2] / "docs" / "figures" / ("mehlmann_box.png" if not quick
                                                                       else "mehlmann_box_quick.png")
    _plot_mehlmann(state, divergence, shear, hours, path)
    return {"particles": state.n, "seconds": round(elapsed, 1),
            "mean_iterations": round(float(np.mean([d.iterations for d in history])), 1),
            "max_speed": float(np.max(np.hypot(state.u, state.v))),
            "shear_share_top10pct": round(intermittency(shear), 3), "figure": str(path)}


def _plot_mehlmann(state, divergence, shear, hours, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.tri as mtri

    path.parent.mkdir(parents=True, exist_ok=True)
    alive = state.alive
    x = state.x[alive] / 1e3
    y = state.y[alive] / 1e3
    tri = mtri.Triangulation(x, y)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), constrained_layout=True)
    panels = [
        (np.log10(np.maximum(shear[alive] * 86400.0, 1e-4)), "log10 shear (1/day)", "viridis", (-3, 0)),
        (divergence[alive] * 86400.0, "divergence (1/day)", "RdBu_r", (-0.1, 0.1)),
        (state.mean_thickness[alive], "mean thickness (m)", "cividis", None),
    ]
    for ax, (values, label, cmap, lims) in zip(axes, panels):
        kwargs = {} if lims is None else {"vmin": lims[0], "vmax": lims[1]}
        im = ax.tripcolor(tri, values, shading="gouraud", cmap=cmap, **kwargs)
        ax.set_aspect("equal")
        ax.set_xlabel("x (km)")
        ax.set_ylabel("y (km)")
        ax.set_title(label)
        fig.colorbar(im, ax=ax, shrink=0.85)
    fig.suptitle(f"Mehlmann et al. (2021) box, {state.n_alive} SPH particles, mEVP, after {hours:g} h")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def layer_probe(steps: int, solves: int) -> dict:
    """One process's measurement for ``solver-threading-layers`` (the layer is the one
    this process's first kernel launch fixed): ``steps`` free-drift steps of the 96-h
    bench, then ``solves`` mEVP throughput solves, Gaussian and Wendland."""
    import numba

    _, run = _free_drift_run(60, steps)
    rates = {"gaussian": [], "wendland": []}
    cpu = {"gaussian": [], "wendland": []}
    for _ in range(solves):
        result = mevp_throughput(False)
        for kernel in rates:
            rates[kernel].append(round(result[kernel]["particle_iterations_per_s"] / 1e6, 2))
            cpu[kernel].append(result[kernel]["cpu_seconds"])
    return {"layer": numba.threading_layer(), "free_drift_ms_per_step": run["ms_per_step"],
            "free_drift_cpu_ms_per_step": run["cpu_ms_per_step"],
            "mevp_gaussian_M_per_s": rates["gaussian"], "mevp_wendland_M_per_s": rates["wendland"],
            "mevp_gaussian_cpu_s": cpu["gaussian"], "load_average": _load()}


@benchmark("solver-threading-layers")
def threading_layers(quick: bool) -> dict:
    """numba's threading layers against each other on the free-drift bench's step and the
    mEVP throughput case: one fresh process per layer (tbb, the default; workqueue; GNU
    OpenMP, spinning), in turn, two rounds; then the same beside two busy-loop processes
    (a shared machine). docs/bench/threading-layer.md."""
    steps, solves, rounds = (120, 1, 1) if quick else (600, 3, 2)
    script = ("import json, sys; from forecast.bench.solver import layer_probe; "
              f"print(json.dumps(layer_probe({steps}, {solves})))")
    root = Path(__file__).resolve().parents[2]
    out: dict = {}
    for condition in ("quiet", "beside_two_busy_processes"):
        hogs = []
        if condition != "quiet":
            hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
        try:
            for round_ in range(rounds):
                for layer in ("tbb", "workqueue", "omp"):
                    env = {**os.environ, "NUMBA_THREADING_LAYER": layer}
                    done = subprocess.run([sys.executable, "-c", script], env=env, cwd=root, capture_output=True,
                                          text=True, check=True)
                    out[f"{condition}_round{round_ + 1}_{layer}"] = json.loads(done.stdout.strip().splitlines()[-1])
        finally:
            for hog in hogs:
                hog.kill()
                hog.wait()
    return out
