"""The Anderson-acceleration harness of forecast.bench.mevp_anderson on a small walled
patch: its plain iteration is the kernel's, and its accelerated iteration reaches the same
fixed point (the storm measurements take minutes: docs/bench/mevp-anderson.md)."""
import copy

import numba
import numpy as np
import pytest

from forecast.bench import discover
from forecast.bench.mevp_anderson import FixedPointMap, anderson, linear_spectrum, reference_solve
from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

SPACING = 2000.0

pytestmark = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2,
                                reason="the harness drives the two-thread half-list kernel")


def _problem(n_side=10, wind=3.0, delta_min=1e-6):
    """A jittered patch (compact ice west, loose ice east) in a walled box, one step in,
    with the error rule at c~ 0.2 as the storm runs it. At the defaults (light wind,
    Delta_min 1e-6 1/s: the ice viscous, the problem smooth) the plain iteration converges
    to rounding; at wind 15 m/s and the default Delta_min the compact ice is plastic against
    the east wall and neither plain mEVP nor Anderson settles below about 1e-5 m/s."""
    rng = np.random.default_rng(3)
    state = lattice_state(n_side, n_side, SPACING, thickness=lambda x, y: 0.5 + 0.2 * np.sin(x / 5000.0),
                          concentration=lambda x, y: np.where(x < n_side * SPACING / 2, 0.97, 0.6), lat=60.0)
    state.x += rng.uniform(-0.1, 0.1, state.n) * SPACING
    state.y += rng.uniform(-0.1, 0.1, state.n) * SPACING
    rheology = make_rheology("viscous-plastic", stopping="error", alpha_scale=0.2, error_tolerance=1e-6,
                             tolerance=1e-30)
    box = (0.0, 0.0, n_side * SPACING, n_side * SPACING)
    model = DynamicsModel(IceParams(delta_min=delta_min), rheology, kernel="gaussian", walls=box, parallel_threshold=0)
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=wind, v_air=-wind / 3.0, u_water=0.1, v_water=0.05)
    model.step(state, forcing, 600.0)
    work = model._prepare(state)
    model._load_forcing(work, state, forcing, model._cache["index"], 600.0)
    work.u_old[:] = work.u[:work.n_real]
    work.v_old[:] = work.v[:work.n_real]
    return FixedPointMap(rheology, work, 600.0, model.params)


def test_plain_harness_iteration_is_the_kernels():
    problem = _problem()
    assert problem.inactive.size == 0      # tolerance 1e-30: every particle iterated
    _, harness, _, _ = anderson(problem, depth=0, tolerance=1e-30, max_evaluations=30)
    kernel = copy.deepcopy(problem.work)
    problem.run(kernel, 30)
    # one iteration per call repeats the same arithmetic on the same operands (no frozen
    # particles, whose stress the kernel would re-evaluate per call): the same bits
    for name in ("u", "v", "s11", "s22", "s12"):
        assert np.array_equal(getattr(harness, name)[:problem.work.n_real],
                              getattr(kernel, name)[:problem.work.n_real]), name


def _largest_difference(problem, a, b):
    n = problem.work.n_real
    return float(np.max(np.hypot(a.u[:n] - b.u[:n], a.v[:n] - b.v[:n])))


def test_anderson_reaches_the_plain_fixed_point_in_fewer_evaluations():
    problem = _problem()
    reference, estimate = reference_solve(problem, 4000)
    assert estimate < 1e-15                 # converged to rounding (3e-17 m/s)
    plain, _, _, _ = anderson(problem, depth=0, tolerance=1e-10, max_evaluations=3000, alpha_scale=0.5)
    done, result, bound, _ = anderson(problem, depth=5, tolerance=1e-10, max_evaluations=3000, alpha_scale=0.5)
    assert bound < 1e-10 and np.isfinite(result.u).all()
    # the estimate is an rms; the largest particle error is 8-11 times it for both the plain
    # and the accelerated iterate here (1.1e-9 and 4e-10 m/s at 1e-10): 1e-8 m/s allows 100
    assert _largest_difference(problem, result, reference) < 1e-8
    # 540 evaluations against 1,170 plain at c~ 0.5 (the smooth problem, where the
    # acceleration pays): fewer than three quarters of them leaves room for rounding
    assert done < 0.75 * plain


def test_history_restarts_and_damping_keep_the_fixed_point():
    problem = _problem()
    reference, _ = reference_solve(problem, 4000)
    for options in ({"restart_every": 6}, {"plain_after": 40}, {"restart_growth": 1.0}, {"damping": 0.8}):
        done, result, bound, _ = anderson(problem, depth=5, tolerance=1e-10, max_evaluations=3000, **options)
        assert bound < 1e-10, options
        assert _largest_difference(problem, result, reference) < 1e-8, options    # as above


def test_compact_ice_against_a_wall_stays_finite():
    problem = _problem(wind=15.0, delta_min=2e-9)
    for depth in (3, 10):
        _, result, bound, trace = anderson(problem, depth=depth, tolerance=1e-30, max_evaluations=500)
        assert np.isfinite(trace[:, 1]).all() and np.isfinite(bound)
        for name in ("u", "v", "s11", "s22", "s12"):
            assert np.isfinite(getattr(result, name)).all(), (depth, name)


def test_linear_spectrum_is_a_circle():
    alpha, modes = linear_spectrum(0.2)
    radius = np.sqrt((alpha - 1.0) / (alpha + 1.0))
    # every mode has the same modulus (to the 5 decimals returned), the arguments grow with s
    assert all(abs(m - radius) < 2e-5 for _, m, _ in modes)
    assert [a for _, _, a in modes] == sorted(a for _, _, a in modes)


def test_bench_is_registered():
    assert "mevp-anderson" in discover()
