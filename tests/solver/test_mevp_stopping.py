"""mEVP stopping on the error estimate (ViscousPlastic.stopping = "error";
solver/rheology/viscous_plastic.py, docs/bench/mevp-relaxation.md).

The estimate E_p = rms_k alpha_k |V_k^{p+1} - V_k^p| is the distance to the fixed point
of a linear contraction with rate 1 - 1/alpha; the increment rule stops at an rms
increment, which understates the error by about alpha. Workspace: the 9 x 9 walled patch
of tests/solver/test_mevp_kernel.py (compact ice with alpha ~ 60 west, loose ice east),
600 s step."""
from __future__ import annotations

import copy
import dataclasses
import importlib.util
from pathlib import Path

import numba
import numpy as np
import pytest

from solver.rheology import make_rheology

# the workspace of the kernel test (tests run with --import-mode=importlib: no sibling imports)
_spec = importlib.util.spec_from_file_location("_mevp_kernel_case", Path(__file__).with_name("test_mevp_kernel.py"))
_kernel_case = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_kernel_case)
_workspace = _kernel_case._workspace

DT = 600.0


@pytest.fixture(scope="module")
def case():
    model, rheology, work = _workspace("gaussian", True)
    base = dataclasses.replace(rheology, min_iterations=1, max_iterations=20000)
    reference = copy.deepcopy(work)
    # the tightest this patch converges to: the increment stalls at ~2e-6 m/s (alpha ~ 60,
    # so ~1e-4 m/s from a fixed point at the worst particles) and the iterate wanders
    # by ~3e-6 m/s rms (measured: the 1e-5 error-rule solve is 3.5e-6 from it)
    dataclasses.replace(base, tolerance=1e-14).solve(reference, DT, model.params)
    return model, base, work, reference


def _solve(case, **options):
    model, base, work, _ = case
    w = copy.deepcopy(work)
    stats: dict = {}
    history = np.zeros(base.max_iterations)
    done, residual, warnings = dataclasses.replace(base, **options).solve(w, DT, model.params, history, stats)
    return w, done, residual, warnings, stats, history


def _rms_error(w, reference):
    n = w.n_real
    return float(np.sqrt(np.mean((w.u[:n] - reference.u[:n]) ** 2 + (w.v[:n] - reference.v[:n]) ** 2)))


@pytest.mark.parametrize("tolerance", [1e-3, 1e-4])
def test_error_rule_bounds_the_error_the_increment_rule_does_not(case, tolerance):
    """At the same number in m/s, the error rule leaves an rms velocity error below it and
    the increment rule one far above it (measured: 0.34 and 0.36 of it against 12 and 25
    times it). The two tolerances are 10 and 100 times the reference's own wander."""
    reference = case[3]
    w, done, _, warnings, stats, _ = _solve(case, stopping="error", error_tolerance=tolerance)
    assert not warnings and stats["error_estimate"] < tolerance
    assert _rms_error(w, reference) < tolerance, _rms_error(w, reference)
    w_inc, done_inc, residual, _, _, _ = _solve(case, stopping="increment", tolerance=tolerance)
    assert residual < tolerance
    # 5: half the smallest measured ratio (12); it is of the order of alpha (~60 here)
    assert _rms_error(w_inc, reference) > 5 * tolerance, _rms_error(w_inc, reference)
    assert done > done_inc


def test_error_history_is_the_alpha_scaled_increment(case):
    """E_p lies between alpha_min r_p and alpha_max r_p at every iteration (r_p: the rms
    increment of ``history``), and without trimming the solve stops at the first
    p >= min_iterations with E_p below the tolerance."""
    model, base, work, _ = case
    _, done, _, _, stats, history = _solve(case, stopping="error", error_tolerance=1e-4, error_exclude=0.0)
    estimate = stats["error_history"]
    r = history[:done]
    assert estimate.shape == (done,)
    alpha_max = 1e4   # alpha of this patch is <= ~60 at 600 s; 1e4 only excludes an unscaled or garbage E
    # 1 - 1e-12: rounding of the two sums over 81 particles
    assert np.all(estimate >= base.alpha_min * r * (1 - 1e-12))
    assert np.all(estimate <= alpha_max * r)
    assert np.all(estimate[base.min_iterations - 1:-1] >= 1e-4) and estimate[-1] < 1e-4
    assert stats["error_estimate"] == estimate[-1]


def test_increment_rule_is_the_default_and_unchanged(case):
    """stopping defaults to "increment": the same iterations and bit-identical fields as
    the rule written out (tolerance on history)."""
    assert make_rheology("viscous-plastic").stopping == "increment"
    w, done, residual, _, stats, history = _solve(case, tolerance=1e-5)
    # 1e-5 is the tolerance handed to the solve: the stopping rule itself, compared exactly
    assert residual < 1e-5 and np.all(history[:done - 1] >= 1e-5)
    assert np.isnan(stats["error_estimate"])


def test_trimmed_estimate_stops_no_later(case):
    """Leaving out the 10 % largest alpha_k |dV_k| (tested every 10 iterations) can only
    stop earlier; when it does, it stops on a multiple of 10 with the trimmed estimate
    below the tolerance."""
    _, done_all, _, _, _, _ = _solve(case, stopping="error", error_tolerance=1e-4, error_exclude=0.0)
    _, done, _, warnings, stats, _ = _solve(case, stopping="error", error_tolerance=1e-4, error_exclude=0.1)
    assert done <= done_all and not warnings
    # 1e-4 is the error_tolerance handed to the solve: the stopping rule itself
    assert stats["error_estimate"] < 1e-4
    if done < done_all:
        assert done % 10 == 0


def test_serial_and_parallel_agree(case):
    """The one-thread twin and the parallel kernel give the same error estimates over 30
    iterations (reductions in another order: ~1e-15 relative a sum; 1e-9 leaves room for
    30 iterations of growth and is far below the 1e-2 a changed alpha makes)."""
    before = numba.get_num_threads()
    results = []
    for threads in (1, min(2, numba.config.NUMBA_NUM_THREADS)):
        numba.set_num_threads(threads)
        try:
            results.append(_solve(case, stopping="error", error_tolerance=1e-12, max_iterations=30))
        finally:
            numba.set_num_threads(before)
    one, two = results[0][4]["error_history"], results[1][4]["error_history"]
    assert one.shape == two.shape == (30,)
    # 1e-9: reordered reductions grown over 30 iterations, far below a changed alpha's 1e-2 (docstring)
    assert np.all(np.abs(one - two) <= 1e-9 * one)


def test_cap_warns_and_settings_are_checked(case):
    w, done, _, warnings, stats, _ = _solve(case, stopping="error", error_tolerance=1e-9, max_iterations=20)
    assert done == 20 and warnings and "error estimate" in warnings[0]
    assert np.all(np.isfinite(w.u)) and stats["error_estimate"] >= 1e-9
    for bad in ({"stopping": "residual"}, {"error_tolerance": 0.0}, {"error_exclude": 0.5}, {"fallback_alpha_scale": 0.0},
                {"error_exclude": -0.1}, {"error_check_every": 0}):
        with pytest.raises(ValueError):
            make_rheology("viscous-plastic", **bad)


def test_fallback_redoes_the_step_from_its_start(case):
    """A capped error-rule solve at c~ below ``fallback_alpha_scale`` is redone from the
    step's start at the fallback c~: the fields equal those of a direct solve at that c~
    bit for bit, the iterations are both solves', and it warns; None never redoes."""
    options = dict(stopping="error", error_tolerance=1e-9, max_iterations=20)
    w, done, _, warnings, stats, _ = _solve(case, alpha_scale=0.2, **options)
    direct, done_direct, *_ = _solve(case, alpha_scale=0.5, **options)
    assert done == 40 and done_direct == 20 and stats["fallback_iterations"] == 20
    assert any("redone at 0.5" in m for m in warnings)
    for name in ("u", "v", "s11", "s22", "s12"):
        assert np.array_equal(getattr(w, name), getattr(direct, name)), name
    _, done_none, _, warnings_none, stats_none, _ = _solve(case, alpha_scale=0.2, fallback_alpha_scale=None,
                                                           **options)
    assert done_none == 20 and stats_none["fallback_iterations"] == 0
    assert not any("redone" in m for m in warnings_none)


STALL_CAP = 2000   # long enough that the stall test, not the cap, ends the stalling solve below


@pytest.mark.parametrize("pair_lists,tolerance", [("full", 1e-4), ("half", 2e-4)])
def test_no_stall_leaves_the_solve_bit_identical(case, pair_lists, tolerance):
    """Where E keeps falling, the stall test never fires: the c~ 0.2 solve to 1e-4 m/s on the
    full lists (321 iterations, E oscillating as it falls) gives the same iterations and
    bit-identical fields with the default stall_window as with the test off
    (stall_window = 0); on the half lists (two threads) to 2e-4 m/s (261 iterations).
    At c~ 0.2 this patch's iteration amplifies rounding (1e-16 relative to 6e-4 in 200
    iterations), so where it stops near 1e-4 m/s depends on the order of the sums: 321
    iterations on the full lists, 363 and 422 on the half lists before and after the
    per-particle rows of docs/bench/mevp-per-particle.md, where E then levels off
    (m_390 = 0.97 m_340) and the stall test fires, as it should."""
    options = dict(stopping="error", alpha_scale=0.2, error_tolerance=tolerance, max_iterations=STALL_CAP,
                   pair_lists=pair_lists)
    w, done, _, warnings, stats, _ = _solve(case, **options)
    off, done_off, _, warnings_off, stats_off, _ = _solve(case, stall_window=0, **options)
    # the test was evaluated: at least one multiple of 10 with p - W >= min_iterations
    assert done >= case[1].min_iterations + 50 + 10
    assert done == done_off < STALL_CAP and not warnings and not warnings_off
    assert not stats["stalled"] and stats["fallback_iterations"] == 0
    for name in ("u", "v", "s11", "s22", "s12"):
        assert np.array_equal(getattr(w, name), getattr(off, name)), name
    assert np.array_equal(stats["error_history"], stats_off["error_history"])


def test_stall_ends_the_first_solve_and_redoes_it(case):
    """At 1e-8 m/s the patch's E stalls near 1e-4 m/s (the reference's own wander): the
    c~ 0.2 solve stops at the first multiple of 10 where the running minimum m_p of E is
    above 0.95 m_{p-50} (predicted from the same solve with the test off), well before
    the cap, and the step is redone from its start at c~ 0.5, bit-identical to a direct
    solve there (the fallback solve is not tested for a stall)."""
    options = dict(stopping="error", error_tolerance=1e-8, max_iterations=STALL_CAP)
    _, _, _, _, plain, _ = _solve(case, alpha_scale=0.2, stall_window=0, fallback_alpha_scale=None, **options)
    least = np.minimum.accumulate(plain["error_history"])
    base = case[1]
    predicted = next(p for p in range(10, STALL_CAP + 1, 10)
                     if p - 50 >= base.min_iterations and least[p - 1] > 0.95 * least[p - 51])
    assert predicted < STALL_CAP // 2
    w, done, _, warnings, stats, _ = _solve(case, alpha_scale=0.2, **options)
    direct, done_direct, *_ = _solve(case, alpha_scale=0.5, **options)
    assert stats["stalled"] and stats["fallback_iterations"] == predicted
    assert done == predicted + done_direct
    assert any("stalled above" in m and "redone at 0.5" in m for m in warnings)
    for name in ("u", "v", "s11", "s22", "s12"):
        assert np.array_equal(getattr(w, name), getattr(direct, name)), name
        assert np.all(np.isfinite(getattr(w, name))), name


def test_stall_needs_the_fallback_and_settings_are_checked(case):
    """Without a fallback (None) the stall test is off and the solve runs to the cap, as
    before; bad stall settings are refused."""
    options = dict(stopping="error", alpha_scale=0.2, error_tolerance=1e-8, max_iterations=600)
    _, done, _, _, stats, _ = _solve(case, fallback_alpha_scale=None, **options)
    assert done == 600 and not stats["stalled"]
    for bad in ({"stall_window": -1}, {"stall_factor": 0.0}, {"stall_factor": 1.5}):
        with pytest.raises(ValueError):
            make_rheology("viscous-plastic", **bad)
