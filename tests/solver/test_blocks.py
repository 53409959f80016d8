"""Parallel sums in fixed blocks (solver/blocks.py): a sum inside a parallel loop adds in
an order that does not depend on the threading layer or the number of threads, so a stop
test or diagnostic that reads it gives the same bits. With ``prange`` reductions these
sums differed between one and two threads (and, under tbb, between two identical runs);
each comparison below is exact."""
from __future__ import annotations

import numba
import numpy as np
import pytest

from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.blocks import BLOCK, block_count, block_range
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology


def _threads(count, fn):
    old = numba.get_num_threads()
    numba.set_num_threads(count)
    try:
        return fn()
    finally:
        numba.set_num_threads(old)


@pytest.mark.parametrize("n", [0, 1, BLOCK - 1, BLOCK, BLOCK + 1, 5 * BLOCK + 7])
def test_blocks_tile_the_range(n):
    ranges = [block_range(b, n) for b in range(block_count(n))]
    covered = [k for lo, hi in ranges for k in range(lo, hi)]
    assert covered == list(range(n)) and all(hi - lo <= BLOCK for lo, hi in ranges)


def _lattice(n_side, thickness=0.5):
    rng = np.random.default_rng(3)
    state = lattice_state(n_side, n_side, 2000.0, thickness=thickness, lat=40.0)
    state.x += rng.uniform(-200.0, 200.0, state.n)
    state.y += rng.uniform(-200.0, 200.0, state.n)
    return state


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
def test_free_drift_step_totals_are_the_same_on_one_and_two_threads():
    """The fused free-drift step (solver/free_drift_fast.py): its energy, momentum and
    mass sums over 12,100 particles (six blocks)."""
    rng = np.random.default_rng(9)
    base = _lattice(110, 0.3)
    forcing = uniform_forcing(base.n, u_air=rng.normal(5, 2, base.n), v_air=rng.normal(-3, 2, base.n),
                              u_water=0.2, v_water=0.0)

    def run():
        state = base.copy()
        model = DynamicsModel(IceParams(), make_rheology("free-drift"))
        model.initialise(state)
        return [model.step(state, forcing, 60.0) for _ in range(3)], state

    one, s1 = _threads(1, run)
    two, s2 = _threads(2, run)
    for d1, d2 in zip(one, two):
        assert (d1.kinetic_energy, d1.momentum_x, d1.momentum_y, d1.total_mass, d1.residual) == \
               (d2.kinetic_energy, d2.momentum_x, d2.momentum_y, d2.total_mass, d2.residual)
    assert np.array_equal(s1.x, s2.x) and np.array_equal(s1.u, s2.u)


class _TwoThreadsSeen:
    """numba, except that get_num_threads() says 2: the solver keeps its parallel kernel
    while numba runs it on the threads actually set."""

    def __getattr__(self, name):
        return getattr(numba, name)

    @staticmethod
    def get_num_threads():
        return 2


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
def test_mevp_full_lists_sums_are_the_same_on_one_and_two_threads(monkeypatch):
    """The parallel full-list mEVP kernel's residual and error estimate, whose sums decide
    where the solve stops: 10,000 particles (five blocks), 60 iterations, run on one thread
    and on two (the solver would pick its serial kernel on one thread, so it is told two)."""
    import copy

    import solver.rheology.viscous_plastic as vp

    base = _lattice(100)
    rheology = make_rheology("viscous-plastic", pair_lists="full", stopping="error", error_tolerance=1e-30,
                             max_iterations=60, min_iterations=1)
    forcing = uniform_forcing(base.n, u_air=10.0, v_air=-5.0)
    model = DynamicsModel(IceParams(), rheology, walls=(-2000.0, -2000.0, 101 * 2000.0, 101 * 2000.0))
    model.initialise(base)
    model.step(base, forcing, 60.0)
    work = model._prepare(base)
    model._load_forcing(work, base, forcing, model._cache["index"], 60.0)
    n = work.n_real
    work.u_old[:] = work.u[:n]
    work.v_old[:] = work.v[:n]
    monkeypatch.setattr(vp, "numba", _TwoThreadsSeen())

    def run():
        w = copy.deepcopy(work)
        history = np.zeros(60)
        stats: dict = {}
        rheology.solve(w, 60.0, model.params, history, stats)
        return history, stats["error_history"], w.u[:n].copy()

    h1, e1, u1 = _threads(1, run)
    h2, e2, u2 = _threads(2, run)
    assert np.array_equal(h1, h2) and np.array_equal(e1, e2) and np.array_equal(u1, u2)
    assert h1[-1] > 0.0 and e1[-1] > 0.0


_LAYER_RUN = """
import hashlib, numba, numpy as np, solver
from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology
rng = np.random.default_rng(3)
state = lattice_state(75, 75, 2000.0, thickness=0.5, lat=40.0)
state.x += rng.uniform(-200.0, 200.0, state.n)
state.y += rng.uniform(-200.0, 200.0, state.n)
forcing = uniform_forcing(state.n, u_air=rng.normal(10, 3, state.n), v_air=rng.normal(-5, 3, state.n))
digest = hashlib.sha256()
for lists in ("half", "full"):
    for name in ("viscous-plastic", "free-drift"):
        s = state.copy()
        options = {"pair_lists": lists} if name == "viscous-plastic" else {}
        model = DynamicsModel(IceParams(), make_rheology(name, **options), walls=(-2000.0, -2000.0, 152000.0, 152000.0))
        model.initialise(s)
        for _ in range(3):
            d = model.step(s, forcing, 600.0)
            digest.update(np.array([d.iterations, d.residual, d.kinetic_energy, d.momentum_x, d.momentum_y]).tobytes())
        for a in (s.x, s.y, s.u, s.v, s.s11, s.s22, s.s12):
            digest.update(a.tobytes())
print(numba.threading_layer(), digest.hexdigest())
"""


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two threads")
def test_two_layers_give_the_same_bits():
    """5,625 particles on two threads (above the model's one-thread threshold), three
    600-s steps of mEVP on the half and the full lists and of free drift, in a process
    on each layer: the states and the step diagnostics are the same bits."""
    import os
    import subprocess
    import sys

    seen = {}
    for layer in ("tbb", "workqueue"):
        env = {**os.environ, "NUMBA_THREADING_LAYER": layer, "NUMBA_NUM_THREADS": "2"}
        out = subprocess.run([sys.executable, "-c", _LAYER_RUN], env=env, capture_output=True, text=True, check=True)
        ran, digest = out.stdout.split()
        seen[ran] = digest
    assert set(seen) == {"tbb", "workqueue"} and len(set(seen.values())) == 1, seen
