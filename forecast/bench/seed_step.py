"""Benchmark ``icedrift bench seed-step``: the seed case's cost per dynamics step, in process.

Builds the sample's forecast model (samples/liaodong_1999: 49 particles, mEVP with
gradient correction, coast, thermodynamics every 10 steps), runs 20 steps to load every
kernel from numba's cache, then times ``ForecastModel.step`` over 720 steps (12 h; 120
with ``--quick``) with ``time.process_time`` (CPU of every thread) and the wall clock.
The split below it times each solver part on the workspace of the last step, 2,000
calls each: the parallel density summation (one thread-pool launch), the serial
neighbour search and kernel gradients that replaced parallel launches for small sets
(solver/small_sets.py), a full workspace rebuild, and the forcing sampled at the particles (dynamics forcing
per step, thermodynamic forcing per thermodynamic step). Results in
docs/bench/pipeline.md, "Seed case per-step overhead".
"""
from __future__ import annotations

import os
import time
from pathlib import Path

from . import benchmark

SCENE = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999" / "scene.toml"
WARM_UP_STEPS = 20


def warm_seed_model(warm_up_steps: int = WARM_UP_STEPS):
    """(scene, inputs, state, model, dt) of the seed case, stepped ``warm_up_steps`` fixed
    dynamics steps (kernels loaded, caches and workspaces at their run sizes)."""
    from forecast.pipeline import ingest, seed
    from forecast.scene import load_scene
    from forecast.simulation import build_model

    scene = load_scene(SCENE)
    inputs = ingest(scene)
    state, _ = seed(scene, inputs)
    model = build_model(scene, inputs, state)
    dt = float(scene.numerics.dt_dynamics)
    for i in range(warm_up_steps):
        model.step(i, dt)
    return scene, inputs, state, model, dt


def _per_call_us(fn, calls: int = 2000) -> float:
    fn()
    start = time.process_time()
    for _ in range(calls):
        fn()
    return (time.process_time() - start) / calls * 1e6


def _forcing_parts(model, iteration: int, dt: float) -> dict:
    """Per-call cost of the forcing sampled at the particles: the dynamics forcing
    (wind, ocean + tides, rotation) at successive step middles from ``iteration`` on
    (2,000 calls, 33 h of forcing, so the hourly brackets and tidal references change
    as in a run), and the thermodynamic forcing at successive thermodynamic steps
    (300 calls of ``model.thermo_dt``)."""
    lon, lat = model.positions()
    angle = model.rotation(lon, lat)
    counter = {"dyn": iteration, "thermo": 0}

    def dynamics():
        counter["dyn"] += 1
        model.dynamics_forcing(model.time_at((counter["dyn"] + 0.5) * dt), lon, lat, angle)

    def thermo():
        counter["thermo"] += 1
        model.thermo_forcing(model.time_at(iteration * dt + counter["thermo"] * model.thermo_dt), lon, lat)

    return {"dynamics_forcing_us": _per_call_us(dynamics, 2000), "thermo_forcing_us": _per_call_us(thermo, 300)}


@benchmark("seed-step")
def seed_step_benchmark(quick: bool) -> dict:
    import numba

    from solver.small_sets import PARALLEL, SERIAL

    _, _, state, model, dt = warm_seed_model()
    steps = 120 if quick else 720
    load_before = os.getloadavg()[0]
    wall, cpu = time.perf_counter(), time.process_time()
    for i in range(WARM_UP_STEPS, WARM_UP_STEPS + steps):
        model.step(i, dt)
    cpu = time.process_time() - cpu
    wall = time.perf_counter() - wall
    dynamics = model.dynamics
    work = dynamics._cache["work"]
    n = work.n_real
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        parts = {
            "density_parallel_launch_us": _per_call_us(lambda: PARALLEL.mass_density_summation(
                work.x, work.y, work.mass, work.smoothing_length, n, work.offsets, work.neighbours, dynamics.kind)),
            "neighbours_serial_us": _per_call_us(lambda: SERIAL.build_neighbours(
                work.x, work.y, work.smoothing_length, n, dynamics.kind)),
            "neighbours_parallel_us": _per_call_us(lambda: PARALLEL.build_neighbours(
                work.x, work.y, work.smoothing_length, n, dynamics.kind)),
            "kernel_gradients_serial_us": _per_call_us(lambda: SERIAL.pair_kernel_gradients(
                work.x, work.y, work.smoothing_length, n, work.offsets, work.neighbours, dynamics.kind)),
        }

        def rebuild():
            dynamics._cache = None
            dynamics._prepare(state)

        parts["workspace_rebuild_us"] = _per_call_us(rebuild, 500)
        parts.update(_forcing_parts(model, WARM_UP_STEPS + steps, dt))
    finally:
        numba.set_num_threads(threads)
    return {"particles": int(state.n_alive), "steps": steps, "per_step_cpu_ms": cpu / steps * 1e3,
            "per_step_wall_ms": wall / steps * 1e3, "load_before": load_before,
            "load_after": os.getloadavg()[0], "threads": threads, "parts": parts,
            "projected_96h_simulate_cpu_s": cpu / steps * 96 * 3600 / dt}
