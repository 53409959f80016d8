"""Anderson acceleration of the mEVP pseudo-iterations, measured on the Bohai storm
(docs/bench/mevp-anderson.md).

mEVP is a fixed-point iteration x_{p+1} = G(x_p) on x = (u, v, s11, s22, s12) of the
iterated particles. Anderson acceleration of depth m (Walker and Ni 2011, SIAM J. Numer.
Anal. 49, 1715; "type II") keeps the last m differences of the residuals f = G(x) - x and
of the images G(x), solves the small least-squares problem
    gamma = argmin_gamma |W (f_p - dF gamma)|_2
and takes x_{p+1} = G(x_p) - dG gamma: the same fixed point, reached in fewer evaluations
of G where the iteration is close to linear and its spectrum leaves room for a polynomial
to gain on plain powers. W weights the components: 1 on velocity (m/s), and
``stress_weight`` dt / (M_k l_k) on particle k's stress components (N/m to m/s: the velocity
change a stress difference across a smoothing length causes in one step of length dt;
``stress_weight`` = 0.01 brings it near the per-iteration response dt / (M l (1 + alpha))
of the slow particles, alpha ~ 100).

This module is a measurement harness, not a solver option: G is evaluated by calling the
two-thread kernel ``pseudo_iterations_half`` with one iteration per call (about a third dearer
per evaluation than an iteration inside one call: the per-call set-up), and the mixing runs
in numpy. Iteration counts and true errors (against a tightly converged reference solve of
the same workspace) are what it measures; its CPU times are those of the harness.

``icedrift bench mevp-anderson`` captures solves of the storm's first hour
(``forecast.bench.bohai_mevp.capture_solve``), solves each to a reference and prints the
true velocity error after a number of evaluations for the plain iteration and the
Anderson variants, and the stopping-rule comparison at error bounds 2e-4 and 5e-5 m/s.
"""
from __future__ import annotations

import cmath
import copy
import os
import time

import numba
import numpy as np

from . import benchmark

FIELDS = ("u", "v", "s11", "s22", "s12")
MARKS = (10, 20, 40, 60, 80, 100, 120, 150, 200, 250, 300)


class FixedPointMap:
    """G of one captured solve: one mEVP pseudo-iteration of ``pseudo_iterations_half`` on
    the active set and the half lists of the workspace's start, at ``alpha_scale``."""

    def __init__(self, rheology, work, dt, params, alpha_scale=None):
        self.rheology, self.work, self.dt, self.params = rheology, work, dt, params
        self.alpha_scale = rheology.alpha_scale if alpha_scale is None else float(alpha_scale)
        self.ghost_offset = rheology._ghost_offset(work)
        self.active, self.inactive, _ = rheology.active_set(work, dt, params, self.ghost_offset)
        self.lists = rheology._half_lists(work, self.inactive, numba.get_num_threads())
        if self.lists is None:
            raise ValueError("the workspace's lists are not symmetric (no half lists)")
        n = work.n_real
        self.history = np.zeros(20000)
        self.error_history = np.zeros(20000)
        self.relaxation = np.empty(n)
        self.velocity_per_stress = dt / (work.mass_density[:n] * work.smoothing_length[:n])   # m/s per N/m

    def run(self, work, iterations, tolerance=1e-30, alpha_scale=None, min_iterations=None):
        """``pseudo_iterations_half`` on ``work`` in place (error rule, no stall test), as
        the solve calls it (``ViscousPlastic._run_half``): (iterations, rms increment, error
        estimate); relaxation receives alpha_k."""
        from solver.rheology import viscous_plastic as vp

        return self.rheology._run_half(
            work, self.dt, self.params, self.lists, self.ghost_offset, vp.MEVP,
            self.alpha_scale if alpha_scale is None else alpha_scale,
            iterations if min_iterations is None else min_iterations, iterations, tolerance,
            self.history, self.relaxation, self.inactive, True, self.error_history)

    def state(self, work) -> np.ndarray:
        k = self.active
        return np.concatenate([getattr(work, name)[k] for name in FIELDS])

    def load(self, work, x) -> None:
        k = self.active
        for i, name in enumerate(FIELDS):
            getattr(work, name)[k] = x[i * k.size:(i + 1) * k.size]


def _trimmed_rms(scaled, keep):
    """The kernel's trimmed E (``_trimmed_rms`` of solver.rheology.viscous_plastic): the rms
    of the ``keep`` smallest of ``scaled``."""
    from solver.rheology import viscous_plastic as vp

    return float(vp._trimmed_rms(scaled, np.zeros(scaled.size, np.bool_), scaled.size, keep))


def anderson(problem: FixedPointMap, depth=5, tolerance=2e-4, max_evaluations=500, stress_weight=0.01,
             regularisation=1e-10, plain_after=None, restart_every=0, restart_growth=None, damping=1.0,
             alpha_scale=None, reference=None, min_iterations=10, check_every=10):
    """AA(depth) on ``problem`` from its workspace's start until the error estimate is
    below ``tolerance`` (m/s) or ``max_evaluations`` evaluations of G.

    The estimate is the plain rule's E = rms_k alpha_k |f_v,k| on the residual of the
    iterate just evaluated (f_v = G_v(x) - x_v, the increment a plain iteration from x
    would make), trimmed as the kernel trims it every ``check_every`` evaluations: the
    same linear-contraction bound alpha |dV| as for the plain iteration, now applied at
    the accelerated iterate. depth = 0 is the plain iteration (one call per iteration).
    ``plain_after``: drop the history and iterate plainly from that evaluation on;
    ``restart_every``: drop the history every that many evaluations; ``restart_growth``: drop
    it when |W f| exceeds that factor times its smallest value so far. ``damping`` b < 1:
    x_{p+1} = (1 - b) (x_p - dX gamma) + b (G(x_p) - dG gamma) (Walker and Ni's mixing
    parameter; dX the differences of the iterates). The least-squares
    normal matrix is regularised by ``regularisation`` times its mean diagonal (an
    ill-conditioned history then gives small, not wild, coefficients).

    Returns (evaluations, work, estimate, trace) with trace rows (evaluation, untrimmed E,
    and with ``reference`` (u, v) the rms and max |V - V_ref| of G's output over the
    iterated particles)."""
    work = copy.deepcopy(problem.work)
    active = problem.active
    n = active.size
    weight = np.concatenate([np.ones(2 * n), np.tile(stress_weight * problem.velocity_per_stress[active], 3)])
    keep = n - int(problem.rheology.error_exclude * n)
    x = problem.state(work)
    d_f, d_g, d_x = [], [], []
    f_last = g_last = x_last = None
    smallest = np.inf
    estimate = np.inf
    trace = []
    evaluations = 0
    for p in range(max_evaluations):
        problem.load(work, x)
        problem.run(work, 1, alpha_scale=alpha_scale)
        evaluations = p + 1
        g = problem.state(work)
        f = g - x
        scaled = problem.relaxation[active] * np.hypot(f[:n], f[n:2 * n])
        plain_estimate = float(np.sqrt(np.mean(scaled ** 2)))
        estimate = plain_estimate
        if evaluations >= min_iterations and evaluations % check_every == 0:
            estimate = min(estimate, _trimmed_rms(scaled, keep))
        row = [evaluations, plain_estimate]
        if reference is not None:
            error = np.hypot(g[:n] - reference[0][active], g[n:2 * n] - reference[1][active])
            row += [float(np.sqrt(np.mean(error ** 2))), float(error.max())]
        trace.append(row)
        if evaluations >= min_iterations and estimate < tolerance:
            x = g
            break
        fw = f * weight
        size = float(np.linalg.norm(fw))
        grown = restart_growth is not None and size > restart_growth * smallest
        smallest = min(smallest, size)
        if (restart_every and p % restart_every == 0) or (plain_after is not None and p >= plain_after) or grown:
            d_f.clear()
            d_g.clear()
            d_x.clear()
            f_last = None
        if depth > 0 and f_last is not None and (plain_after is None or p < plain_after):
            d_f.append(fw - f_last)
            d_g.append(g - g_last)
            d_x.append(x - x_last)
            if len(d_f) > depth:
                d_f.pop(0)
                d_g.pop(0)
                d_x.pop(0)
        f_last, g_last, x_last = fw, g, x
        if d_f:
            F = np.array(d_f).T
            normal = F.T @ F
            normal += (regularisation * np.trace(normal) / normal.shape[0] + 1e-300) * np.eye(normal.shape[0])
            gamma = np.linalg.solve(normal, F.T @ fw)
            mixed = g - np.array(d_g).T @ gamma
            if damping != 1.0:
                mixed = damping * mixed + (1.0 - damping) * (x - np.array(d_x).T @ gamma)
            x = mixed
        else:
            x = g if damping == 1.0 else x + damping * f
    problem.load(work, x)
    return evaluations, work, estimate, np.array(trace)


def reference_solve(problem: FixedPointMap, iterations=4000, alpha_scale=0.5):
    """(work, estimate): ``iterations`` plain iterations at c~ ``alpha_scale`` (no stop)."""
    work = copy.deepcopy(problem.work)
    _, _, estimate = problem.run(work, iterations, alpha_scale=alpha_scale)
    return work, float(estimate)


def velocity_error(problem, work, reference) -> tuple[float, float]:
    """rms and max |V - V_ref| (m/s) over the iterated particles."""
    k = problem.active
    error = np.hypot(work.u[k] - reference.u[k], work.v[k] - reference.v[k])
    return float(np.sqrt(np.mean(error ** 2))), float(error.max())


def linear_spectrum(alpha_scale, stiffness_max=1e5, stiffness=(0.0, 1e1, 1e3, 1e5)):
    """Eigenvalues (modulus, argument) of the linearised mEVP iteration for one mode of the
    viscous operator, s = dt zeta k^2 / M (dimensionless), no drag, alpha = beta =
    c~ pi sqrt(s_max): w' = (1 - 1/alpha) w - (s / alpha) v, (alpha + 1) v' = alpha v + w'
    (w = dt div sigma / M). Returns (alpha, [(s, |lambda|, arg lambda)]) for the eigenvalue of
    positive argument: every mode lies on |lambda| = sqrt((alpha - 1) / (alpha + 1)), the
    arguments growing with s (to 1.84 rad at s_max for c~ 0.2, 0.65 rad for c~ 0.5)."""
    alpha = alpha_scale * np.pi * np.sqrt(stiffness_max)
    out = []
    for s in stiffness:
        w_row = [-(s / alpha), 1.0 - 1.0 / alpha]
        matrix = np.array([[(alpha + w_row[0]) / (alpha + 1.0), w_row[1] / (alpha + 1.0)], w_row])
        top = max(np.linalg.eigvals(matrix), key=lambda e: e.imag)
        out.append((float(s), round(float(abs(top)), 5), round(cmath.phase(top), 3)))
    return round(float(alpha), 1), out


def _load():
    return round(os.getloadavg()[0], 2)


@benchmark("mevp-anderson")
def mevp_anderson(quick: bool) -> dict:
    """Plain mEVP against Anderson acceleration on captured storm solves: true velocity
    error after a number of evaluations of G, and the evaluations each needs to stop at
    error bounds 2e-4 and 5e-5 m/s, against a 4,000-iteration reference at c~ 0.5."""
    from .bohai_mevp import capture_solve

    calls = (10,) if quick else (5, 10, 20)
    variants = {"plain": dict(depth=0), "AA5": dict(depth=5), "AA5, plain from 40": dict(depth=5, plain_after=40)}
    if not quick:
        variants.update({"AA5 stress weight dt/(M l)": dict(depth=5, stress_weight=1.0),
                         "plain c~0.5": dict(depth=0, alpha_scale=0.5),
                         "AA5 c~0.5": dict(depth=5, alpha_scale=0.5)})
    out = {"linear_spectrum": {f"c~{c}": linear_spectrum(c) for c in (0.2, 0.5)}}
    for call in calls:
        rheology, work, dt, params = capture_solve(call)
        problem = FixedPointMap(rheology, work, dt, params)
        t0 = time.perf_counter()
        ref, ref_estimate = reference_solve(problem, 2000 if quick else 4000)
        entry = {"active": int(problem.active.size), "reference_estimate": ref_estimate,
                 "reference_seconds": round(time.perf_counter() - t0, 1), "trace": {}, "stops": {}}
        for name, options in variants.items():
            _, _, _, trace = anderson(problem, tolerance=1e-30, max_evaluations=max(MARKS),
                                      reference=(ref.u, ref.v), **options)
            entry["trace"][name] = {m: f"{trace[m - 1, 2]:.3g}" for m in MARKS}
            for bound in (2e-4, 5e-5):
                done, result, estimate, _ = anderson(problem, tolerance=bound, **options)
                rms, largest = velocity_error(problem, result, ref)
                entry["stops"][f"{name}, E < {bound:g}"] = {"evaluations": done, "estimate": f"{estimate:.3g}",
                                                            "true_rms": f"{rms:.3g}", "true_max": f"{largest:.3g}"}
        trial = copy.deepcopy(work)
        load = _load()
        c0 = time.process_time()
        problem.run(trial, 20)
        per_iteration = (time.process_time() - c0) / 20
        c0 = time.process_time()
        for _ in range(20):
            problem.run(trial, 1)
        per_call = (time.process_time() - c0) / 20
        entry["cpu_ms_per_iteration"] = {"in_one_call": round(per_iteration * 1e3, 2),
                                         "one_call_each": round(per_call * 1e3, 2), "load_average": load}
        out[f"call_{call}"] = entry
    return out
