"""forecast.bench.assembled_vp: the VP step assembled as a sparse system agrees with the
kernels, and mEVP converges to that system's solution (the backward-Euler VP step).

The patch is a jittered 10 x 10 lattice with compact and loose ice in a walled box (mirror
ghosts with the wall reaction on every side), the Bonet-Lok correction on and Coriolis and
water drag in the local update: every term the assembly carries is exercised."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forecast.bench import assembled_vp as av
from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

SPACING = 2000.0
DT = 600.0


@pytest.fixture(scope="module")
def problem():
    n_side = 10
    rng = np.random.default_rng(5)
    state = lattice_state(n_side, n_side, SPACING, thickness=lambda x, y: 0.5 + 0.2 * np.sin(x / 5000.0),
                          concentration=lambda x, y: np.where(x < n_side * SPACING / 2, 0.97, 0.6), lat=60.0)
    state.x += rng.uniform(-0.1, 0.1, state.n) * SPACING
    state.y += rng.uniform(-0.1, 0.1, state.n) * SPACING
    rheology = make_rheology("viscous-plastic", max_iterations=300, stopping="error", error_tolerance=1e-4)
    box = (0.0, 0.0, n_side * SPACING, n_side * SPACING)
    model = DynamicsModel(IceParams(), rheology, kernel="wendland", gradient_correction=True, walls=box,
                          parallel_threshold=0)
    model.initialise(state)
    # wind into the east wall, so that the wall reaction of the ghosts is non-zero there
    forcing = uniform_forcing(state.n, u_air=15.0, v_air=-5.0, u_water=0.1, v_water=0.05)
    model.step(state, forcing, DT)
    work = model._prepare(state)
    model._load_forcing(work, state, forcing, model._cache["index"], DT)
    n = work.n_real
    work.u_old[:] = work.u[:n]
    work.v_old[:] = work.v[:n]
    return av.problem_from_workspace(work, rheology, model.params, DT)


def test_the_problem_has_what_the_assembly_must_carry(problem):
    assert problem["ghost_parent"].size > 0 and problem["corrected"]
    step = av.AssembledStep(problem)
    assert np.abs(step.wall[0]).max() > 0.0         # the wall reaction is in the constant
    assert np.abs(problem["coriolis"]).max() > 0.0


def _oblique(problem: dict) -> dict:
    """The problem with every ghost's reflection turned 20 degrees off its wall: the box's
    reflections are axis-aligned (Q12 = 0), a coast's are not, and a slip in a Q12 term
    shows only there. Both sides of the comparison read the same Q."""
    q = problem["ghost_reflection"].copy()
    # Q = I - 2 n n^T; an axis-aligned Q has n along x (Q11 = -1) or y (Q22 = -1)
    angle = np.where(q[:, 0] < 0, 0.0, np.pi / 2) + np.radians(20.0)
    nx, ny = np.cos(angle), np.sin(angle)
    q[:, 0], q[:, 1], q[:, 2] = 1 - 2 * nx * nx, -2 * nx * ny, 1 - 2 * ny * ny
    return {**problem, "ghost_reflection": q}


@pytest.mark.parametrize("reflection", ["box", "oblique"])
def test_assembled_explicit_pass_is_the_kernels(problem, reflection):
    if reflection == "oblique":
        problem = _oblique(problem)
    # one explicit pass from a velocity field with shear and divergence everywhere: the same
    # arithmetic in another order, so the two differ by rounding. The pass moves V by
    # O(0.1-1 m/s) (the explicit step is far beyond its stability limit at 600 s); 1e-9 of
    # that is six orders above double rounding of the ~25-term pair sums and far below any
    # slip in a sign, a factor or a ghost's reflection (each of those moves it by >= 1e-3).
    n = problem["n_real"]
    rng = np.random.default_rng(2)
    u = problem["u"][:n] + 0.05 * np.sin(problem["x"][:n] / 3000.0) + rng.normal(0, 0.01, n)
    v = problem["v"][:n] + 0.05 * np.cos(problem["y"][:n] / 4000.0) + rng.normal(0, 0.01, n)
    ue, ve = av.kernel_explicit_step(problem, u, v)
    ua, va = av.AssembledStep(problem).explicit_step(u, v)
    moved = av.rms_speed(ue - u, ve - v)
    assert moved > 1e-3
    assert av.rms_speed(ua - ue, va - ve) <= 1e-9 * moved


def test_mevp_converges_to_the_assembled_backward_euler_step(problem):
    # the mEVP fixed point is the backward-Euler VP step (Kimmritz et al. 2015), so one exact
    # Picard step (sparse LU at the frozen viscosities) from a long mEVP solve moves it little.
    # mEVP creeps here (its error estimate alpha |dV| is 2.0e-3 m/s after 300 iterations,
    # 7.1e-5 after 20,000, 2026-12-15), and the Picard step from it moves V by a tenth of that
    # estimate (7.3e-6 m/s): the bound is the estimate itself, with that factor 10 as margin.
    # A solve stopped early is measurably further: after 20 iterations the step moves it more
    # than 10 x as far (measured 5e-3 m/s, against 7e-6).
    u, v, done, estimate, _ = av.mevp_solve(problem, 0.0, 20000)
    assert done == 20000 and estimate < 2e-4
    step = av.AssembledStep(problem)
    picard = av.picard_steps(step, u, v, 1)[0]
    assert picard["relative_residual"] < 1e-10
    assert picard["change_m_s"] <= estimate
    u20, v20, _, _, _ = av.mevp_solve(problem, 0.0, 20)
    early = av.picard_steps(step, u20, v20, 1)[0]
    assert early["change_m_s"] > 10 * picard["change_m_s"]


def test_measure_on_a_captured_seed_solve(tmp_path):
    from forecast.bench import bohai_peak as bp

    state = tmp_path / "seed.pkl"
    bp.capture_state(1.0, state, scene=av.SEED)
    problem = av.capture_problem(state, 2, scene=av.SEED)
    assert problem["n_real"] == 49 and problem["numerics"]["method"] == "mevp"
    r = av.measure(problem, picard=1, reference_tolerance=1e-6, reference_cap=5000)
    assert r["matrix"]["unknowns"] == 98 and r["matrix"]["nonzeros"] > 98
    # the same rounding bound as the explicit-pass test above
    assert r["explicit_pass"]["assembled_minus_kernel_m_s"] <= 1e-9 * max(r["explicit_pass"]["kernel_change_m_s"],
                                                                           1e-6)
    assert r["picard"][0]["relative_residual"] < 1e-10
    assert "300" in r["caps"]
    assert len(av.summary_lines(r)) == 4 + len(r["caps"]) + len(r["multigrid"]) + len(r["picard"])
    # GMRES from zero on this 98-unknown system: its distance to the LU solution falls restart by restart
    after = r["multigrid"]["gmres, no preconditioner"]["after_restarts"]
    assert len(after) >= 1 and after[-1][1] < after[0][1] or after[0][0] < 1e-10


def test_capture_past_the_last_solve_says_so(tmp_path):
    from forecast.bench import bohai_peak as bp

    state = tmp_path / "seed.pkl"
    bp.capture_state(0.25, state, scene=av.SEED)
    with pytest.raises(RuntimeError, match="fewer than"):
        av.capture_problem(state, 10 ** 6, scene=av.SEED, hours=0.25)
