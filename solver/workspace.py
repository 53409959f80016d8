"""Working arrays of one dynamics step, in cell order, with mirror ghosts appended.

The model gathers the alive particles into these arrays (sorted cell by cell for
memory locality), appends mirror ghosts for walls and coasts, builds neighbour lists
and kernel gradients once, and hands the workspace to the rheology's solver. Indices
0..n_real-1 are real particles, n_real.. are ghosts (sources only: they are never
updated, only refreshed from their parents, V_g = Q V_p and sigma_g = Q sigma_p Q,
inside the pseudo-iterations).

For large sets (the parallel kernels) the pair arrays (neighbours, dw_x/dw_y,
mdw_x/mdw_y, correction) are views of buffers the model keeps in two sets used in
turn: the workspace the model holds stays intact while the next one is built, but one
two rebuilds old is overwritten, so copy what must outlive it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Workspace:
    n_real: int
    x: np.ndarray                 # m, real + ghost
    y: np.ndarray                 # m
    u: np.ndarray                 # m/s, real + ghost (pseudo-iterate V^p)
    v: np.ndarray                 # m/s
    u_old: np.ndarray             # m/s, real: V^n at the start of the step
    v_old: np.ndarray             # m/s
    mass: np.ndarray              # kg, real + ghost
    mass_density: np.ndarray      # kg/m2, real + ghost
    smoothing_length: np.ndarray  # m, real + ghost
    floe_thickness: np.ndarray    # m, real
    concentration: np.ndarray     # 1, real
    strength: np.ndarray          # N/m, P = P0 hbar exp(-C (1 - A)), real
    s11: np.ndarray               # N/m, real + ghost
    s22: np.ndarray               # N/m
    s12: np.ndarray               # N/m
    offsets: np.ndarray           # CSR offsets of real particles' neighbour lists
    neighbours: np.ndarray        # int32 neighbour indices (into real + ghost)
    dw_x: np.ndarray              # 1/m3, pair kernel gradients
    dw_y: np.ndarray
    mdw_x: np.ndarray             # kg/m3, m_j grad_k W_kj (what the pseudo-iterations stream)
    mdw_y: np.ndarray
    correction: np.ndarray        # (n_real, 4) Bonet-Lok matrices (identity when off)
    corrected: bool
    bx: np.ndarray                # m/s2, tilt + tau_a / M, real
    by: np.ndarray
    u_water: np.ndarray           # m/s, real
    v_water: np.ndarray
    coriolis: np.ndarray          # 1/s, f, real
    ghost_parent: np.ndarray      # int64 (n_ghost,), index of each ghost's real parent
    ghost_reflection: np.ndarray  # (n_ghost, 3): Q11, Q12, Q22 of the symmetric reflection Q
    water_coefficient: float      # rho_w C_w / rho_i
    cos_turn: float
    sin_turn: float
