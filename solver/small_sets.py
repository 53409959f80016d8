"""The dynamics model's kernels, parallel and serial, chosen by the particle count.

A ``parallel=True`` numba kernel launches a thread-pool region for every ``prange``
loop, even on one thread: on the workqueue layer (solver/__init__.py) a launch costs
60-90 us of CPU on the 2-core build machine (docs/bench/pipeline.md, "Seed case
per-step overhead"), against 2-4 us for the whole serial loop over the seed case's 49
particles. Below ``DynamicsModel.parallel_threshold`` the model therefore calls the
serial compilations of the same Python source (``solver.serial.serial_twin``; prange
runs as range; each particle's arithmetic is the same for these kernels, so results are
bit-identical, checked by tests/solver/test_small_sets.py).

``build_neighbours`` is itself serial but calls the parallel count and fill passes;
its twin here is compiled with those names bound to their serial twins. The density
summation is the exception to bit-identity (see ``SERIAL``). Also here: the per-step glue of a step
as single compiled passes (state checks, the search cell length, the smoothing-length
update of seed eq. 10), each the same arithmetic as the numpy it replaced.
"""
from __future__ import annotations

import math
import types
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit

from . import neighbours as _neighbours
from .boundaries import coast_enforce_positions as _coast_enforce_positions
from .boundaries import coast_ghosts as _coast_ghosts
from .boundaries import coast_limit_velocity as _coast_limit_velocity
from .boundaries import outside_box as _outside_box
from .momentum import explicit_acceleration, explicit_acceleration_serial
from .serial import serial_twin
from .sph import (PAIR_SUM_FASTMATH, gradient_correction, mass_density_summation, mass_weighted_gradients,
                  pair_kernel_gradients)


def _twin_with(serial_kernel, replaced: dict, **flags):
    """The serial compilation of ``serial_kernel``'s Python function with the global names
    in ``replaced`` bound to other dispatchers (its parallel callees' serial twins)."""
    source = serial_kernel.py_func
    names = dict(source.__globals__)
    names.update(replaced)
    twin = types.FunctionType(source.__code__, names, source.__name__ + "_serial", source.__defaults__,
                              source.__closure__)
    twin.__qualname__ = source.__qualname__ + "_serial"
    twin.__doc__ = source.__doc__
    twin.__module__ = source.__module__
    return njit(cache=True, **flags)(twin)


_count_serial = serial_twin(_neighbours._count)
_fill_serial = serial_twin(_neighbours._fill)
_visit_two_grids_serial = serial_twin(_neighbours._visit_two_grids)
build_neighbours_serial = _twin_with(_neighbours.build_neighbours, {
    "_count": _count_serial, "_fill": _fill_serial, "_visit_two_grids": _visit_two_grids_serial})


@dataclass(frozen=True)
class Kernels:
    """The numba kernels one dynamics step calls (signatures of the parallel originals)."""

    build_neighbours: Callable
    mass_density_summation: Callable
    pair_kernel_gradients: Callable
    gradient_correction: Callable
    mass_weighted_gradients: Callable
    explicit_acceleration: Callable


PARALLEL = Kernels(_neighbours.build_neighbours, mass_density_summation, pair_kernel_gradients,
                   gradient_correction, mass_weighted_gradients, explicit_acceleration)
# The density summation's serial twin sums M_k = m_k W(0, l_k) + sum_j m_j W_kj in list
# order (PAIR_SUM_FASTMATH: no reassociation, so the order does not depend on the CPU's
# vector width). Its parallel compilation is vectorised by LLVM (8 lanes x 4 partial
# sums with AVX-512, then a tree) and no serial compilation reproduces that order, so
# the two differ by rounding: |dM| / M <= 2 (n_k + 1) eps for n_k neighbours, about
# 1e-15 (tests/solver/test_small_sets.py). The serial one saves a thread-pool launch
# per call (60-90 CPU us, much more wall time under load) and is deterministic; the
# seed case's products move by rounding (docs/bench/seed-solver-step.md). The explicit
# acceleration has a hand-written serial kernel that agrees to the bit.
SERIAL = Kernels(build_neighbours_serial, serial_twin(mass_density_summation, fastmath=PAIR_SUM_FASTMATH),
                 serial_twin(pair_kernel_gradients, fastmath=True),
                 serial_twin(gradient_correction), serial_twin(mass_weighted_gradients), explicit_acceleration_serial)


@njit(cache=True)
def first_non_finite_alive(alive, arrays):
    """Index of the first array (in the tuple of float64 (n,) arrays) with a non-finite
    value at an alive particle, or -1."""
    n = alive.shape[0]
    for i in range(len(arrays)):
        values = arrays[i]
        for k in range(n):
            if alive[k] and not math.isfinite(values[k]):
                return i
    return -1


@njit(cache=True)
def first_bad_alive(alive, finite_arrays, positive_arrays):
    """Per-step state check in one pass: (i, -1) when finite_arrays[i] has a non-finite
    value at an alive particle, (-1, i) when positive_arrays[i] has a value <= 0 (or NaN)
    there, (-1, -1) when the state is clean. The arrays are tuples of float64 (n,) arrays."""
    bad = first_non_finite_alive(alive, finite_arrays)
    if bad >= 0:
        return bad, -1
    n = alive.shape[0]
    for i in range(len(positive_arrays)):
        values = positive_arrays[i]
        for k in range(n):
            if alive[k] and not values[k] > 0:
                return -1, i
    return -1, -1


@njit(cache=True)
def search_cell_length(smoothing_length):
    """min(max l, ``solver.neighbours.split_length``) (m): the smoothing length of the
    neighbour search's small-l cell grid (solver.neighbours.build_neighbours), in one
    compiled call."""
    return min(np.max(smoothing_length), _neighbours.split_length(smoothing_length))


@njit(cache=True)
def scatter_smoothing_length(smoothing_length, reference_smoothing_length, reference_density, density, index,
                             low, high):
    """Seed eq. 10 at the particles ``index`` (in place): l = l0 clip((M0 / M)^(1/2), low,
    high), with M the summation density in the order of ``index`` (NaN stays NaN, as in
    numpy's clip)."""
    for p in range(index.shape[0]):
        k = index[p]
        ratio = math.sqrt(reference_density[k] / density[p])
        if ratio < low:
            ratio = low
        elif ratio > high:
            ratio = high
        smoothing_length[k] = reference_smoothing_length[k] * ratio


@njit(cache=True)
def cache_matches(alive, index, x, y, mass, floe_thickness, cached_x, cached_y, cached_mass, cached_floe):
    """True when the alive particles are exactly ``index`` (int64, in workspace order) and
    their x, y, mass and floe thickness equal the cached arrays (m, m, kg, m; exact
    comparison, NaN never equal): the workspace of the last rebuild still describes the
    state. One compiled pass instead of eight array operations."""
    count = 0
    for i in range(alive.shape[0]):
        if alive[i]:
            count += 1
    if count != index.shape[0]:
        return False
    for p in range(index.shape[0]):
        k = index[p]
        if not (alive[k] and x[k] == cached_x[p] and y[k] == cached_y[p] and mass[k] == cached_mass[p]
                and floe_thickness[k] == cached_floe[p]):
            return False
    return True


@njit(cache=True)
def gather_finite(index, arrays, out):
    """out[i, p] = arrays[i][index[p]] for the tuple of float64 (n,) ``arrays``; returns the
    position in the tuple of the first array with a non-finite gathered value, or -1 (the
    forcing gather and check of ``DynamicsModel._load_forcing`` in one pass)."""
    bad = -1
    for i in range(len(arrays)):
        values = arrays[i]
        for p in range(index.shape[0]):
            value = values[index[p]]
            out[i, p] = value
            if bad < 0 and not math.isfinite(value):
                bad = i
    return bad


@njit(cache=True)
def forcing_terms(u_water, v_water, dudt, dvdt, coriolis, from_currents, dt, tilt_x, tilt_y, u_end, v_end):
    """Tilt from the currents, dU_w/dt + f k x U_w (m/s2; left as given when not
    ``from_currents``), and the current at the end of the step U_w + (dt/2) dU_w/dt (m/s),
    in place: the same operations, in the same order, as the numpy they replaced."""
    half = 0.5 * dt
    for p in range(u_water.shape[0]):
        if from_currents:
            tilt_x[p] = dudt[p] - coriolis[p] * v_water[p]
            tilt_y[p] = dvdt[p] + coriolis[p] * u_water[p]
        u_end[p] = u_water[p] + half * dudt[p]
        v_end[p] = v_water[p] + half * dvdt[p]


@njit(cache=True)
def load_velocity_stress(index, u, v, s11, s22, s12, ghost_parent, ghost_reflection, work_u, work_v, work_u_old,
                         work_v_old, work_s11, work_s22, work_s12):
    """The start of a substep: V^n (m/s) and sigma^n (N/m) of the particles ``index`` into
    the workspace (V^n also as u_old, v_old), and the mirror ghosts' V_g = Q V_parent
    (entries n_real + g; Q11, Q12, Q22 in ``ghost_reflection``)."""
    n = index.shape[0]
    for p in range(n):
        k = index[p]
        work_u[p] = u[k]
        work_v[p] = v[k]
        work_u_old[p] = u[k]
        work_v_old[p] = v[k]
        work_s11[p] = s11[k]
        work_s22[p] = s22[k]
        work_s12[p] = s12[k]
    for g in range(ghost_parent.shape[0]):
        q = ghost_parent[g]
        a = work_u[q]
        b = work_v[q]
        work_u[n + g] = ghost_reflection[g, 0] * a + ghost_reflection[g, 1] * b
        work_v[n + g] = ghost_reflection[g, 1] * a + ghost_reflection[g, 2] * b


@njit(cache=True)
def advance_positions(x, y, u, v, dt):
    """x += dt u, y += dt v (m; semi-implicit Euler with V^{n+1}) in place when every
    velocity is finite; returns False, moving nothing, otherwise."""
    for p in range(u.shape[0]):
        if not (math.isfinite(u[p]) and math.isfinite(v[p])):
            return False
    for p in range(u.shape[0]):
        x[p] += dt * u[p]
        y[p] += dt * v[p]
    return True


@njit(cache=True)
def scatter_step(index, x, y, u, v, work_s11, work_s22, work_s12, state_x, state_y, state_u, state_v, state_s11,
                 state_s22, state_s12):
    """The end of a substep: positions, velocities and stresses of the particles ``index``
    (workspace order) back into the state arrays."""
    for p in range(index.shape[0]):
        k = index[p]
        state_x[k] = x[p]
        state_y[k] = y[p]
        state_u[k] = u[p]
        state_v[k] = v[p]
        state_s11[k] = work_s11[p]
        state_s22[k] = work_s22[p]
        state_s12[k] = work_s12[p]


@njit(cache=True)
def gather_alive(index, x, y, smoothing_length, mass):
    """x, y (m), l (m) and m (kg) of the particles ``index``, in that order."""
    n = index.shape[0]
    gx = np.empty(n)
    gy = np.empty(n)
    gl = np.empty(n)
    gm = np.empty(n)
    for p in range(n):
        k = index[p]
        gx[p] = x[k]
        gy[p] = y[k]
        gl[p] = smoothing_length[k]
        gm[p] = mass[k]
    return gx, gy, gl, gm


@njit(cache=True)
def append_ghosts(x, y, smoothing_length, mass, parent, ghost_x, ghost_y, skin_factor):
    """The real particles followed by their mirror ghosts (at ghost_x, ghost_y, with the
    parent's l and m): (x_all, y_all, l_all, m_all, search) with search = l_all
    skin_factor, the neighbour-search length (m)."""
    n = x.shape[0]
    total = n + parent.shape[0]
    x_all = np.empty(total)
    y_all = np.empty(total)
    l_all = np.empty(total)
    m_all = np.empty(total)
    search = np.empty(total)
    for p in range(n):
        x_all[p] = x[p]
        y_all[p] = y[p]
        l_all[p] = smoothing_length[p]
        m_all[p] = mass[p]
    for g in range(parent.shape[0]):
        q = parent[g]
        x_all[n + g] = ghost_x[g]
        y_all[n + g] = ghost_y[g]
        l_all[n + g] = smoothing_length[q]
        m_all[n + g] = mass[q]
    for p in range(total):
        search[p] = l_all[p] * skin_factor
    return x_all, y_all, l_all, m_all, search


@njit(cache=True)
def derived_fields(index, density, parent, ice_density, floe_thickness, state_density, state_mean_thickness,
                   state_concentration):
    """From the summation density M (kg/m2) of the particles ``index``: hbar = M / rho_i,
    the ridging rule h = max(h, hbar) (A <= 1) and A = min(1, hbar / h), written to the
    state (in place, floe_thickness included); returns (h, hbar, A, M with the ghosts'
    parent values appended). NaN propagates as in numpy.maximum and numpy.minimum."""
    n = index.shape[0]
    floe = np.empty(n)
    mean_thickness = np.empty(n)
    concentration = np.empty(n)
    density_all = np.empty(n + parent.shape[0])
    for p in range(n):
        k = index[p]
        hbar = density[p] / ice_density
        h = floe_thickness[k]
        if not h >= hbar:                 # hbar larger, or either NaN (NaN taken)
            h = hbar if (hbar > h or math.isnan(hbar)) else h
        a = hbar / h
        if not a <= 1.0:
            a = a if math.isnan(a) else 1.0
        floe[p] = h
        mean_thickness[p] = hbar
        concentration[p] = a
        density_all[p] = density[p]
        state_density[k] = density[p]
        state_mean_thickness[k] = hbar
        state_concentration[k] = a
        floe_thickness[k] = h
    for g in range(parent.shape[0]):
        density_all[n + g] = density[parent[g]]
    return floe, mean_thickness, concentration, density_all


_density_serial = SERIAL.mass_density_summation
_gradients_serial = SERIAL.pair_kernel_gradients
_correction_serial = SERIAL.gradient_correction
_weighted_serial = SERIAL.mass_weighted_gradients


@njit(cache=True)
def rebuild_small(alive, x, y, smoothing_length, mass, floe_thickness, state_density, state_mean_thickness,
                  state_concentration, support, kind, ice_density, has_coast, x0, y0, dx, dy, signed, grad_x,
                  grad_y, needs_stress, corrected):
    """The workspace rebuild of ``DynamicsModel._prepare`` for a small set (serial kernels,
    no walls, no Verlet skin; coast ghosts when ``has_coast``) in one compiled call: the
    alive particles in cell order, their coast ghosts, neighbour lists, summation density,
    derived fields written to the state (``derived_fields``) and, when ``needs_stress``, the
    kernel gradients, the gradient correction (identity rows when not ``corrected``) and
    the mass-weighted gradients. The same kernels, called in the same order with the same
    arguments as the Python sequence it replaces, so the result is the same to the bit
    (tests/solver/test_fused_rebuild.py). Returns (index, parent, reflection, x_all,
    y_all, l_all, m_all, offsets, neighbours, density_all, floe, mean_thickness,
    concentration, dw_x, dw_y, mdw_x, mdw_y, correction, l_min)."""
    index = np.flatnonzero(alive)
    n = index.shape[0]
    gx, gy, sl, gm = gather_alive(index, x, y, smoothing_length, mass)
    if n:   # then into cell order
        order = _neighbours.cell_sort(gx, gy, support * search_cell_length(sl))[0]
        index = index[order]
        gx, gy, sl, gm = gx[order], gy[order], sl[order], gm[order]
    if has_coast:
        parent, ghost_x, ghost_y, reflection = _coast_ghosts(gx, gy, support * sl, x0, y0, dx, dy, signed,
                                                             grad_x, grad_y)
    else:
        parent = np.zeros(0, np.int64)
        ghost_x = np.zeros(0)
        ghost_y = np.zeros(0)
        reflection = np.zeros((0, 3))
    x_all, y_all, l_all, m_all, search = append_ghosts(gx, gy, sl, gm, parent, ghost_x, ghost_y, 1.0)
    offsets, neighbours = build_neighbours_serial(x_all, y_all, search, n, kind)
    density = _density_serial(x_all, y_all, m_all, l_all, n, offsets, neighbours, kind)
    l_min = sl.min() if n else 0.0
    floe, mean_thickness, concentration, density_all = derived_fields(
        index, density, parent, ice_density, floe_thickness, state_density, state_mean_thickness,
        state_concentration)
    if needs_stress and n:
        dw_x, dw_y = _gradients_serial(x_all, y_all, l_all, n, offsets, neighbours, kind)
        if corrected:
            correction = _correction_serial(x_all, y_all, m_all, density_all, n, offsets, neighbours, dw_x, dw_y)
        else:
            correction = np.zeros((n, 4))
            for p in range(n):
                correction[p, 0] = 1.0
                correction[p, 3] = 1.0
        mdw_x, mdw_y = _weighted_serial(m_all, n, offsets, neighbours, dw_x, dw_y)
    else:
        dw_x = np.zeros(0)
        dw_y = np.zeros(0)
        mdw_x = np.zeros(0)
        mdw_y = np.zeros(0)
        correction = np.zeros((n, 4))
    return (index, parent, reflection, x_all, y_all, l_all, m_all, offsets, neighbours, density_all, floe,
            mean_thickness, concentration, dw_x, dw_y, mdw_x, mdw_y, correction, l_min)


@njit(cache=True)
def begin_substep_small(index, arrays, coriolis, from_currents, dt, air_coefficient, u, v, s11, s22, s12,
                        ghost_parent, ghost_reflection, floe_thickness, work_u, work_v, work_u_old, work_v_old,
                        work_s11, work_s22, work_s12, work_u_water, work_v_water, work_bx, work_by, work_coriolis):
    """The start of a small-set substep in one compiled call: the six forcing arrays
    (u_air, v_air, u_water, v_water, dudt_water, dvdt_water) gathered at ``index`` and
    checked finite (``gather_finite``), the tilt from the currents (zero when not
    ``from_currents``) and the end-of-step current (``forcing_terms``), the explicit
    acceleration b = tilt + tau_a / M (``explicit_acceleration_serial``, air_coefficient
    = rho_a C_a / rho_i) and f (``coriolis``, gathered) into the workspace, then V^n and
    sigma^n (``load_velocity_stress``). The same kernels in the same order as the calls
    of ``DynamicsModel._load_forcing`` and ``_substep`` it replaces. Returns -1, or the
    position of the first forcing array with a non-finite value (nothing written then
    but the gather)."""
    n = index.shape[0]
    gathered = np.empty((len(arrays), n))
    bad = gather_finite(index, arrays, gathered)
    if bad >= 0:
        return bad
    tilt_x = np.zeros(n)
    tilt_y = np.zeros(n)
    forcing_terms(gathered[2], gathered[3], gathered[4], gathered[5], coriolis, from_currents, dt, tilt_x, tilt_y,
                  work_u_water, work_v_water)
    bx, by = explicit_acceleration_serial(gathered[0], gathered[1], tilt_x, tilt_y, floe_thickness, air_coefficient,
                                          n)
    for p in range(n):
        work_bx[p] = bx[p]
        work_by[p] = by[p]
        work_coriolis[p] = coriolis[p]
    load_velocity_stress(index, u, v, s11, s22, s12, ghost_parent, ghost_reflection, work_u, work_v, work_u_old,
                         work_v_old, work_s11, work_s22, work_s12)
    return -1


@njit(cache=True)
def finish_substep_small(n, work_x, work_y, work_u, work_v, work_smoothing_length, work_s11, work_s22, work_s12,
                         dt, margin_fraction, has_coast, x0, y0, dx, dy, signed, grad_x, grad_y, passes, has_open,
                         ox0, oy0, ox1, oy1, index, state_x, state_y, state_u, state_v, state_s11, state_s22,
                         state_s12):
    """The end of a small-set substep (no walls) in one compiled call, the calls of
    ``DynamicsModel._substep`` after the rheology in the same order: the velocity into
    the coast limited (``coast_limit_velocity``, margin = margin_fraction l), x += dt V
    (``advance_positions``), particles pushed off land (``coast_enforce_positions``), the
    substep scattered to the state (``scatter_step``) and the particles outside the open
    boundary marked (``outside_box``). Returns (finite, limited count, leaving mask);
    where a velocity is not finite nothing is moved or scattered."""
    x = work_x[:n].copy()
    y = work_y[:n].copy()
    u = work_u[:n].copy()
    v = work_v[:n].copy()
    sl = work_smoothing_length[:n]
    leaving = np.zeros(n, np.bool_)
    margin = margin_fraction * sl
    limited = np.zeros(n, np.bool_)
    if has_coast:
        _coast_limit_velocity(x, y, u, v, margin, dt, x0, y0, dx, dy, signed, grad_x, grad_y, limited)
    count = 0
    for p in range(n):
        if limited[p]:
            count += 1
    if not advance_positions(x, y, u, v, dt):
        return False, count, leaving
    if has_coast:
        _coast_enforce_positions(x, y, margin_fraction * sl, passes, x0, y0, dx, dy, signed, grad_x, grad_y)
    scatter_step(index, x, y, u, v, work_s11, work_s22, work_s12, state_x, state_y, state_u, state_v, state_s11,
                 state_s22, state_s12)
    if has_open:
        _outside_box(x, y, ox0, oy0, ox1, oy1, leaving)
    return True, count, leaving
