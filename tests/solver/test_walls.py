"""The wall reaction of the mirror ghosts (solver.rheology.viscous_plastic.mirror_ghost_stress).

A ghost at offset d = x_g - x_p from its parent carries Q sigma_p Q - M_p max(b_p . d, 0)
d d^T / |d|^2: the equilibrium gradient d sigma_nn / dn = -M b_n continued across the
wall. Checked against the formula, and against the analytic answer that a linear
equilibrium stress field against a wall is at rest: its SPH stress divergence balances
the body force up to the wall, which the plain reflection does not do.
"""
from __future__ import annotations

import numpy as np

from forecast.verify.dynamics_common import lattice_state
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology
from solver.rheology.viscous_plastic import mirror_ghost_stress
from solver.sph import stress_divergence_all

SPACING = 1000.0
COLUMNS, ROWS = 24, 4
WALL = COLUMNS * SPACING
BODY = 2.0e-4    # m/s2, onshore (+x) explicit acceleration b
SIGMA_WALL = -5.0e4  # N/m, sigma_11 at the wall (compressive everywhere below)


def _strip(**rheology_options):
    state = lattice_state(COLUMNS, ROWS, SPACING, 0.5, lat=0.0)
    model = DynamicsModel(IceParams(earth_rotation=0.0), make_rheology("viscous-plastic", **rheology_options),
                          walls=(-1.0e7, 0.0, WALL, ROWS * SPACING))
    model.initialise(state)
    return model, state, model._prepare(state)


def _ghost_offset(work):
    n = work.n_real
    return np.column_stack([work.x[n:] - work.x[work.ghost_parent], work.y[n:] - work.y[work.ghost_parent]])


def test_ghost_stress_matches_formula_and_only_pushes():
    _, _, work = _strip()
    n, parent, q = work.n_real, work.ghost_parent, work.ghost_reflection
    rng = np.random.default_rng(3)
    s11, s22, s12 = (np.concatenate([rng.normal(-1e4, 3e3, n), np.zeros(parent.size)]) for _ in range(3))
    bx = rng.normal(0.0, BODY, n)     # both signs: onshore and offshore parents
    by = rng.normal(0.0, BODY, n)
    d = _ghost_offset(work)
    mirror_ghost_stress(n, s11, s22, s12, parent, q, np.ascontiguousarray(d), bx, by, work.mass_density)
    a, b, c = q[:, 0], q[:, 1], q[:, 2]
    p11, p22, p12 = s11[parent], s22[parent], s12[parent]
    push = np.maximum(bx[parent] * d[:, 0] + by[parent] * d[:, 1], 0.0)
    react = work.mass_density[parent] * push / (d ** 2).sum(axis=1)
    want11 = a * a * p11 + 2 * a * b * p12 + b * b * p22 - react * d[:, 0] ** 2
    want22 = b * b * p11 + 2 * b * c * p12 + c * c * p22 - react * d[:, 1] ** 2
    want12 = a * b * p11 + (a * c + b * b) * p12 + b * c * p22 - react * d[:, 0] * d[:, 1]
    # the same float64 expressions in another order: rounding only (1e-12 of 1e4 N/m)
    for got, want in ((s11[n:], want11), (s22[n:], want22), (s12[n:], want12)):
        assert np.allclose(got, want, rtol=1e-12, atol=1e-8)
    assert (push > 0).any() and (push == 0).any()   # both branches exercised


def _balance(work, with_reaction: bool):
    """|a_x + b| / b of each real particle for the linear equilibrium field
    sigma_11 = SIGMA_WALL + M b (WALL - x), sigma_22 = SIGMA_WALL, sigma_12 = 0."""
    n = work.n_real
    m = work.mass_density
    s11 = np.concatenate([SIGMA_WALL + m[:n] * BODY * (WALL - work.x[:n]), np.zeros(work.ghost_parent.size)])
    s22 = np.concatenate([np.full(n, SIGMA_WALL), np.zeros(work.ghost_parent.size)])
    s12 = np.zeros_like(s11)
    bx = np.full(n, BODY)
    offset = _ghost_offset(work) if with_reaction else np.zeros((work.ghost_parent.size, 2))
    mirror_ghost_stress(n, s11, s22, s12, work.ghost_parent, work.ghost_reflection, np.ascontiguousarray(offset),
                        bx, np.zeros(n), m)
    ax, _ = stress_divergence_all(s11 / m ** 2, s22 / m ** 2, s12 / m ** 2, work.mass, n, work.offsets,
                                  work.neighbours, work.dw_x, work.dw_y)
    return work.x[:n], np.abs(ax + bx) / BODY


def test_linear_equilibrium_is_at_rest_up_to_the_wall():
    _, _, work = _strip()
    x, residual = _balance(work, True)
    near = x > WALL - 3 * SPACING
    # uniform lattice, linear field, complete (mirrored) support: the SPH gradient of a
    # linear field is exact up to the Gaussian's truncation at 3 l and the lattice sum
    # (measured 0.7 % of b; 2 % is far below the 54 % imbalance without the reaction)
    assert residual[near].max() < 2e-2, residual[near].max()
    _, plain = _balance(work, False)
    # the plain reflection: the even stress has no gradient at the wall, so the columns
    # next to it feel only part of the reaction that holds them (measured: 54 % missing)
    assert plain[near].max() > 0.5, plain[near].max()


def test_offshore_forcing_leaves_the_plain_reflection():
    _, _, work = _strip()
    n = work.n_real
    s = [np.concatenate([np.full(n, -1e4), np.zeros(work.ghost_parent.size)]) for _ in range(3)]
    plain = [a.copy() for a in s]
    offset = np.ascontiguousarray(_ghost_offset(work))
    mirror_ghost_stress(n, *s, work.ghost_parent, work.ghost_reflection, offset, np.full(n, -BODY), np.zeros(n),
                        work.mass_density)
    mirror_ghost_stress(n, *plain, work.ghost_parent, work.ghost_reflection, np.zeros_like(offset),
                        np.full(n, -BODY), np.zeros(n), work.mass_density)
    for a, b in zip(s, plain):
        assert np.array_equal(a, b)
