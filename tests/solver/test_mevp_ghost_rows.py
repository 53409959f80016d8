"""The mirror ghosts' rows after a half-list mEVP solve (``pseudo_iterations_half``, one
serial ghost loop between the passes, reading the parents' stress from the kernel's
rows): their stress and velocity agree with the full-list kernel's and are the mirror of
the parents' final stress and velocity, with walls, frozen particles and a common alpha."""
from __future__ import annotations

import dataclasses

import numba
import numpy as np
import pytest

import solver.rheology.viscous_plastic as vp
from forecast.verify.dynamics_common import lattice_state, uniform_forcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

SPACING = 2000.0
FIELDS = ("u", "v", "s11", "s22", "s12")

pytestmark = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2,
                                reason="the half lists are used on two threads or more")


def _workspace(correction, **options):
    rng = np.random.default_rng(5)
    n_side = 12
    state = lattice_state(n_side, n_side, SPACING, thickness=0.5,
                          concentration=lambda x, y: np.where(x < n_side * SPACING / 2, 0.97, 0.7), lat=60.0)
    state.x += rng.uniform(-0.1, 0.1, state.n) * SPACING
    state.y += rng.uniform(-0.1, 0.1, state.n) * SPACING
    settings = dict(tolerance=1e-30, max_iterations=30, min_iterations=1)
    settings.update(options)
    rheology = make_rheology("viscous-plastic", **settings)
    model = DynamicsModel(IceParams(), rheology, gradient_correction=correction,
                          walls=(0.0, 0.0, n_side * SPACING, n_side * SPACING), parallel_threshold=0)
    model.initialise(state)
    forcing = uniform_forcing(state.n, u_air=14.0, v_air=-7.0)   # pushes ice on two walls
    model.step(state, forcing, 600.0)
    work = model._prepare(state)
    model._load_forcing(work, state, forcing, model._cache["index"], 600.0)
    n = work.n_real
    work.u_old[:] = work.u[:n]
    work.v_old[:] = work.v[:n]
    work.s11[:] = rng.normal(0.0, 500.0, work.s11.size)
    work.s22[:] = rng.normal(-800.0, 300.0, work.s22.size)
    work.s12[:] = rng.normal(0.0, 200.0, work.s12.size)
    return model, rheology, work


def _solve(model, rheology, work, pair_lists):
    saved = {name: getattr(work, name).copy() for name in FIELDS}
    before = numba.get_num_threads()
    numba.set_num_threads(2)
    try:
        dataclasses.replace(rheology, pair_lists=pair_lists).solve(work, 600.0, model.params)
    finally:
        numba.set_num_threads(before)
    out = {name: getattr(work, name).copy() for name in FIELDS}
    for name, values in saved.items():
        getattr(work, name)[:] = values
    return out


@pytest.mark.parametrize("correction,options", [
    (False, {}),
    (True, {"stopping": "error", "alpha_scale": 0.2, "error_tolerance": 1e-12}),
    (False, {"uniform_alpha": True}),
    (True, {"active_set_bound": "quantile"}),
])
def test_ghost_rows_after_half_solve(correction, options, monkeypatch):
    frozen = options.pop("active_set_bound", None) == "quantile"
    model, rheology, work = _workspace(correction, **options)
    n = work.n_real
    assert work.ghost_parent.size > 0
    if frozen:
        _, _, bound = dataclasses.replace(rheology, active_set_bound=1.0).active_set(work, 600.0, model.params)
        rheology = dataclasses.replace(rheology, active_set_bound=float(np.quantile(bound, 0.4)))
    _, inactive, _ = rheology.active_set(work, 600.0, model.params)
    assert (inactive.size > 0) == frozen
    calls = []
    kernel = vp.pseudo_iterations_half
    monkeypatch.setattr(vp, "pseudo_iterations_half", lambda *a, **k: calls.append(1) or kernel(*a, **k))
    half = _solve(model, rheology, work, "half")
    assert calls, "the half lists were not used"
    full = _solve(model, rheology, work, "full")
    # ghosts agree with the full-list kernel's as the real particles do (to rounding, see
    # tests/solver/test_mevp_half_lists.py)
    for name in FIELDS:
        scale = np.abs(full[name]).max()
        assert np.abs(half[name][n:] - full[name][n:]).max() <= 1e-11 * scale, name
    # and are the mirror of the parents' final state (a frozen parent's stress is redone
    # from the final velocities at the end of the solve, its ghosts keep the mirror of
    # the fixed stress the iterations used, in both kernels)
    parent = work.ghost_parent
    q11, q12, q22 = work.ghost_reflection[:, 0], work.ghost_reflection[:, 1], work.ghost_reflection[:, 2]
    up, vp_ = half["u"][parent], half["v"][parent]
    np.testing.assert_allclose(half["u"][n:], q11 * up + q12 * vp_, rtol=0, atol=1e-14 * np.abs(half["u"]).max())
    np.testing.assert_allclose(half["v"][n:], q12 * up + q22 * vp_, rtol=0, atol=1e-14 * np.abs(half["v"]).max())
    s11, s22, s12 = half["s11"].copy(), half["s22"].copy(), half["s12"].copy()
    offset = rheology._ghost_offset(work)
    vp.mirror_ghost_stress(n, s11, s22, s12, parent, work.ghost_reflection, offset, work.bx, work.by,
                           work.mass_density)
    active_parent = np.ones(n, bool)
    active_parent[inactive] = False
    active_parent = active_parent[parent]
    assert active_parent.any()
    for name, mirrored in (("s11", s11), ("s22", s22), ("s12", s12)):
        scale = np.abs(half[name]).max()
        np.testing.assert_allclose(half[name][n:][active_parent], mirrored[n:][active_parent], rtol=0,
                                   atol=1e-14 * scale, err_msg=name)
