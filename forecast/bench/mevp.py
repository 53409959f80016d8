"""mEVP kernel profile and floor (issue 2): where a pseudo-iteration's time goes, the
memory bandwidth of this machine, and the throughput floor they imply.

``icedrift bench mevp-profile`` measures, for the 50,176-particle set-up of
``solver-mevp-throughput`` (Gaussian and Wendland C2 kernels):
  * the full solve (200 pseudo-iterations) on one and two threads, best of three,
    with wall time, process CPU time (all threads) and the load average;
  * the split of one iteration: the same solve with empty neighbour lists gives the
    per-particle part (stress law, alpha, velocity update), the rest is the two pair
    sums (strain rate, seed eq. 15; stress divergence, seed eq. 13); with the active set
    off (``iteration_split``), on one thread (``solve_serial``) and on two threads with
    the half and the full pair lists;
  * one pass of the strain-rate pair sum alone with float64 and with float32 pair
    gradients, and a pass that only streams the lists (index and both gradients,
    no gathers): the measured cost of the pair traffic itself;
  * a read bandwidth test (sum of two arrays) at 8, 26 and 256 MB per array.
Results go to docs/bench/mevp.md.
"""
from __future__ import annotations

import dataclasses
import time

import numba
import numpy as np
from numba import njit, prange

from . import benchmark

N_SIDE = 224          # 50,176 particles, as solver-mevp-throughput
ITERATIONS = 200


def _load() -> float:
    with open("/proc/loadavg") as fh:
        return float(fh.read().split()[0])


def _lazy_kernels():
    from solver.sph import PAIR_SUM_FASTMATH, velocity_gradient_weighted

    @njit(cache=True, fastmath=PAIR_SUM_FASTMATH)
    def strain_pass(n, uv, inv_density, offsets, neighbours, mdw_x, mdw_y, corr, out):
        for k in range(n):
            g = velocity_gradient_weighted(k, uv, inv_density[k], offsets, neighbours, mdw_x, mdw_y, corr, False)
            out[k] = g[0] + g[1] + g[2] + g[3]

    @njit(cache=True, fastmath=PAIR_SUM_FASTMATH)
    def list_stream(n, offsets, neighbours, mdw_x, mdw_y, out):
        for k in range(n):
            total = 0.0
            for p in range(offsets[k], offsets[k + 1]):
                total += mdw_x[p] + mdw_y[p] + neighbours[p]
            out[k] = total

    return strain_pass, list_stream


@njit(cache=True, parallel=True, fastmath=True)
def _read_sum(a, b):
    total = 0.0
    for i in prange(a.size):
        total += a[i] + b[i]
    return total


def bandwidth(threads: int, repeats: int = 10) -> dict:
    """Read bandwidth (GB/s, best of ``repeats``) of sum(a + b) at three array sizes."""
    numba.set_num_threads(threads)
    out = {}
    for megabytes in (8, 26, 256):
        n = megabytes * 2 ** 20 // 8
        a = np.ones(n)
        b = np.ones(n)
        _read_sum(a, b)
        best = np.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            _read_sum(a, b)
            best = min(best, time.perf_counter() - t0)
        out[f"{megabytes}_MB_GB_per_s"] = round(2 * n * 8 / best / 1e9, 1)
    out["load_average"] = _load()
    return out


def _workspace(kernel: str, iterations: int):
    from forecast.bench.solver import _compact_state
    from forecast.verify.dynamics_common import uniform_forcing
    from solver.model import DynamicsModel
    from solver.params import IceParams
    from solver.rheology import make_rheology

    spacing = 2000.0
    state = _compact_state(N_SIDE, spacing)
    rheology = make_rheology("viscous-plastic", tolerance=1e-30, max_iterations=iterations, min_iterations=1)
    model = DynamicsModel(IceParams(), rheology, kernel=kernel,
                          walls=(-spacing, -spacing, (N_SIDE + 1) * spacing, (N_SIDE + 1) * spacing))
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=10.0, v_air=-5.0)
    model.step(state, forcing, 60.0)
    work = model._prepare(state)
    model._load_forcing(work, state, forcing, model._cache["index"], 60.0)
    work.u_old[:] = work.u[:work.n_real]
    work.v_old[:] = work.v[:work.n_real]
    return model, rheology, work


def _timed_solves(model, rheology, work, repeats: int) -> tuple[float, float]:
    """Best wall and best CPU seconds of ``repeats`` solves from the same start."""
    start = {name: getattr(work, name).copy() for name in ("u", "v", "s11", "s22", "s12")}
    best_wall = best_cpu = np.inf
    for _ in range(repeats):
        for name, values in start.items():
            getattr(work, name)[:] = values
        t0 = time.perf_counter()
        c0 = time.process_time()
        rheology.solve(work, 60.0, model.params)
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu


def _best_cpu(fn, *args, repeats: int = 15) -> float:
    fn(*args)
    best = np.inf
    for _ in range(repeats):
        c0 = time.process_time()
        fn(*args)
        best = min(best, time.process_time() - c0)
    return best


def iteration_split(model, rheology, work, iterations: int, repeats: int, threads: int) -> dict:
    """CPU per iteration of the solve and of the same solve with empty neighbour lists (the
    per-particle part: stress law, alpha, velocity update; the rest is the pair sums), on
    ``threads`` threads, best of ``repeats``. The active set is off for both
    (``active_set_bound = 0``): with empty lists every particle's bound is zero and the
    active set would leave them all at free drift, so the per-particle part would not be
    measured. ``ns_per_pair_visit`` divides by 2 x the full-list entries whatever the lists."""
    before = numba.get_num_threads()
    numba.set_num_threads(threads)
    rheology = dataclasses.replace(rheology, active_set_bound=0.0)
    n = work.n_real
    pairs = work.neighbours.size
    rheology.solve(work, 60.0, model.params)          # compiles what this thread count runs
    _, full = _timed_solves(model, rheology, work, repeats)
    offsets = work.offsets
    work.offsets = np.zeros_like(offsets)
    try:
        _, particle_part = _timed_solves(model, rheology, work, repeats)
    finally:
        work.offsets = offsets
        numba.set_num_threads(before)
    per_iteration = full / iterations
    particle = particle_part / iterations
    return {
        "cpu_ms_per_iteration": round(per_iteration * 1e3, 3),
        "per_particle_part_ms": round(particle * 1e3, 3),
        "ns_per_particle": round(particle / n * 1e9, 1),
        "ns_per_pair_visit": round((per_iteration - particle) / (2 * pairs) * 1e9, 2),
        "load_average": _load(),
    }


def kernel_profile(kernel: str, iterations: int, repeats: int) -> dict:
    model, rheology, work = _workspace(kernel, iterations)
    n = work.n_real
    pairs = work.neighbours.size
    out = {"particles": n, "neighbours_per_particle": round(pairs / n, 2), "iterations": iterations}
    threads_before = numba.get_num_threads()
    for threads in (1, 2):
        numba.set_num_threads(threads)
        rheology.solve(work, 60.0, model.params)          # compiles the one-thread twin
        wall, cpu = _timed_solves(model, rheology, work, repeats)
        out[f"threads_{threads}"] = {
            "wall_s": round(wall, 3), "cpu_s": round(cpu, 3), "load_average": _load(),
            "M_per_wall_s": round(n * iterations / wall / 1e6, 2),
            "M_per_2_cpu_s": round(2 * n * iterations / cpu / 1e6, 2),
        }
    out["one_thread_split"] = iteration_split(model, rheology, work, iterations, repeats, threads=1)
    for lists in ("half", "full"):
        out[f"two_thread_split_{lists}"] = iteration_split(model, dataclasses.replace(rheology, pair_lists=lists),
                                                           work, iterations, repeats, threads=2)
    strain_pass, list_stream = _lazy_kernels()
    rng = np.random.default_rng(1)
    uv = rng.normal(size=(work.u.size, 2))
    inv_density = 1.0 / work.mass_density
    sink = np.empty(n)
    passes = {}
    for label, wx, wy in (("float64", work.mdw_x, work.mdw_y),
                          ("float32", work.mdw_x.astype(np.float32), work.mdw_y.astype(np.float32))):
        cpu = _best_cpu(strain_pass, n, uv, inv_density, work.offsets, work.neighbours, wx, wy,
                        work.correction, sink)
        passes[f"strain_pass_{label}_ns_per_pair"] = round(cpu / pairs * 1e9, 2)
    cpu = _best_cpu(list_stream, n, work.offsets, work.neighbours, work.mdw_x, work.mdw_y, sink)
    passes["list_stream_ns_per_pair"] = round(cpu / pairs * 1e9, 2)
    passes["list_stream_GB_per_s"] = round(pairs * 20 / cpu / 1e9, 1)
    passes["load_average"] = _load()
    out["one_thread_passes"] = passes
    numba.set_num_threads(threads_before)
    return out


@benchmark("mevp-profile")
def mevp_profile(quick: bool) -> dict:
    """Profile of the mEVP pseudo-iterations at 50,176 particles and the machine's bandwidth."""
    iterations = 50 if quick else ITERATIONS
    repeats = 1 if quick else 3
    out = {"bandwidth_1_thread": bandwidth(1), "bandwidth_2_threads": bandwidth(2)}
    for kernel in ("gaussian", "wendland"):
        out[kernel] = kernel_profile(kernel, iterations, repeats)
    return out


BOHAI_SCENE = "samples/bohai_storm/scene.toml"


def _bohai_window(steps: int, bound: float | None, scene, inputs) -> dict:
    """``steps`` dynamics steps of the Bohai storm scene with mEVP active_set_bound = ``bound``
    (m/s; None: the tolerance), the first (compilation) not timed: CPU per step, mEVP CPU, iterations and
    active fraction per step, and the final state."""
    import dataclasses

    from forecast.pipeline import seed
    from forecast.simulation import build_model
    from solver.rheology.viscous_plastic import ViscousPlastic

    state, _ = seed(scene, inputs)
    model = build_model(scene, inputs, state)
    model.dynamics.rheology = dataclasses.replace(model.dynamics.rheology, active_set_bound=bound)
    log = []
    solve = ViscousPlastic.solve

    def logged(self, work, dt, params, history=None, stats=None):
        counts = {}
        c0 = time.process_time()
        result = solve(self, work, dt, params, history, counts)
        log.append((time.process_time() - c0, result[0], counts["active"] / max(work.n_real, 1)))
        return result

    dt = scene.numerics.dt_dynamics
    ViscousPlastic.solve = logged
    try:
        model.step(0, dt)
        log.clear()
        c0 = time.process_time()
        for iteration in range(1, steps):
            model.step(iteration, dt)
        cpu = time.process_time() - c0
    finally:
        ViscousPlastic.solve = solve
    per_step = np.array(log)
    return {"state": state, "cpu_s_per_step": round(cpu / (steps - 1), 3),
            "mevp_cpu_s_per_step": round(float(per_step[:, 0].mean()), 3),
            "iterations_per_step": round(float(per_step[:, 1].mean()), 1),
            "iterations_max": int(per_step[:, 1].max()),
            "active_fraction": round(float(per_step[:, 2].mean()), 3), "load_average": _load()}


@benchmark("mevp-active-set")
def mevp_active_set(quick: bool) -> dict:
    """The mEVP active set on the Bohai storm scene (54,701 particles at 1 km, dt 60 s):
    a window of 16 steps (4 quick) with every particle iterated, with the default
    active_set_bound (the tolerance, 1e-6 m/s) and with 1e-4 m/s, and the velocity and
    end-point differences of the two against the first."""
    from pathlib import Path

    from forecast.pipeline import ingest
    from forecast.scene import load_scene

    steps = 4 if quick else 16
    root = Path(__file__).resolve().parents[2]
    scene = load_scene(root / BOHAI_SCENE, ["duration_hours=1"])
    inputs = ingest(scene)
    out = {"steps_timed": steps - 1}
    full = None
    for label, bound in (("every_particle", 0.0), ("default", None), ("bound_1e-4_m_s", 1e-4)):
        run = _bohai_window(steps, bound, scene, inputs)
        state = run.pop("state")
        if full is None:
            full = state
        else:
            alive = full.alive & state.alive
            velocity = np.hypot(state.u - full.u, state.v - full.v)[alive]
            position = np.hypot(state.x - full.x, state.y - full.y)[alive]
            run.update(velocity_difference_max_m_s=float(velocity.max()),
                       velocity_difference_rms_m_s=float(np.sqrt(np.mean(velocity ** 2))),
                       end_point_difference_max_m=float(position.max()),
                       end_point_difference_rms_m=float(np.sqrt(np.mean(position ** 2))))
        out[label] = run
    return out
