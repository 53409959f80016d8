"""The viscous-plastic step as an assembled sparse system: what a multigrid or direct solve
would cost the Bohai storm (docs/bench/bohai-assembled.md, issue 7 section 4).

docs/bench/bohai-cap.md names a solver preconditioned across scales as what the 5-minute
Bohai target would need. This module measures that path on a captured solve instead of
arguing it. With the viscosities zeta_k, eta_k, the replacement pressure P_r,k and the water
drag D_k frozen at a velocity field V (a Picard linearisation, Zhang and Hibler 1997), the
backward-Euler VP step that mEVP converges to is the sparse linear system

    (1 + D_k) V_k - (dt f / 2) J V_k - dt (div sigma(V) / M)_k
        = V^n_k + dt (b_k + a0_k) + D_k R U_w,k + (dt f / 2) J V^n_k,

J (u, v) = (v, -u), with the strain rates of seed eq. 15 (kernel gradients with the
Bonet-Lok correction), the stress divergence of seed eq. 13 and the mirror ghosts
(V_g = Q V_p, sigma_g = Q sigma_p Q, the wall reaction in the constant a0) as the kernels
(``solver.rheology.viscous_plastic.pseudo_iterations``) evaluate them. It is assembled
with scipy.sparse from the captured workspace as the product D diag(1/M^2) T S G of the
gradient G, the per-particle stress law S, the ghost map T and the divergence D.

:func:`measure` checks the assembly against one explicit kernel pass (the same arithmetic,
so the difference is rounding), converges mEVP tightly as the reference, and times what an
assembled solver needs: the matrix product, an algebraic multigrid hierarchy (pyamg's
smoothed aggregation, where pyamg is installed: it is not a dependency of the product, so
install it in the benchmark environment, ``pip install pyamg==5.3.0``), and exact Picard
steps by sparse LU (SuperLU through scipy). Every solve here iterates every particle (no
active set), so that all of them answer the same equations.

``python -m forecast.bench.assembled_vp STATE [--solve N] [--picard K] [--set KEY=VALUE] [--json FILE]``:
STATE is a checkpoint folder (``<out>/.work/checkpoint``) or a pickled state of
``bohai_peak.capture_state``; the N-th solve of the replay from it is captured.
``icedrift bench bohai-assembled``: the +5 h peak state of ``bohai-peak`` (cached as there);
quick: the seed case after 1 h.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from . import benchmark

SEED = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999" / "scene.toml"
#: the reference mEVP solve: error estimate bound (m/s) and iteration cap. The Bohai solves
#: stall near 1e-4 m/s (docs/bench/bohai-assembled.md), so the cap is what ends them there.
REFERENCE_TOLERANCE = 2e-6
REFERENCE_CAP = 20000
_WORK_FIELDS = ("n_real", "x", "y", "u", "v", "u_old", "v_old", "mass", "mass_density", "smoothing_length",
                "floe_thickness", "concentration", "strength", "s11", "s22", "s12", "offsets", "neighbours",
                "mdw_x", "mdw_y", "correction", "corrected", "bx", "by", "u_water", "v_water", "coriolis",
                "ghost_parent", "ghost_reflection", "water_coefficient", "cos_turn", "sin_turn")


class _Captured(Exception):
    pass


def problem_from_workspace(work, rheology, params, dt: float) -> dict:
    """A copy of what one VP solve reads: the workspace's arrays, the step, the ice
    parameters it uses and the solver's mEVP numerics."""
    found = {k: (np.array(getattr(work, k), copy=True) if isinstance(getattr(work, k), np.ndarray)
                 else getattr(work, k)) for k in _WORK_FIELDS}
    found.update(ghost_offset=rheology._ghost_offset(work).copy(), dt=float(dt),
                 ecc_inv2=float(params.ellipse_ratio) ** -2, delta_min=float(params.delta_min),
                 cice=params.replacement_pressure == "cice",
                 numerics={k: getattr(rheology, k) for k in (
                     "method", "alpha_scale", "fallback_alpha_scale", "stiffness", "alpha_min", "error_tolerance",
                     "max_iterations", "min_iterations", "error_exclude", "error_check_every", "evp_damping")})
    return found


def capture_problem(state_path: Path, solve: int = 1, scene: Path | None = None, overrides=(),
                    hours: float = 1.0) -> dict:
    """The workspace, step and numerics of the ``solve``-th VP solve of a replay of at most
    ``hours`` from the pickled state ``state_path`` (``bohai_peak.replay`` of ``scene``, default
    the Bohai storm), as plain arrays and numbers. The replay stops there."""
    from solver.rheology.viscous_plastic import ViscousPlastic

    from . import bohai_peak as bp

    original = ViscousPlastic.solve
    calls = {"n": 0}
    found: dict = {}

    def wrapper(self, work, dt, params, history=None, stats=None):
        calls["n"] += 1
        if calls["n"] == solve:
            found.update(problem_from_workspace(work, self, params, dt))
            raise _Captured()
        return original(self, work, dt, params, history, stats)

    ViscousPlastic.solve = wrapper
    try:
        with tempfile.TemporaryDirectory(prefix="icedrift-assembled-") as tmp:
            try:
                bp.replay(Path(state_path), hours, Path(tmp), overrides, scene=scene or bp.SCENE)
            except _Captured:
                pass
    finally:
        ViscousPlastic.solve = original
    if not found:
        raise RuntimeError(f"the {hours:g}-h replay from {state_path} made {calls['n']} solves, fewer than {solve}")
    if found["numerics"]["method"] != "mevp":
        raise ValueError(f"the captured solve uses {found['numerics']['method']!r}; this bench needs 'mevp'")
    return found


def _kernel(problem: dict, u, v, s11, s22, s12, method: int, alpha_scale: float, tolerance: float,
            cap: int, min_iterations: int):
    """``pseudo_iterations`` (full lists) on copies, every particle iterated: (u, v of the
    real particles, iterations, error estimate)."""
    from solver.rheology.viscous_plastic import pseudo_iterations

    p = problem
    n = p["n_real"]
    u, v = np.array(u, copy=True), np.array(v, copy=True)
    s11, s22, s12 = (np.array(a, copy=True) for a in (s11, s22, s12))
    history, error_history = np.zeros(cap), np.zeros(cap)
    numerics = p["numerics"]
    done, _, estimate = pseudo_iterations(
        method, n, u, v, p["u_old"], p["v_old"], p["mass_density"], p["smoothing_length"], p["floe_thickness"],
        p["strength"], s11, s22, s12, p["offsets"], p["neighbours"], p["mdw_x"], p["mdw_y"], p["correction"],
        p["corrected"], p["bx"], p["by"], p["u_water"], p["v_water"], p["coriolis"], p["water_coefficient"],
        p["cos_turn"], p["sin_turn"], p["ghost_parent"], p["ghost_reflection"], p["ghost_offset"], p["ecc_inv2"],
        p["delta_min"], p["cice"], p["dt"], float(alpha_scale), float(numerics["stiffness"]),
        float(numerics["alpha_min"]), float(numerics["evp_damping"]), int(min_iterations), int(cap), float(tolerance), history,
        np.empty(n), np.zeros(0, np.int64), False, method == 0, error_history, float(numerics["error_exclude"]),
        int(numerics["error_check_every"]), 0, 1.0)
    return u[:n], v[:n], int(done), float(estimate)


def _ghost_velocity(problem: dict, u_real, v_real):
    """Real velocities with the ghosts' V_g = Q V_p appended (the kernels' own refresh)."""
    from solver.rheology.viscous_plastic import _refresh_ghost_velocity

    n = u_real.shape[0]
    uv = np.zeros((n + problem["ghost_parent"].shape[0], 2))
    uv[:n, 0], uv[:n, 1] = u_real, v_real
    _refresh_ghost_velocity(n, uv, problem["ghost_parent"], problem["ghost_reflection"])
    return uv[:, 0].copy(), uv[:, 1].copy()


def kernel_explicit_step(problem: dict, u_real, v_real):
    """One pass of the explicit method of the kernels from V (stress sigma(V), then the
    local 2 x 2 velocity update): the real particles' new (u, v)."""
    u, v = _ghost_velocity(problem, u_real, v_real)
    zero = np.zeros(u.shape[0])
    return _kernel(problem, u, v, zero, zero.copy(), zero.copy(), 2, 1.0, 0.0, 1, 1)[:2]


def mevp_solve(problem: dict, tolerance: float, cap: int, alpha_scale: float | None = None):
    """mEVP from the captured start (V^p and sigma^p of the step), every particle iterated:
    (u, v, iterations, error estimate m/s, wall s). ``alpha_scale``: the captured solve's."""
    p = problem
    scale = p["numerics"]["alpha_scale"] if alpha_scale is None else alpha_scale
    t0 = time.perf_counter()
    u, v, done, estimate = _kernel(p, p["u"], p["v"], p["s11"], p["s22"], p["s12"], 0, scale, tolerance, cap,
                                   int(p["numerics"]["min_iterations"]))
    return u, v, done, estimate, time.perf_counter() - t0


class AssembledStep:
    """The Picard-linearised VP step of a captured solve as a sparse matrix (module doc)."""

    def __init__(self, problem: dict):
        p = self.p = problem
        n = self.n = int(p["n_real"])
        off = p["offsets"]
        nb = p["neighbours"].astype(np.int64)
        wx, wy = p["mdw_x"], p["mdw_y"]
        m = p["mass_density"]
        gp, q, go = p["ghost_parent"], p["ghost_reflection"], p["ghost_offset"]
        ng = gp.shape[0]
        rows = np.repeat(np.arange(n), np.diff(off))
        c = p["correction"][rows] if p["corrected"] else np.tile([1.0, 0.0, 0.0, 1.0], (rows.size, 1))
        # the corrected gradient weights: du/dx_k = sum_p (u_j - u_k) ax_p, du/dy_k likewise with ay_p
        ax = (wx * c[:, 0] + wy * c[:, 2]) / m[rows]
        ay = (wx * c[:, 1] + wy * c[:, 3]) / m[rows]
        ghost = nb >= n
        gi = np.clip(nb - n, 0, max(ng - 1, 0))
        qg = q[gi] if ng else np.zeros((nb.size, 3))
        parent = np.where(ghost, gp[gi] if ng else nb, nb)
        quu = np.where(ghost, qg[:, 0], 1.0)
        quv = np.where(ghost, qg[:, 1], 0.0)
        qvv = np.where(ghost, qg[:, 2], 1.0)
        r_, c_, v_ = [], [], []
        for comp, w in ((0, ax), (1, ay)):
            r_ += [4 * rows + comp] * 3
            c_ += [2 * parent, 2 * parent + 1, 2 * rows]
            v_ += [w * quu, w * quv, -w]
            r_ += [4 * rows + 2 + comp] * 3
            c_ += [2 * parent, 2 * parent + 1, 2 * rows + 1]
            v_ += [w * quv, w * qvv, -w]
        # G: (4n x 2n), rows (du/dx, du/dy, dv/dx, dv/dy) of each particle, columns (u, v)
        self.gradient = sp.csr_matrix((np.concatenate(v_), (np.concatenate(r_), np.concatenate(c_))),
                                      shape=(4 * n, 2 * n))
        inv_sq = 1.0 / (m * m)
        qa, qb, qc = qg[:, 0], qg[:, 1], qg[:, 2]
        # ghost stress Q sigma_p Q: (s11, s22, s12)_g from the parent's (s11, s22, s12)
        g11 = (np.where(ghost, qa * qa, 1.0), np.where(ghost, qb * qb, 0.0), np.where(ghost, 2 * qa * qb, 0.0))
        g22 = (np.where(ghost, qb * qb, 0.0), np.where(ghost, qc * qc, 1.0), np.where(ghost, 2 * qb * qc, 0.0))
        g12 = (np.where(ghost, qa * qb, 0.0), np.where(ghost, qb * qc, 0.0),
               np.where(ghost, qa * qc + qb * qb, 1.0))
        sj, sk = inv_sq[nb], inv_sq[rows]
        r_, c_, v_ = [], [], []
        for comp in range(3):
            r_ += [2 * rows, 2 * rows + 1]
            c_ += [3 * parent + comp] * 2
            v_ += [sj * (g11[comp] * wx + g12[comp] * wy), sj * (g12[comp] * wx + g22[comp] * wy)]
        r_ += [2 * rows, 2 * rows, 2 * rows + 1, 2 * rows + 1]
        c_ += [3 * rows, 3 * rows + 2, 3 * rows + 2, 3 * rows + 1]
        v_ += [sk * wx, sk * wy, sk * wx, sk * wy]
        # D: (2n x 3n), seed eq. 13 on the real particles' (s11, s22, s12)
        self.divergence = sp.csr_matrix((np.concatenate(v_), (np.concatenate(r_), np.concatenate(c_))),
                                        shape=(2 * n, 3 * n))
        # the wall reaction of the ghosts, a constant acceleration: the kernels' ghost stress
        # (mirror_ghost_stress) of parents at zero stress is that reaction alone
        react_x = np.zeros(n)
        react_y = np.zeros(n)
        if ng:
            from solver.rheology.viscous_plastic import mirror_ghost_stress

            wall = np.zeros((3, n + ng))
            mirror_ghost_stress(n, wall[0], wall[1], wall[2], gp, q, go, p["bx"], p["by"], m)
            s = np.where(ghost[:, None], wall[:, n:].T[gi], 0.0) * inv_sq[nb][:, None]
            react_x = np.bincount(rows, s[:, 0] * wx + s[:, 2] * wy, n)
            react_y = np.bincount(rows, s[:, 2] * wx + s[:, 1] * wy, n)
        self.wall = react_x, react_y

    def _local(self, u, v):
        """(drag D, diagonal 1 + D cos theta_w, off-diagonal D sin theta_w + dt f / 2) of the
        local 2 x 2 update at V = (u, v), as ``solver.momentum.semi_implicit_velocity``."""
        p = self.p
        drag = p["dt"] * p["water_coefficient"] * np.hypot(p["u_water"] - u, p["v_water"] - v) / p["floe_thickness"]
        return drag, 1.0 + drag * p["cos_turn"], drag * p["sin_turn"] + 0.5 * p["dt"] * p["coriolis"]

    def system(self, u, v):
        """(matrix (2n x 2n, CSR), right-hand side) of the step linearised at V = (u, v);
        unknowns interleaved (u_0, v_0, u_1, ...)."""
        p, n = self.p, self.n
        e2, strength = p["ecc_inv2"], p["strength"]
        g = (self.gradient @ np.ravel(np.column_stack([u, v]))).reshape(n, 4)
        e11, e22, e12 = g[:, 0], g[:, 3], 0.5 * (g[:, 1] + g[:, 2])
        dsq = (e11 ** 2 + e22 ** 2) * (1 + e2) + 4 * e2 * e12 ** 2 + 2 * e11 * e22 * (1 - e2)
        delta = np.sqrt(np.maximum(dsq, 0.0))
        inv = 1.0 / np.maximum(delta, p["delta_min"])
        zeta = 0.5 * strength * inv
        eta = zeta * e2
        pr = strength * delta * inv if p["cice"] else strength
        k = np.arange(n)
        law = sp.csr_matrix((np.concatenate([zeta + eta, zeta - eta, zeta - eta, zeta + eta, eta, eta]),
                             (np.concatenate([3 * k, 3 * k, 3 * k + 1, 3 * k + 1, 3 * k + 2, 3 * k + 2]),
                              np.concatenate([4 * k, 4 * k + 3, 4 * k, 4 * k + 3, 4 * k + 1, 4 * k + 2]))),
                            shape=(3 * n, 4 * n))
        s0 = np.zeros(3 * n)
        s0[0::3] = s0[1::3] = -0.5 * pr
        stress = self.divergence @ (law @ self.gradient)
        a0 = self.divergence @ s0
        dt, uw, vw = p["dt"], p["u_water"], p["v_water"]
        drag, diag, off = self._local(u, v)
        half_f = 0.5 * dt * p["coriolis"]
        ct, st = p["cos_turn"], p["sin_turn"]
        local = sp.diags(np.repeat(diag, 2)) + sp.csr_matrix(
            (np.concatenate([-off, off]), (np.concatenate([2 * k, 2 * k + 1]), np.concatenate([2 * k + 1, 2 * k]))),
            shape=(2 * n, 2 * n))
        rhs = np.empty(2 * n)
        rx, ry = self.wall
        rhs[0::2] = (p["u_old"] + dt * (a0[0::2] + rx + p["bx"]) + drag * (ct * uw - st * vw)
                     + half_f * p["v_old"])
        rhs[1::2] = (p["v_old"] + dt * (a0[1::2] + ry + p["by"]) + drag * (st * uw + ct * vw)
                     - half_f * p["u_old"])
        return (local - dt * stress).tocsr(), rhs

    def explicit_step(self, u, v):
        """The kernels' explicit pass (``kernel_explicit_step``) from this assembly: the
        local 2 x 2 update with the stress divergence of V on the right."""
        matrix, rhs = self.system(u, v)
        x = np.ravel(np.column_stack([u, v]))
        n = self.n
        _, diag, off = self._local(u, v)
        local_x = np.empty(2 * n)
        local_x[0::2] = diag * u - off * v
        local_x[1::2] = off * u + diag * v
        full = rhs + local_x - matrix @ x        # rhs + dt (div sigma / M)(V)
        det = diag * diag + off * off
        return (diag * full[0::2] + off * full[1::2]) / det, (diag * full[1::2] - off * full[0::2]) / det


def rms_speed(du, dv) -> float:
    """sqrt(mean_k |dV_k|^2), m/s."""
    return float(np.sqrt(np.mean(du * du + dv * dv)))


def picard_steps(step: AssembledStep, u, v, count: int, reference=None, solutions: list | None = None) -> list[dict]:
    """``count`` exact Picard steps V <- A(V)^{-1} b(V) from (u, v) by sparse LU: wall s of
    each factorisation and solve, the factors' nonzeros, the change and (with ``reference``)
    the distance to it, m/s rms. ``solutions`` (a list) receives each step's interleaved V."""
    out = []
    for _ in range(count):
        t0 = time.perf_counter()
        matrix, rhs = step.system(u, v)
        lu = spla.splu(matrix.tocsc(), permc_spec="COLAMD")
        x = lu.solve(rhs)
        row = {"wall_s": round(time.perf_counter() - t0, 2), "factor_nnz": int(lu.L.nnz + lu.U.nnz),
               "relative_residual": float(np.linalg.norm(matrix @ x - rhs) / np.linalg.norm(rhs))}
        un, vn = x[0::2].copy(), x[1::2].copy()
        row["change_m_s"] = rms_speed(un - u, vn - v)
        if reference is not None:
            row["from_reference_m_s"] = rms_speed(un - reference[0], vn - reference[1])
        if solutions is not None:
            solutions.append(x)
        out.append(row)
        u, v = un, vn
    return out


#: GMRES restart length and restarts of :func:`multigrid`'s trials
GMRES_RESTART = 30
GMRES_RESTARTS = 3


def _gmres_trial(matrix, rhs, exact, preconditioner) -> dict:
    """GMRES(GMRES_RESTART) from V = 0 for GMRES_RESTARTS restarts: wall s, and after each
    restart the true relative residual and the rms distance (m/s) to ``exact``."""
    norm = np.linalg.norm(rhs)
    after: list[list[float]] = []

    def restart_done(xk):
        d = xk - exact
        after.append([float(np.linalg.norm(matrix @ xk - rhs) / norm), rms_speed(d[0::2], d[1::2])])

    t0 = time.perf_counter()
    spla.gmres(matrix, rhs, x0=np.zeros_like(rhs), M=preconditioner, rtol=1e-10, restart=GMRES_RESTART,
               maxiter=GMRES_RESTARTS, callback=restart_done, callback_type="x")
    return {"wall_s": round(time.perf_counter() - t0, 2), "after_restarts": after}


def multigrid(matrix, rhs, exact, x, y) -> dict:
    """pyamg smoothed aggregation on ``matrix`` (2 x 2 blocks), as pyamg builds it and with
    the rigid-body modes (two translations, one rotation about the centre of the particles at
    ``x``, ``y``) as its near-null space: setup wall s, levels, operator complexity, one
    V-cycle's wall s, and GMRES with it as the preconditioner (:func:`_gmres_trial`);
    GMRES without one beside them. The trials start from V = 0, so ``exact`` (the LU
    solution) measures their error. {"skipped": reason} without pyamg."""
    out: dict = {"gmres, no preconditioner": _gmres_trial(matrix, rhs, exact, None)}
    try:
        import pyamg
    except ImportError:
        out["skipped"] = "pyamg is not installed (benchmark environment: pip install pyamg==5.3.0)"
        return out
    n = rhs.size // 2
    modes = np.zeros((2 * n, 3))
    modes[0::2, 0] = modes[1::2, 1] = 1.0
    modes[0::2, 2] = -(y - y.mean()) / 1e4
    modes[1::2, 2] = (x - x.mean()) / 1e4
    blocks = matrix.tobsr(blocksize=(2, 2))
    for name, options in (("smoothed aggregation", {}),
                          ("smoothed aggregation, rigid-body modes", {"B": modes, "symmetry": "hermitian"})):
        t0 = time.perf_counter()
        ml = pyamg.smoothed_aggregation_solver(blocks, max_coarse=1000, **options)
        setup = time.perf_counter() - t0
        m = ml.aspreconditioner(cycle="V")
        t0 = time.perf_counter()
        m @ rhs
        cycle = time.perf_counter() - t0
        out[name] = {"setup_s": round(setup, 2), "levels": len(ml.levels),
                     "operator_complexity": round(float(ml.operator_complexity()), 3), "v_cycle_s": round(cycle, 3),
                     **_gmres_trial(matrix, rhs, exact, m)}
    return out


def measure(problem: dict, picard: int = 3, reference_tolerance: float = REFERENCE_TOLERANCE,
            reference_cap: int = REFERENCE_CAP, caps=(300,)) -> dict:
    """The assembly check, the mEVP reference and caps, the matrix, multigrid and exact Picard
    measurements of one captured solve (module doc)."""
    n = int(problem["n_real"])
    t0 = time.perf_counter()
    step = AssembledStep(problem)
    build = time.perf_counter() - t0
    out: dict = {"particles": n, "ghosts": int(problem["ghost_parent"].shape[0]), "dt_s": problem["dt"],
                 "pairs": int(problem["neighbours"].shape[0]), "build_s": round(build, 2)}
    ur, vr, it, est, wall = mevp_solve(problem, reference_tolerance, reference_cap)
    out["reference"] = {"iterations": it, "error_estimate_m_s": est, "wall_s": round(wall, 1),
                        "tolerance_m_s": reference_tolerance, "cap": reference_cap,
                        "rms_speed_m_s": rms_speed(ur, vr)}
    # the assembly against the kernels at the reference velocities
    ue, ve = kernel_explicit_step(problem, ur, vr)
    ua, va = step.explicit_step(ur, vr)
    out["explicit_pass"] = {"kernel_change_m_s": rms_speed(ue - ur, ve - vr),
                            "assembled_minus_kernel_m_s": rms_speed(ua - ue, va - ve)}
    out["caps"] = {}
    for cap in caps:
        u, v, it, est, wall = mevp_solve(problem, float(problem["numerics"]["error_tolerance"]), int(cap))
        out["caps"][str(cap)] = {"iterations": it, "error_estimate_m_s": est, "wall_s": round(wall, 3),
                                 "from_reference_m_s": rms_speed(u - ur, v - vr)}
    t0 = time.perf_counter()
    matrix, rhs = step.system(ur, vr)
    out["system_s"] = round(time.perf_counter() - t0, 2)
    x = np.ravel(np.column_stack([ur, vr]))
    t0 = time.perf_counter()
    for _ in range(10):
        matrix @ x
    out["matrix"] = {"unknowns": 2 * n, "nonzeros": int(matrix.nnz), "per_row": round(matrix.nnz / (2 * n), 1),
                     "product_ms": round((time.perf_counter() - t0) / 10 * 1e3, 2)}
    solutions: list = []
    out["picard"] = picard_steps(step, ur, vr, max(picard, 1), reference=(ur, vr), solutions=solutions)[:picard]
    out["multigrid"] = multigrid(matrix, rhs, solutions[0], problem["x"][:n], problem["y"][:n])
    return out


def summary_lines(r: dict) -> list[str]:
    ref, mat = r["reference"], r["matrix"]
    lines = [f"{r['particles']} particles, {r['ghosts']} ghosts, dt {r['dt_s']:g} s; assembled in {r['build_s']} s",
             f"reference mEVP: {ref['iterations']} iterations, estimate {ref['error_estimate_m_s']:.2e} m/s, "
             f"{ref['wall_s']} s",
             f"explicit pass: assembled - kernel {r['explicit_pass']['assembled_minus_kernel_m_s']:.1e} m/s "
             f"(the pass moves V by {r['explicit_pass']['kernel_change_m_s']:.2e})",
             f"matrix: {mat['unknowns']} unknowns, {mat['nonzeros']} nonzeros ({mat['per_row']} a row), "
             f"product {mat['product_ms']} ms"]
    for cap, c in r["caps"].items():
        lines.append(f"mEVP cap {cap}: {c['iterations']} iterations in {c['wall_s']} s, "
                     f"{c['from_reference_m_s']:.2e} m/s from the reference")
    for name, trial in r["multigrid"].items():
        if name == "skipped":
            lines.append(f"multigrid skipped: {trial}")
            continue
        steps = "; ".join(f"residual {a:.1e}, {e:.1e} m/s from the LU solution" for a, e in trial["after_restarts"])
        setup = (f" (setup {trial['setup_s']} s, {trial['levels']} levels, V-cycle {trial['v_cycle_s']} s)"
                 if "setup_s" in trial else "")
        lines.append(f"{name}{setup}: GMRES({GMRES_RESTART}) {trial['wall_s']} s; {steps}")
    for i, row in enumerate(r["picard"], 1):
        lines.append(f"exact Picard {i}: {row['wall_s']} s (LU {row['factor_nnz']} nonzeros), change "
                     f"{row['change_m_s']:.2e} m/s, from the reference {row['from_reference_m_s']:.2e} m/s")
    return lines


@benchmark("bohai-assembled")
def bohai_assembled(quick: bool) -> dict:
    """The VP step assembled as a sparse system (the multigrid/direct path): the +5 h peak
    state's first solve (quick: the seed case after 1 h)."""
    from . import bohai_peak as bp

    with tempfile.TemporaryDirectory(prefix="icedrift-assembled-state-") as tmp:
        if quick:
            state = Path(tmp) / "seed.pkl"
            bp.capture_state(1.0, state, scene=SEED)
            problem = capture_problem(state, 1, scene=SEED)
        else:
            state, how = bp.cached_state(5.0)
            problem = capture_problem(state, 1)
    r = measure(problem, picard=3)
    if not quick:
        r["state"] = how
    return r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m forecast.bench.assembled_vp", description=__doc__.split("\n")[0])
    ap.add_argument("state", type=Path, help="checkpoint folder or pickled state")
    ap.add_argument("--solve", type=int, default=1, help="which solve of the replay to capture (1 = the first)")
    ap.add_argument("--picard", type=int, default=3, help="exact Picard steps to take")
    ap.add_argument("--scene", type=Path, default=None, help="the scene of the state (default: the Bohai storm)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="scene override of the replay, as icedrift run --set (a state past +24 h needs "
                         "duration_hours=96: the replay reads the forcing of its duration)")
    ap.add_argument("--json", type=Path, default=None, help="write the measurements here")
    a = ap.parse_args(argv)
    from .bohai_cap import state_file

    with tempfile.TemporaryDirectory(prefix="icedrift-assembled-work-") as tmp:
        problem = capture_problem(state_file(a.state, Path(tmp)), a.solve, scene=a.scene,
                                  overrides=tuple(a.overrides))
    r = measure(problem, picard=a.picard)
    for line in summary_lines(r):
        print(line, flush=True)
    if a.json:
        a.json.write_text(json.dumps(r, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
