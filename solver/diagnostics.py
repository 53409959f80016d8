"""Diagnostics of one dynamics step, returned (never printed) by DynamicsModel.step."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit


@dataclass
class StepDiagnostics:
    """What one step did. Energies in J, mass in kg, momentum in kg m/s."""

    iterations: int = 0            # pseudo-iterations of the stress solver (summed over substeps)
    residual: float = 0.0          # m/s, rms velocity increment of the last pseudo-iteration
    kinetic_energy: float = 0.0    # J, 0.5 sum m |V|^2 over alive particles
    total_mass: float = 0.0        # kg, alive particles
    momentum_x: float = 0.0        # kg m/s
    momentum_y: float = 0.0        # kg m/s
    cfl: float = 0.0               # max |V| dt / l over alive particles (per substep)
    substeps: int = 1
    retired_count: int = 0         # particles retired in this step
    retired_mass: float = 0.0      # kg carried by them
    limited_count: int = 0         # particles whose velocity into a coast or wall was removed
    neighbour_count: float = 0.0   # mean neighbours per particle
    mevp_active: int = 0           # particle-substeps iterated by mEVP (its active set)
    mevp_inactive: int = 0         # particle-substeps left at free drift by the active set
    mevp_fallbacks: int = 0        # mEVP solves redone at the rheology's fallback c~ (stalled or short)
    mevp_fallback_iterations: int = 0  # iterations of those solves' first attempts (in ``iterations``)
    warnings: list[str] = field(default_factory=list)


def alive_picker(alive: np.ndarray):
    """A function returning an array's alive entries: the array itself (no masked
    copy) when no particle is retired."""
    if alive.all():
        return lambda arr: arr
    return lambda arr: arr[alive]


PAIRWISE_BLOCK = 128   # numpy's PW_BLOCKSIZE: blocks summed with 8 accumulators


@njit(cache=True)
def _pairwise_block(values, start, n):
    """numpy's pairwise sum of at most PAIRWISE_BLOCK terms (see ``pairwise_sum``)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += values[start + i]
        return res
    r0 = values[start]
    r1 = values[start + 1]
    r2 = values[start + 2]
    r3 = values[start + 3]
    r4 = values[start + 4]
    r5 = values[start + 5]
    r6 = values[start + 6]
    r7 = values[start + 7]
    i = 8
    while i < n - n % 8:
        r0 += values[start + i]
        r1 += values[start + i + 1]
        r2 += values[start + i + 2]
        r3 += values[start + i + 3]
        r4 += values[start + i + 4]
        r5 += values[start + i + 5]
        r6 += values[start + i + 6]
        r7 += values[start + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += values[start + i]
        i += 1
    return res


@njit(cache=True)
def pairwise_sum(values, start, n):
    """sum(values[start:start + n]) in the order of numpy's pairwise summation of a
    contiguous float64 array (numpy/_core/src/umath/loops_utils.h.src): a plain loop
    below 8 terms, 8 interleaved accumulators combined as ((r0 + r1) + (r2 + r3)) +
    ((r4 + r5) + (r6 + r7)) up to 128 terms, and above that the sum of the two halves
    (the first rounded down to a multiple of 8), each summed the same way. The same
    bits as ``numpy.sum`` (tests/solver/test_step_glue.py). The halving recursion runs
    on an explicit stack (numba's on-disk cache does not reload recursive functions
    reliably)."""
    if n <= PAIRWISE_BLOCK:
        return _pairwise_block(values, start, n)
    depth = 2
    size = n
    while size > PAIRWISE_BLOCK:
        size = size // 2 + 8
        depth += 1
    first = np.empty(depth, np.int64)
    count = np.empty(depth, np.int64)
    stage = np.empty(depth, np.int64)      # 0: left half due, 1: right half due, 2: both done
    left = np.empty(depth)
    right = np.empty(depth)
    first[0] = start
    count[0] = n
    stage[0] = 0
    top = 0
    result = 0.0
    while top >= 0:
        m = count[top]
        if m <= PAIRWISE_BLOCK or stage[top] == 2:
            value = _pairwise_block(values, first[top], m) if m <= PAIRWISE_BLOCK else left[top] + right[top]
            top -= 1
            if top < 0:
                result = value
            elif stage[top] == 1:
                left[top] = value
            else:
                right[top] = value
            continue
        half = m // 2
        half -= half % 8
        child = top + 1
        if stage[top] == 0:
            first[child] = first[top]
            count[child] = half
            stage[top] = 1
        else:
            first[child] = first[top] + half
            count[child] = m - half
            stage[top] = 2
        stage[child] = 0
        top = child
    return result


@njit(cache=True)
def alive_totals(alive, mass, u, v, smoothing_length, dt):
    """(0.5 sum m |V|^2 (J), sum m (kg), sum m u, sum m v (kg m/s), max |V| dt / l (1))
    over the alive particles, in one compiled call with numpy's summation order, so
    the same bits as the numpy formulation of ``fill_totals``; the CFL number is NaN
    when a velocity is NaN (as numpy.max) and 0 without alive particles."""
    n = 0
    for i in range(alive.shape[0]):
        if alive[i]:
            n += 1
    energy2 = np.empty(n)
    m = np.empty(n)
    mu = np.empty(n)
    mv = np.empty(n)
    cfl = 0.0
    seen_nan = False
    p = 0
    for i in range(alive.shape[0]):
        if not alive[i]:
            continue
        ui = u[i]
        vi = v[i]
        mi = mass[i]
        energy2[p] = mi * (ui * ui + vi * vi)
        m[p] = mi
        mu[p] = mi * ui
        mv[p] = mi * vi
        c = math.hypot(ui, vi) * dt / smoothing_length[i]
        if math.isnan(c):
            seen_nan = True
        elif p == 0 or c > cfl:
            cfl = c
        p += 1
    if seen_nan:
        cfl = math.nan
    return (0.5 * pairwise_sum(energy2, 0, n), pairwise_sum(m, 0, n), pairwise_sum(mu, 0, n),
            pairwise_sum(mv, 0, n), cfl)


def fill_totals(diag: StepDiagnostics, state, dt: float) -> None:
    """Kinetic energy 0.5 sum m |V|^2, mass, momentum and the CFL number max |V| dt / l
    over the alive particles of ``state``, into ``diag`` (one compiled call for float64
    arrays, ``alive_totals``)."""
    arrays = (state.mass, state.u, state.v, state.smoothing_length)
    if state.alive.dtype == np.bool_ and all(a.dtype == np.float64 and a.ndim == 1 for a in arrays):
        (diag.kinetic_energy, diag.total_mass, diag.momentum_x, diag.momentum_y,
         diag.cfl) = alive_totals(state.alive, *arrays, float(dt))
        return
    pick = alive_picker(state.alive)
    m = pick(state.mass)
    u = pick(state.u)
    v = pick(state.v)
    diag.kinetic_energy = float(0.5 * np.sum(m * (u * u + v * v)))
    diag.total_mass = float(np.sum(m))
    diag.momentum_x = float(np.sum(m * u))
    diag.momentum_y = float(np.sum(m * v))
    diag.cfl = float(np.max(np.hypot(u, v) * dt / pick(state.smoothing_length))) if m.size else 0.0
