"""Hibler (1979) viscous-plastic rheology on SPH particles (seed eq. 3; PHYSICS.md section 3).

Stress (N/m), with strain rates e_ij from seed eq. 15:
    sigma_ij = 2 eta e_ij + (zeta - eta) e_kk delta_ij - P_r delta_ij / 2
    zeta = P / (2 max(Delta, Delta_min)),  eta = zeta / e^2
    Delta = sqrt((e11^2 + e22^2)(1 + e^-2) + 4 e^-2 e12^2 + 2 e11 e22 (1 - e^-2))
    P = P0 hbar exp(-C (1 - A));  P_r = P Delta / max(Delta, Delta_min) ("cice") or P ("hibler")

The stiff viscous term (time scale M l^2 / zeta_max ~ 1e-3 s at 2 km) is solved by
pseudo-iterations p on each time step (one neighbour list and one set of kernel
gradients for all of them):
    sigma^{p+1} = sigma^p + (sigma(V^p) - sigma^p) / alpha_k
    beta_k (V^{p+1} - V^p) + gamma (V^{p+1} - V^n) = dt (div sigma^{p+1} / M + R(V^{p+1}))
"mevp" (Bouillon et al. 2013; Kimmritz et al. 2015, 2016): alpha_k = beta_k =
    max(c~ pi sqrt(c zeta_k dt / (M_k l_k^2)), alpha_min), gamma = 1, iterated to a
    velocity-increment tolerance, or to a tolerance on the error estimate
    rms_k alpha_k |V_k^{p+1} - V_k^p| (``ViscousPlastic.stopping``); converges to the implicit
    (backward-Euler) VP step.
"evp" (Hunke and Dukowicz 1997): N subcycles of dt_e = dt / N with an elastic
    modulus E_k = E0 M_k l_k^2 / dt_e^2 (elastic waves resolved on the particle scale):
    alpha_k = 1 + zeta_k dt_e / (E0 M_k l_k^2), beta = N, gamma = 0.
"explicit" (the seed's plain step): sigma = sigma(V^n), one update with beta = 0.
    Stable only for dt < M l^2 / (c zeta_max (1 + e^-2)); refused above it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange

from ..blocks import block_count, block_range
from ..errors import UnstableError
from ..half_pairs import build_half_pairs, chunk_bounds
from ..momentum import (FREE_DRIFT_FASTMATH, free_drift_velocity, semi_implicit_constants, semi_implicit_velocity,
                        semi_implicit_velocity_fixed)
from ..serial import serial_twin
from ..sph import PAIR_SUM_FASTMATH, stress_divergence_weighted, velocity_gradient_weighted
from ..workspace import Workspace

METHODS = {"mevp": 0, "evp": 1, "explicit": 2}
STOPPING = ("increment", "error")
PAIR_LISTS = ("half", "full")
MEVP, EVP, EXPLICIT = 0, 1, 2


@njit(cache=True, fastmath=True, inline="always")
def viscous_plastic_stress(gxx, gxy, gyx, gyy, strength, ecc_inv2, delta_min, cice_replacement):
    """sigma(V) of Hibler (1979) from a velocity gradient (1/s); strength P in N/m.

    Returns (sigma11, sigma22, sigma12, zeta) in N/m and kg/s."""
    e11 = gxx
    e22 = gyy
    e12 = 0.5 * (gxy + gyx)
    delta_sq = ((e11 * e11 + e22 * e22) * (1.0 + ecc_inv2) + 4.0 * ecc_inv2 * e12 * e12
                + 2.0 * e11 * e22 * (1.0 - ecc_inv2))
    delta = math.sqrt(max(delta_sq, 0.0))
    inv_capped = 1.0 / max(delta, delta_min)
    zeta = 0.5 * strength * inv_capped
    eta = zeta * ecc_inv2
    if cice_replacement:
        replacement = strength * delta * inv_capped
    else:
        replacement = strength
    trace = (zeta - eta) * (e11 + e22) - 0.5 * replacement
    return 2.0 * eta * e11 + trace, 2.0 * eta * e22 + trace, 2.0 * eta * e12, zeta


@njit(cache=True, fastmath=True, inline="always")
def _relax_stress(k, t11, t22, t12, inv_alpha, inv_density, s11, s22, s12, q):
    """sigma^{p+1} = sigma^p + (sigma(V^p) - sigma^p) / alpha at particle k, and
    q[k] = (sigma11, sigma22, sigma12) / M^2."""
    n11 = s11[k] + (t11 - s11[k]) * inv_alpha
    n22 = s22[k] + (t22 - s22[k]) * inv_alpha
    n12 = s12[k] + (t12 - s12[k]) * inv_alpha
    s11[k] = n11
    s22[k] = n22
    s12[k] = n12
    inv_sq = inv_density * inv_density
    q[k, 0] = n11 * inv_sq
    q[k, 1] = n22 * inv_sq
    q[k, 2] = n12 * inv_sq


@njit(cache=True)
def mirror_ghost_stress(n_real, s11, s22, s12, ghost_parent, ghost_reflection, ghost_offset, bx, by,
                        mass_density):
    """Stress of the mirror ghosts from their parents' (in place, entries n_real + g).

    sigma_g = Q sigma_p Q - M_p max(b_p . d, 0) d d^T / |d|^2, with Q the reflection
    (Q11, Q12, Q22 in ``ghost_reflection``), d = x_g - x_p the offset from the parent to
    its ghost (m, ``ghost_offset``; zeros give the plain reflection), b_p the explicit
    acceleration (m/s2: air stress and tilt) and M_p the mass density (kg/m2). The second
    term continues the equilibrium gradient d sigma_nn / dn = -M b . n linearly across
    the boundary (|d| = 2 s at distance s from it), the analogue of the wall pressure of
    Adami, Hu and Adams (2012, J. Comput. Phys. 231, 7057, eq. 27) for a body force;
    it acts only where the forcing pushes the parent towards the boundary (a coast
    pushes, it does not pull)."""
    for g_i in range(ghost_parent.shape[0]):
        p = ghost_parent[g_i]
        _mirror_one(n_real, g_i, p, s11[p], s22[p], s12[p], s11, s22, s12, ghost_reflection, ghost_offset, bx, by,
                    mass_density)


@njit(cache=True, inline="always")
def _mirror_one(n_real, g_i, p, t11, t22, t12, s11, s22, s12, ghost_reflection, ghost_offset, bx, by, mass_density):
    """``mirror_ghost_stress`` for ghost g_i of parent p with stress (t11, t22, t12)."""
    a = ghost_reflection[g_i, 0]
    b = ghost_reflection[g_i, 1]
    c = ghost_reflection[g_i, 2]
    i = n_real + g_i
    s11[i] = a * a * t11 + 2.0 * a * b * t12 + b * b * t22
    s22[i] = b * b * t11 + 2.0 * b * c * t12 + c * c * t22
    s12[i] = a * b * t11 + (a * c + b * b) * t12 + b * c * t22
    dx = ghost_offset[g_i, 0]
    dy = ghost_offset[g_i, 1]
    push = bx[p] * dx + by[p] * dy
    d2 = dx * dx + dy * dy
    if push > 0.0 and d2 > 0.0:
        react = mass_density[p] * push / d2
        s11[i] -= react * dx * dx
        s22[i] -= react * dy * dy
        s12[i] -= react * dx * dy


@njit(cache=True, parallel=True)
def stress_speed_bounds(n_real, offsets, neighbours, mdw_x, mdw_y, mass, mass_density, strength,
                        ghost_parent, ghost_offset, bx, by, ecc_inv2, dt):
    """Per-particle bound (m/s) on how far internal stress can move V^{n+1} from free drift.

    Every VP stress lies on or inside the yield ellipse
    ((sigma_1 + sigma_2) / P + 1)^2 + e^2 ((sigma_1 - sigma_2) / P)^2 <= 1, whose largest
    principal magnitude is c_e P, c_e = (1 + sqrt(1 + e^-2)) / 2 (1.059 for e = 2, the
    factor of the 1-D ridging case); every mEVP iterate is a convex combination of such
    stresses. So |sigma|_2 <= c_e P, and seed eq. 13 gives
        |a_k| <= B_k = sum_j w_kj (S_j / M_j^2 + S_k / M_k^2),   S = c_e P,
        w_kj = |grad_k W_kj| max(m_j, m_k)                                  (m/s2)
    (max(m_j, m_k) in place of m_j makes the weight symmetric, so B_j also bounds the
    force that particle j's stress puts on all its neighbours together). A mirror ghost
    g of parent p has S_g = c_e P_p + M_p max(b_p . d, 0), its wall reaction included
    (``mirror_ghost_stress``). One step of the momentum update (``solver.momentum``) is
    V' + dt D(V') = r + dt a with D the implicit water drag and Coriolis, a monotone
    operator (quadratic drag with cos(theta_w) >= 0, Coriolis skew), so
    |V'(a) - V'(0)| <= dt |a|: the returned dt B_k bounds the velocity difference
    between the step with stress and the free-drift step. ecc_inv2 = e^-2."""
    n_all = mass.shape[0]
    yield_factor = 0.5 * (1.0 + math.sqrt(1.0 + ecc_inv2))
    weight = np.empty(n_all)      # S / M^2 of every particle and ghost (m4 / (kg s2))
    for i in prange(n_all):
        if i < n_real:
            largest = yield_factor * strength[i]
        else:
            g_i = i - n_real
            p = ghost_parent[g_i]
            push = bx[p] * ghost_offset[g_i, 0] + by[p] * ghost_offset[g_i, 1]
            largest = yield_factor * strength[p] + mass_density[p] * max(push, 0.0)
        weight[i] = largest / (mass_density[i] * mass_density[i])
    bound = np.empty(n_real)
    for k in prange(n_real):
        total = 0.0
        mk = mass[k]
        wk = weight[k]
        for p in range(offsets[k], offsets[k + 1]):
            j = neighbours[p]
            gradient = math.sqrt(mdw_x[p] * mdw_x[p] + mdw_y[p] * mdw_y[p]) / mass[j]
            total += gradient * max(mass[j], mk) * (weight[j] + wk)
        bound[k] = dt * total
    return bound


@njit(cache=True, inline="always")
def _stop_test(method, it, residual, estimate, stop_on_error, watch, least, min_iterations, tolerance, keep,
               n_active, check_every, scaled, frozen, stall_window, stall_factor):
    """The stopping rules of ``pseudo_iterations`` after iteration ``it`` (0-based), shared by
    its full- and half-list kernels: (stop, estimate). ``estimate`` is E_p untrimmed on
    entry (stop_on_error) and the one last tested on return (trimmed every ``check_every``
    iterations where ``keep`` < ``n_active``); ``least`` receives the running minimum of the
    untrimmed E for the stall test when ``watch``."""
    done = it + 1
    if stop_on_error:
        if watch:
            least[it] = min(least[it - 1], estimate) if it > 0 else estimate
        if method == MEVP and done >= min_iterations:
            if estimate < tolerance:
                return True, estimate
            if keep < n_active and done % check_every == 0:
                estimate = _trimmed_rms(scaled, frozen, n_active, keep)
                if estimate < tolerance:
                    return True, estimate
            if (watch and done % check_every == 0 and done - stall_window >= min_iterations
                    and least[it] > stall_factor * least[it - stall_window]):
                return True, estimate
        return False, estimate
    return method == MEVP and done >= min_iterations and residual < tolerance, estimate


@njit(cache=True, parallel=True, fastmath=PAIR_SUM_FASTMATH)
def pseudo_iterations(method, n_real, u, v, u_old, v_old, mass_density, smoothing_length,
                      floe_thickness, strength, s11, s22, s12,
                      offsets, neighbours, mdw_x, mdw_y, correction, corrected,
                      bx, by, u_water, v_water, coriolis, water_coefficient, cos_turn, sin_turn,
                      ghost_parent, ghost_reflection, ghost_offset,
                      ecc_inv2, delta_min, cice_replacement, dt,
                      alpha_scale, stiffness, alpha_min, evp_damping,
                      min_iterations, max_iterations, tolerance, history, relaxation,
                      inactive, uniform_alpha=False, stop_on_error=False, error_history=None,
                      error_exclude=0.0, check_every=10, stall_window=0, stall_factor=1.0):
    """Run the pseudo-iterations of ``method`` in place; returns (iterations, rms
    increment m/s, error estimate m/s).

    Stopping (mEVP): ``stop_on_error`` False: when the rms increment
    r_p = sqrt(mean_k |V_k^{p+1} - V_k^p|^2) < tolerance. True: when the estimate of the
    distance to the fixed point E_p = sqrt(mean_k (alpha_k |V_k^{p+1} - V_k^p|)^2) < tolerance,
    the mean taken over the iterated particles after leaving out the fraction
    ``error_exclude`` of them with the largest alpha_k |dV_k| (tested every ``check_every``
    iterations, where it needs a sort; the untrimmed E_p is tested every iteration). For a
    linear contraction with rate 1 - 1/alpha the distance to the fixed point is
    |dV| / (1 - rate) = alpha |dV| (see ``ViscousPlastic``). error_history[p] (when given)
    receives E_p untrimmed; the third returned value is the estimate last tested (trimmed
    where it was).

    Stall (``stop_on_error`` with ``stall_window`` W > 0, mEVP): on the iterations p that are
    multiples of ``check_every`` with p - W >= ``min_iterations``, stop when
    m_p > ``stall_factor`` * m_{p-W}, m_p = min_{i <= p} E_i the smallest untrimmed estimate
    so far: the best estimate has not fallen by that factor over W iterations (the running
    minimum, so that an E that oscillates while it falls is not taken for a stall). The return then has p below the cap and an estimate at or above the
    tolerance (the caller redoes the step; ``ViscousPlastic.stall_window``). W = 0 never
    tests, and the iterations are those without the test.

    history[p] receives the rms velocity increment of iteration p over the iterated
    particles; relaxation[k] receives the last alpha_k (mEVP/EVP; 1 where not
    iterated) for diagnostics. ``uniform_alpha`` (mEVP only): every particle relaxes
    with the largest alpha_k of the iteration.
    ghost_offset (n_ghost, 2), m: x_g - x_parent of each mirror ghost, for the wall
    reaction of ``mirror_ghost_stress`` (zeros: plain reflection).

    Active set: ``inactive`` lists the real particles that are not iterated (int64;
    empty: every particle is iterated, as the caller passes for EVP and explicit). An inactive particle k takes the free-drift
    velocity of the step (``solver.momentum.free_drift_velocity``, the mEVP fixed point
    with a_sigma = 0) before the iterations and its stress sigma(V) (alpha = 1) from
    the field with those velocities; both stay fixed while the active particles
    iterate, and after the last iteration its stress is re-evaluated as sigma(V) of the
    final field, so that it is the VP stress of the returned velocities.

    Layout: the iterate V^p and q = sigma / M^2 live in kernel-local (n, 2) and (n, 3)
    arrays, so a neighbour's operands share one cache line in the pair sums (the
    stress-divergence pass costs 32 % less than with three separate q arrays,
    docs/bench/mevp.md); u, v receive V^p at the end.
    """
    n_ghost = ghost_parent.shape[0]
    n_all = u.shape[0]
    n_inactive = inactive.shape[0]
    n_active = n_real - n_inactive
    # a mask, not a loop over ``active``: the gather through an index list costs 7-12 % of a
    # Wendland iteration when every particle is iterated (docs/bench/mevp-active-set.md)
    frozen = np.zeros(n_real, np.bool_)
    for i in range(n_inactive):
        frozen[inactive[i]] = True
    uv = np.empty((n_all, 2))
    for i in range(n_all):
        uv[i, 0] = u[i]
        uv[i, 1] = v[i]
    q = np.empty((n_all, 3))
    common = uniform_alpha and method == MEVP
    target11 = np.empty(n_real if common else 0)
    target22 = np.empty(n_real if common else 0)
    target12 = np.empty(n_real if common else 0)
    if method == EVP:
        sub_dt = dt / max_iterations
    else:
        sub_dt = dt
    # per-particle constants of the step: 1/M and the factor of zeta in alpha
    inv_density = np.empty(n_all)
    zeta_factor = np.empty(n_real)
    for k in prange(n_all):
        inv_density[k] = 1.0 / mass_density[k]
    for k in prange(n_real):
        area_mass = mass_density[k] * smoothing_length[k] * smoothing_length[k]
        if method == MEVP:
            zeta_factor[k] = stiffness * dt / area_mass
        else:
            zeta_factor[k] = sub_dt / (evp_damping * area_mass)
    if n_inactive > 0:
        _free_drift_start(inactive, uv, u_old, v_old, bx, by, u_water, v_water, water_coefficient, floe_thickness,
                          coriolis, cos_turn, sin_turn, dt, relaxation)
        _refresh_ghost_velocity(n_real, uv, ghost_parent, ghost_reflection)
        _fixed_stresses(inactive, uv, inv_density, offsets, neighbours, mdw_x, mdw_y, correction, corrected,
                        strength, ecc_inv2, delta_min, cice_replacement, s11, s22, s12, q)
    residual = 0.0
    estimate = 0.0
    scaled = np.zeros(n_real if stop_on_error else 0)   # alpha_k |dV_k| of the last iteration
    keep = n_active - int(error_exclude * n_active)
    watch = stop_on_error and method == MEVP and stall_window > 0
    least = np.zeros(max_iterations if watch else 0)   # m_p = min_{i <= p} E_i untrimmed (stall test)
    blocks = block_count(n_real)
    block_sq = np.zeros(blocks)
    block_scaled = np.zeros(blocks)
    done = 0
    iterations = max_iterations if n_active > 0 else 0
    for it in range(iterations):
        # stress from V^p
        for k in prange(n_real):
            if frozen[k]:
                continue
            g = velocity_gradient_weighted(k, uv, inv_density[k], offsets, neighbours, mdw_x, mdw_y,
                                           correction, corrected)
            t11, t22, t12, zeta = viscous_plastic_stress(g[0], g[1], g[2], g[3], strength[k],
                                                         ecc_inv2, delta_min, cice_replacement)
            if method == MEVP:
                alpha = max(alpha_scale * math.pi * math.sqrt(zeta * zeta_factor[k]), alpha_min)
            elif method == EVP:
                alpha = 1.0 + zeta * zeta_factor[k]
            else:
                alpha = 1.0
            relaxation[k] = alpha
            if common:
                target11[k] = t11
                target22[k] = t22
                target12[k] = t12
            else:
                _relax_stress(k, t11, t22, t12, 1.0 / alpha, inv_density[k], s11, s22, s12, q)
        if common:
            largest = 1.0
            for k in range(n_real):
                if not frozen[k]:
                    largest = max(largest, relaxation[k])
            for k in prange(n_real):
                if frozen[k]:
                    continue
                relaxation[k] = largest
                _relax_stress(k, target11[k], target22[k], target12[k], 1.0 / largest, inv_density[k],
                              s11, s22, s12, q)
        mirror_ghost_stress(n_real, s11, s22, s12, ghost_parent, ghost_reflection, ghost_offset, bx, by,
                            mass_density)
        for g_i in range(n_ghost):
            i = n_real + g_i
            inv_sq = inv_density[i] * inv_density[i]
            q[i, 0] = s11[i] * inv_sq
            q[i, 1] = s22[i] * inv_sq
            q[i, 2] = s12[i] * inv_sq
        # velocity from sigma^{p+1}; the sums per block, added in block order (solver.blocks)
        for b in prange(blocks):
            part_sq = 0.0
            part_scaled = 0.0
            lo, hi = block_range(b, n_real)
            for k in range(lo, hi):
                if frozen[k]:
                    continue
                ax, ay = stress_divergence_weighted(k, q, offsets, neighbours, mdw_x, mdw_y)
                if method == MEVP:
                    beta = relaxation[k]
                    gamma = 1.0
                    uo = u_old[k]
                    vo = v_old[k]
                elif method == EVP:
                    beta = float(max_iterations)
                    gamma = 0.0
                    uo = uv[k, 0]
                    vo = uv[k, 1]
                else:
                    beta = 0.0
                    gamma = 1.0
                    uo = u_old[k]
                    vo = v_old[k]
                un, vn = semi_implicit_velocity(uv[k, 0], uv[k, 1], u_old[k], v_old[k], uo, vo, ax, ay,
                                                bx[k], by[k], u_water[k], v_water[k], water_coefficient,
                                                floe_thickness[k], coriolis[k], cos_turn, sin_turn,
                                                beta, gamma, dt)
                du = un - uv[k, 0]
                dv = vn - uv[k, 1]
                step_sq = du * du + dv * dv
                part_sq += step_sq
                if stop_on_error:
                    scaled[k] = beta * math.sqrt(step_sq)
                    part_scaled += beta * beta * step_sq
                uv[k, 0] = un
                uv[k, 1] = vn
            block_sq[b] = part_sq
            block_scaled[b] = part_scaled
        sq = 0.0
        sq_scaled = 0.0
        for b in range(blocks):
            sq += block_sq[b]
            sq_scaled += block_scaled[b]
        _refresh_ghost_velocity(n_real, uv, ghost_parent, ghost_reflection)
        residual = math.sqrt(sq / max(n_active, 1))
        history[it] = residual
        done = it + 1
        if stop_on_error:
            estimate = math.sqrt(sq_scaled / max(n_active, 1))
            if error_history is not None:
                error_history[it] = estimate
        stop, estimate = _stop_test(method, it, residual, estimate, stop_on_error, watch, least, min_iterations,
                                    tolerance, keep, n_active, check_every, scaled, frozen, stall_window,
                                    stall_factor)
        if stop or method == EXPLICIT:
            break
    if n_inactive > 0:
        _fixed_stresses(inactive, uv, inv_density, offsets, neighbours, mdw_x, mdw_y, correction, corrected,
                        strength, ecc_inv2, delta_min, cice_replacement, s11, s22, s12, q)
    for i in range(n_all):
        u[i] = uv[i, 0]
        v[i] = uv[i, 1]
    return done, residual, estimate


_SIGN = np.uint64(1) << np.uint64(63)
_RADIX_BITS = 11
_RADIX_PASSES = 6            # 6 x 11 >= 64 key bits
_RADIX_MASK = np.uint64((1 << _RADIX_BITS) - 1)


@njit(cache=True)
def _trimmed_rms(scaled, frozen, n_active, keep):
    """sqrt(mean of the ``keep`` smallest scaled[k]^2 over the particles not frozen).

    The squares are summed in ascending order of scaled[k], as after ``np.sort`` (the
    seed's definition). The order comes from an LSD radix sort of the float64 bit
    patterns (11-bit digits; a digit that is the same for every value is skipped) in
    place of numba's quicksort: on the 54,701-particle Bohai storm scene the test ran
    every ``check_every`` iterations, on one thread while the other waited, and the sort
    was 4 ms of it, about 6 % of the solve (docs/bench/bohai-mevp.md). The ascending
    sequence is the same (values that compare equal, +0 and -0, have the same square),
    so the result is the same to the bit (tests/solver/test_trimmed_rms.py); NaN sorts
    last, as in ``np.sort``."""
    n = n_active
    values = np.empty(n)
    j = 0
    for k in range(scaled.shape[0]):
        if not frozen[k]:
            values[j] = scaled[k]
            j += 1
    # order-preserving keys: flip every bit of negatives, the sign bit of the others;
    # zeros of either sign share one key, NaN takes the largest
    # (integer tests only: called from a fast-math kernel, this function is compiled with
    # its flags, under which a float NaN test would be folded away)
    keys = values.view(np.uint64)
    nan_key = ~np.uint64(0)
    exponent = np.uint64(0x7FF0000000000000)
    for i in range(n):
        key = keys[i]
        magnitude = key & ~_SIGN
        if magnitude > exponent:
            keys[i] = nan_key
        elif magnitude == np.uint64(0):
            keys[i] = _SIGN
        elif key & _SIGN:
            keys[i] = ~key
        else:
            keys[i] = key | _SIGN
    size = 1 << _RADIX_BITS
    counts = np.zeros((_RADIX_PASSES, size), np.int64)
    for i in range(n):
        key = keys[i]
        for d in range(_RADIX_PASSES):
            counts[d, (key >> np.uint64(d * _RADIX_BITS)) & _RADIX_MASK] += 1
    other = np.empty(n, np.uint64)
    src = keys
    dst = other
    for d in range(_RADIX_PASSES):
        shift = np.uint64(d * _RADIX_BITS)
        if n == 0 or counts[d, (src[0] >> shift) & _RADIX_MASK] == n:
            continue
        running = 0
        for digit in range(size):
            c = counts[d, digit]
            counts[d, digit] = running
            running += c
        for i in range(n):
            key = src[i]
            digit = (key >> shift) & _RADIX_MASK
            dst[counts[d, digit]] = key
            counts[d, digit] += 1
        src, dst = dst, src
    # back to the float64 values, in ascending order, and their squares summed in that
    # order by the same loop as the np.sort version (compiled with the caller's flags, a
    # fast-math kernel's contraction to fused multiply-adds included, like that version)
    quiet_nan = np.uint64(0x7FF8000000000000)
    bits = np.empty(keep, np.uint64)
    for i in range(keep):
        key = src[i]
        if key == nan_key:
            bits[i] = quiet_nan
        elif key & _SIGN:
            bits[i] = key ^ _SIGN
        else:
            bits[i] = ~key
    ordered = bits.view(np.float64)
    total = 0.0
    for i in range(keep):
        total += ordered[i] * ordered[i]
    return math.sqrt(total / max(keep, 1))


@njit(cache=True, fastmath=PAIR_SUM_FASTMATH, inline="always")
def _refresh_ghost_velocity(n_real, uv, ghost_parent, ghost_reflection):
    """V_g = Q V_p for every mirror ghost g of parent p."""
    for g_i in range(ghost_parent.shape[0]):
        p = ghost_parent[g_i]
        i = n_real + g_i
        uu = uv[p, 0]
        vv = uv[p, 1]
        uv[i, 0] = ghost_reflection[g_i, 0] * uu + ghost_reflection[g_i, 1] * vv
        uv[i, 1] = ghost_reflection[g_i, 1] * uu + ghost_reflection[g_i, 2] * vv


@njit(cache=True, fastmath=FREE_DRIFT_FASTMATH)
def _free_drift_start(index, uv, u_old, v_old, bx, by, u_water, v_water, water_coefficient, floe_thickness,
                      coriolis, cos_turn, sin_turn, dt, relaxation):
    """V_k = the free-drift step from V^n (``solver.momentum.free_drift_velocity``) for k in
    ``index``, relaxation[k] = 1. One pass per step over the particles not iterated, on one
    thread and outside ``pseudo_iterations`` so that its pair loops compile as without it."""
    for i in range(index.shape[0]):
        k = index[i]
        un, vn, _ = free_drift_velocity(u_old[k], v_old[k], bx[k], by[k], u_water[k], v_water[k],
                                        water_coefficient, floe_thickness[k], coriolis[k], cos_turn, sin_turn, dt)
        uv[k, 0] = un
        uv[k, 1] = vn
        relaxation[k] = 1.0


@njit(cache=True, fastmath=PAIR_SUM_FASTMATH)
def _fixed_stresses(index, uv, inv_density, offsets, neighbours, mdw_x, mdw_y, correction, corrected,
                    strength, ecc_inv2, delta_min, cice_replacement, s11, s22, s12, q):
    """sigma_k = sigma(V)_k (no relaxation) and q_k = sigma_k / M_k^2 for k in ``index``
    (one thread, twice per step; see ``_free_drift_start``)."""
    for i in range(index.shape[0]):
        k = index[i]
        g = velocity_gradient_weighted(k, uv, inv_density[k], offsets, neighbours, mdw_x, mdw_y,
                                       correction, corrected)
        t11, t22, t12, _ = viscous_plastic_stress(g[0], g[1], g[2], g[3], strength[k], ecc_inv2, delta_min,
                                                  cice_replacement)
        _relax_stress(k, t11, t22, t12, 1.0, inv_density[k], s11, s22, s12, q)


@njit(cache=True, fastmath=True, inline="always")
def _mevp_stress(gxx, gxy, gyx, gyy, strength, scale, inv_scale, ecc_inv2, delta_min, cice_replacement,
                 alpha_min, inv_alpha_min):
    """``viscous_plastic_stress`` and the mEVP alpha = max(c~ pi sqrt(c zeta dt / (M l^2)),
    alpha_min) with its reciprocal, from scale = c~ pi sqrt(c dt P / (2 M l^2)) and
    inv_scale = 1 / scale: with D = max(Delta, Delta_min), alpha = max(scale sqrt(D) / D,
    alpha_min) and 1 / alpha = min(sqrt(D) / scale, 1 / alpha_min), so one division (1/D)
    serves zeta, the replacement pressure and both. The same values to rounding.
    Returns (sigma11, sigma22, sigma12, alpha, 1 / alpha)."""
    e11 = gxx
    e22 = gyy
    e12 = 0.5 * (gxy + gyx)
    delta_sq = ((e11 * e11 + e22 * e22) * (1.0 + ecc_inv2) + 4.0 * ecc_inv2 * e12 * e12
                + 2.0 * e11 * e22 * (1.0 - ecc_inv2))
    delta = math.sqrt(max(delta_sq, 0.0))
    capped = max(delta, delta_min)
    inv_capped = 1.0 / capped
    root = math.sqrt(capped)
    zeta = 0.5 * strength * inv_capped
    eta = zeta * ecc_inv2
    if cice_replacement:
        replacement = strength * delta * inv_capped
    else:
        replacement = strength
    trace = (zeta - eta) * (e11 + e22) - 0.5 * replacement
    alpha = max(scale * root * inv_capped, alpha_min)
    inv_alpha = min(root * inv_scale, inv_alpha_min)
    return 2.0 * eta * e11 + trace, 2.0 * eta * e22 + trace, 2.0 * eta * e12, alpha, inv_alpha


@njit(cache=True, fastmath=True, inline="always")
def _relax_row(k, t11, t22, t12, inv_alpha, inv_density, pp, uv):
    """``_relax_stress`` on the rows of ``pseudo_iterations_half``: sigma in pp[k, 0:3], q in uv[k, 3:6]."""
    n11 = pp[k, 0] + (t11 - pp[k, 0]) * inv_alpha
    n22 = pp[k, 1] + (t22 - pp[k, 1]) * inv_alpha
    n12 = pp[k, 2] + (t12 - pp[k, 2]) * inv_alpha
    pp[k, 0] = n11
    pp[k, 1] = n22
    pp[k, 2] = n12
    inv_sq = inv_density * inv_density
    uv[k, 3] = n11 * inv_sq
    uv[k, 4] = n22 * inv_sq
    uv[k, 5] = n12 * inv_sq


@njit(cache=True, parallel=True, fastmath=PAIR_SUM_FASTMATH)
def pseudo_iterations_half(method, n_real, u, v, u_old, v_old, mass, mass_density, smoothing_length,
                           floe_thickness, strength, s11, s22, s12,
                           offsets, neighbours, mdw_x, mdw_y, correction, corrected,
                           bounds, start, split, half_nb, half_gx, half_gy,
                           bx, by, u_water, v_water, coriolis, water_coefficient, cos_turn, sin_turn,
                           ghost_parent, ghost_reflection, ghost_offset,
                           ecc_inv2, delta_min, cice_replacement, dt,
                           alpha_scale, stiffness, alpha_min, evp_damping,
                           min_iterations, max_iterations, tolerance, history, relaxation,
                           inactive, uniform_alpha=False, stop_on_error=False, error_history=None,
                           error_exclude=0.0, check_every=10, stall_window=0, stall_factor=1.0):
    """``pseudo_iterations`` on symmetric half pair lists (``solver.half_pairs``): the same
    equations, arguments and returns, with each real-real pair within a range of ``bounds``
    visited once per pass and its term added to both ends (the strain rate
    G_j += m_k (V_j - V_k) g, the divergence a_j -= m_k t). The gradient correction
    multiplies a particle's summed gradient (G_k L_k, seed eq. 15 with Bonet and Lok
    1999), so it applies after the half-list sum as after the full one.
    Ranges run as ``prange`` iterations; a particle's sums are complete once its range
    has reached it (its two-sided partners all have smaller indices), so its stress and
    velocity are updated in the same loop, and its accumulator row is cleared for the
    next pass. Rounding differs from the full lists by the order of the sums (about
    1e-15 relative); the result is the same to the bit for any thread count at a given
    number of ranges. The frozen particles' stresses (``_fixed_stresses``) use the full
    lists, as in ``pseudo_iterations``.

    Layout: the neighbour operands (u, v, m) and (q11, q22, q12, m), q = sigma / M^2, and
    the two-sided terms the particle receives share one kernel-local 64-byte row, so a pair
    visit reads and writes one cache line of j (docs/bench/mevp-half-lists.md)."""
    n_ghost = ghost_parent.shape[0]
    n_all = u.shape[0]
    n_inactive = inactive.shape[0]
    n_active = n_real - n_inactive
    chunks = bounds.shape[0] - 1
    frozen = np.zeros(n_real, np.bool_)
    for i in range(n_inactive):
        frozen[inactive[i]] = True
    # one 64-byte row per particle, uv[i] = (u, v, m, q11, q22, q12, a_x, a_y): the operands a
    # neighbour gathers in either pass and the two-sided terms it receives from smaller
    # indices, so that a pair visit touches one cache line of j. In the strain-rate pass the q
    # slots of a range's particles hold their received (e11, e22, 2 e12) terms (cleared at the
    # range's start; q is not read in that pass) until the particle's own stress replaces them.
    uv = np.zeros((n_all, 8))
    for i in range(n_all):
        uv[i, 0] = u[i]
        uv[i, 1] = v[i]
        uv[i, 2] = mass[i]
    qs = uv[:, 3:6]
    chunk_sq = np.zeros(chunks)
    chunk_scaled = np.zeros(chunks)
    common = uniform_alpha and method == MEVP
    target11 = np.empty(n_real if common else 0)
    target22 = np.empty(n_real if common else 0)
    target12 = np.empty(n_real if common else 0)
    if method == EVP:
        sub_dt = dt / max_iterations
    else:
        sub_dt = dt
    inv_density = np.empty(n_all)
    for k in prange(n_all):
        inv_density[k] = 1.0 / mass_density[k]
    if method == EVP:
        gamma = 0.0
    else:
        gamma = 1.0
    inv_alpha_min = 1.0 / alpha_min
    # one 128-byte row of the step's per-particle values, pp[k] = (s11, s22, s12, P, a_k, 1/a_k,
    # 1/M, alpha | rhs_x0, rhs_y0, drag factor, dt f / 2, R(theta_w) U_w, U_w): the stress
    # iterate and what the stress law reads (first line), the fixed parts of the velocity
    # update (second line, ``solver.momentum.semi_implicit_constants``), so a particle's
    # update reads two cache lines in place of 13 separate arrays. mEVP: a_k = c~ pi
    # sqrt(c dt P_k / (2 M_k l_k^2)), so alpha_k = max(a_k / sqrt(max(Delta, Delta_min)),
    # alpha_min); EVP: a_k = the factor of zeta in alpha.
    pp = np.empty((n_real, 16))
    for k in prange(n_real):
        area_mass = mass_density[k] * smoothing_length[k] * smoothing_length[k]
        if method == MEVP:
            scale = alpha_scale * math.pi * math.sqrt(0.5 * strength[k] * (stiffness * dt / area_mass))
            pp[k, 4] = scale
            pp[k, 5] = 1.0 / scale if scale > 0.0 else 1e300
        else:
            pp[k, 4] = sub_dt / (evp_damping * area_mass)
            pp[k, 5] = 0.0
        pp[k, 0] = s11[k]
        pp[k, 1] = s22[k]
        pp[k, 2] = s12[k]
        pp[k, 3] = strength[k]
        pp[k, 6] = inv_density[k]
        pp[k, 7] = 1.0
        # EVP: Coriolis at V^p (added in the loop) and no anchor (gamma = 0)
        anchor = 1.0 if method != EVP else 0.0
        r_x, r_y, drag_factor, half_f, w_x, w_y = semi_implicit_constants(
            anchor * u_old[k], anchor * v_old[k], bx[k], by[k], u_water[k], v_water[k], water_coefficient, floe_thickness[k],
            coriolis[k], cos_turn, sin_turn, gamma, dt)
        pp[k, 8] = r_x
        pp[k, 9] = r_y
        pp[k, 10] = drag_factor
        pp[k, 11] = half_f
        pp[k, 12] = w_x
        pp[k, 13] = w_y
        pp[k, 14] = u_water[k]
        pp[k, 15] = v_water[k]
    if n_inactive > 0:
        _free_drift_start(inactive, uv, u_old, v_old, bx, by, u_water, v_water, water_coefficient, floe_thickness,
                          coriolis, cos_turn, sin_turn, dt, relaxation)
        _refresh_ghost_velocity(n_real, uv, ghost_parent, ghost_reflection)
        _fixed_stresses(inactive, uv, inv_density, offsets, neighbours, mdw_x, mdw_y, correction, corrected,
                        strength, ecc_inv2, delta_min, cice_replacement, s11, s22, s12, qs)
        for i in range(n_inactive):
            k = inactive[i]
            pp[k, 0] = s11[k]
            pp[k, 1] = s22[k]
            pp[k, 2] = s12[k]
    # shared[k]: a one-sided entry (another range's particle, or an active particle's entry
    # towards a frozen one) reads q_k at any time of a divergence pass
    shared = np.zeros(n_real, np.bool_)
    for k in range(n_real):
        for p in range(split[k], start[k + 1]):
            j = half_nb[p]
            if j < n_real:
                shared[j] = True
    residual = 0.0
    estimate = 0.0
    scaled = np.zeros(n_real if stop_on_error else 0)
    keep = n_active - int(error_exclude * n_active)
    watch = stop_on_error and method == MEVP and stall_window > 0
    least = np.zeros(max_iterations if watch else 0)
    done = 0
    iterations = max_iterations if n_active > 0 else 0
    for it in range(iterations):
        # stress from V^p
        for c in prange(chunks):
            # the received-term slots start at zero: the previous divergence pass cleared
            # those of the particles no one-sided entry reads; the others (and all of them
            # before the first pass) are cleared here
            for k in range(bounds[c], bounds[c + 1]):
                if shared[k] or it == 0:
                    uv[k, 3] = 0.0
                    uv[k, 4] = 0.0
                    uv[k, 5] = 0.0
            for k in range(bounds[c], bounds[c + 1]):
                uk = uv[k, 0]
                vk = uv[k, 1]
                mk = uv[k, 2]
                inv_m = pp[k, 6]
                if corrected:
                    # the whole gradient, times L_k after the sum (seed eq. 15 with the
                    # Bonet-Lok correction, as velocity_gradient_weighted); the fourth
                    # received term goes to the a_x slot, which is zero outside the
                    # divergence pass and is cleared again once read
                    gxx = 0.0
                    gxy = 0.0
                    gyx = 0.0
                    gyy = 0.0
                    for p in range(start[k], split[k]):
                        j = half_nb[p]
                        du = uv[j, 0] - uk
                        dv = uv[j, 1] - vk
                        mj = uv[j, 2]
                        wx = half_gx[p]
                        wy = half_gy[p]
                        pxx = du * wx
                        pxy = du * wy
                        pyx = dv * wx
                        pyy = dv * wy
                        gxx += mj * pxx
                        gxy += mj * pxy
                        gyx += mj * pyx
                        gyy += mj * pyy
                        uv[j, 3] += mk * pxx
                        uv[j, 4] += mk * pxy
                        uv[j, 5] += mk * pyx
                        uv[j, 6] += mk * pyy
                    for p in range(split[k], start[k + 1]):
                        j = half_nb[p]
                        du = uv[j, 0] - uk
                        dv = uv[j, 1] - vk
                        mj = uv[j, 2]
                        wx = half_gx[p]
                        wy = half_gy[p]
                        gxx += mj * (du * wx)
                        gxy += mj * (du * wy)
                        gyx += mj * (dv * wx)
                        gyy += mj * (dv * wy)
                    gxx = (gxx + uv[k, 3]) * inv_m
                    gxy = (gxy + uv[k, 4]) * inv_m
                    gyx = (gyx + uv[k, 5]) * inv_m
                    gyy = (gyy + uv[k, 6]) * inv_m
                    uv[k, 6] = 0.0
                    c11 = correction[k, 0]
                    c12 = correction[k, 1]
                    c21 = correction[k, 2]
                    c22 = correction[k, 3]
                    gxx, gxy, gyx, gyy = (gxx * c11 + gxy * c21, gxx * c12 + gxy * c22,
                                          gyx * c11 + gyy * c21, gyx * c12 + gyy * c22)
                else:
                    # the symmetric part only (the stress law reads e11, e22, e12): e_xy
                    # holds du/dy + dv/dx
                    exx = 0.0
                    eyy = 0.0
                    exy = 0.0
                    for p in range(start[k], split[k]):
                        j = half_nb[p]
                        du = uv[j, 0] - uk
                        dv = uv[j, 1] - vk
                        mj = uv[j, 2]
                        wx = half_gx[p]
                        wy = half_gy[p]
                        pxx = du * wx
                        pyy = dv * wy
                        pxy = du * wy + dv * wx
                        exx += mj * pxx
                        eyy += mj * pyy
                        exy += mj * pxy
                        uv[j, 3] += mk * pxx
                        uv[j, 4] += mk * pyy
                        uv[j, 5] += mk * pxy
                    for p in range(split[k], start[k + 1]):
                        j = half_nb[p]
                        du = uv[j, 0] - uk
                        dv = uv[j, 1] - vk
                        mj = uv[j, 2]
                        wx = half_gx[p]
                        wy = half_gy[p]
                        exx += mj * (du * wx)
                        eyy += mj * (dv * wy)
                        exy += mj * (du * wy + dv * wx)
                    gxx = (exx + uv[k, 3]) * inv_m
                    gyy = (eyy + uv[k, 4]) * inv_m
                    gxy = 0.5 * ((exy + uv[k, 5]) * inv_m)
                    gyx = gxy
                if frozen[k]:
                    fixed_sq = inv_m * inv_m      # its fixed stress, as _fixed_stresses left it
                    uv[k, 3] = pp[k, 0] * fixed_sq
                    uv[k, 4] = pp[k, 1] * fixed_sq
                    uv[k, 5] = pp[k, 2] * fixed_sq
                    continue
                if method == MEVP:
                    t11, t22, t12, alpha, inv_alpha = _mevp_stress(
                        gxx, gxy, gyx, gyy, pp[k, 3], pp[k, 4], pp[k, 5], ecc_inv2, delta_min, cice_replacement,
                        alpha_min, inv_alpha_min)
                else:
                    t11, t22, t12, zeta = viscous_plastic_stress(gxx, gxy, gyx, gyy, pp[k, 3],
                                                                 ecc_inv2, delta_min, cice_replacement)
                    if method == EVP:
                        alpha = 1.0 + zeta * pp[k, 4]
                    else:
                        alpha = 1.0
                    inv_alpha = 1.0 / alpha
                pp[k, 7] = alpha
                if common:
                    target11[k] = t11
                    target22[k] = t22
                    target12[k] = t12
                else:
                    _relax_row(k, t11, t22, t12, inv_alpha, inv_m, pp, uv)
        if common:
            largest = 1.0
            for k in range(n_real):
                if not frozen[k]:
                    largest = max(largest, pp[k, 7])
            for k in prange(n_real):
                if frozen[k]:
                    continue
                pp[k, 7] = largest
                _relax_row(k, target11[k], target22[k], target12[k], 1.0 / largest, pp[k, 6], pp, uv)
        # the mirror ghosts' stress from their parents' (``mirror_ghost_stress`` reading
        # pp[p] in place of s11[p], which the end of the solve writes) and its q row, in one
        # serial loop between the passes
        for g_i in range(n_ghost):
            p = ghost_parent[g_i]
            i = n_real + g_i
            _mirror_one(n_real, g_i, p, pp[p, 0], pp[p, 1], pp[p, 2], s11, s22, s12, ghost_reflection, ghost_offset,
                        bx, by, mass_density)
            inv_sq = inv_density[i] * inv_density[i]
            uv[i, 3] = s11[i] * inv_sq
            uv[i, 4] = s22[i] * inv_sq
            uv[i, 5] = s12[i] * inv_sq
        # velocity from sigma^{p+1}
        for c in prange(chunks):
            part_sq = 0.0
            part_scaled = 0.0
            for k in range(bounds[c], bounds[c + 1]):
                a11 = uv[k, 3]
                a22 = uv[k, 4]
                a12 = uv[k, 5]
                mk = uv[k, 2]
                ax = 0.0
                ay = 0.0
                for p in range(start[k], split[k]):
                    j = half_nb[p]
                    gx = half_gx[p]
                    gy = half_gy[p]
                    mj = uv[j, 2]
                    t12 = uv[j, 5] + a12
                    tx = (uv[j, 3] + a11) * gx + t12 * gy
                    ty = t12 * gx + (uv[j, 4] + a22) * gy
                    ax += mj * tx
                    ay += mj * ty
                    uv[j, 6] -= mk * tx
                    uv[j, 7] -= mk * ty
                for p in range(split[k], start[k + 1]):
                    j = half_nb[p]
                    gx = half_gx[p]
                    gy = half_gy[p]
                    mj = uv[j, 2]
                    t12 = uv[j, 5] + a12
                    ax += mj * ((uv[j, 3] + a11) * gx + t12 * gy)
                    ay += mj * (t12 * gx + (uv[j, 4] + a22) * gy)
                ax += uv[k, 6]
                ay += uv[k, 7]
                uv[k, 6] = 0.0
                uv[k, 7] = 0.0
                if not shared[k]:
                    # q_k is read in this pass only by k's own entries and the two-sided ones
                    # listed under smaller indices (already visited): clear its slots for the
                    # next strain pass while the row is in cache
                    uv[k, 3] = 0.0
                    uv[k, 4] = 0.0
                    uv[k, 5] = 0.0
                if frozen[k]:
                    continue
                if method == MEVP:
                    beta = pp[k, 7]
                elif method == EVP:
                    beta = float(max_iterations)
                else:
                    beta = 0.0
                rhs_x0 = pp[k, 8]
                rhs_y0 = pp[k, 9]
                if method == EVP:
                    rhs_x0 += pp[k, 11] * uv[k, 1]
                    rhs_y0 -= pp[k, 11] * uv[k, 0]
                un, vn = semi_implicit_velocity_fixed(uv[k, 0], uv[k, 1], ax, ay, rhs_x0, rhs_y0, pp[k, 14],
                                                      pp[k, 15], pp[k, 10], pp[k, 11], pp[k, 12], pp[k, 13],
                                                      cos_turn, sin_turn, beta, gamma, dt)
                du = un - uv[k, 0]
                dv = vn - uv[k, 1]
                step_sq = du * du + dv * dv
                part_sq += step_sq
                if stop_on_error:
                    scaled[k] = beta * math.sqrt(step_sq)
                    part_scaled += beta * beta * step_sq
                uv[k, 0] = un
                uv[k, 1] = vn
            chunk_sq[c] = part_sq
            chunk_scaled[c] = part_scaled
        sq = 0.0
        sq_scaled = 0.0
        for c in range(chunks):
            sq += chunk_sq[c]
            sq_scaled += chunk_scaled[c]
        _refresh_ghost_velocity(n_real, uv, ghost_parent, ghost_reflection)
        residual = math.sqrt(sq / max(n_active, 1))
        history[it] = residual
        done = it + 1
        if stop_on_error:
            estimate = math.sqrt(sq_scaled / max(n_active, 1))
            if error_history is not None:
                error_history[it] = estimate
        stop, estimate = _stop_test(method, it, residual, estimate, stop_on_error, watch, least, min_iterations,
                                    tolerance, keep, n_active, check_every, scaled, frozen, stall_window,
                                    stall_factor)
        if stop or method == EXPLICIT:
            break
    for k in prange(n_real):
        if not frozen[k]:
            s11[k] = pp[k, 0]
            s22[k] = pp[k, 1]
            s12[k] = pp[k, 2]
            if iterations > 0:
                relaxation[k] = pp[k, 7]
    if n_inactive > 0:
        _fixed_stresses(inactive, uv, inv_density, offsets, neighbours, mdw_x, mdw_y, correction, corrected,
                        strength, ecc_inv2, delta_min, cice_replacement, s11, s22, s12, qs)
    for i in range(n_all):
        u[i] = uv[i, 0]
        v[i] = uv[i, 1]
    return done, residual, estimate


# one thread (small particle sets): no thread-pool launch per prange loop
pseudo_iterations_serial = serial_twin(pseudo_iterations, fastmath=PAIR_SUM_FASTMATH)
stress_speed_bounds_serial = serial_twin(stress_speed_bounds)


@njit(cache=True)
def solve_serial(method, n_real, u, v, u_old, v_old, mass, mass_density, smoothing_length, floe_thickness, strength,
                 s11, s22, s12, offsets, neighbours, mdw_x, mdw_y, correction, corrected, bx, by, u_water, v_water,
                 coriolis, water_coefficient, cos_turn, sin_turn, ghost_parent, ghost_reflection, ghost_offset,
                 ecc_inv2, delta_min, cice_replacement, dt, alpha_scale, stiffness, alpha_min, evp_damping,
                 min_iterations, max_iterations, tolerance, history, relaxation, threshold, uniform_alpha,
                 stop_on_error, error_history, error_exclude, check_every, stall_window, stall_factor, retry,
                 fallback_alpha_scale, error_tolerance):
    """``ViscousPlastic.solve`` on one thread in one compiled call (small sets): the active
    set (``stress_speed_bounds_serial`` at ``threshold``, mEVP with threshold > 0 only;
    every particle otherwise), ``pseudo_iterations_serial`` at alpha_scale (with the stall
    test of ``stall_window`` where ``retry``) and, where ``retry`` and the estimate did not
    reach ``error_tolerance``, the step again from its start at ``fallback_alpha_scale``.
    The same kernels, in the same order and with the same arguments, as the Python
    sequence of ``solve``. Returns (iterations of both solves, residual, estimate, active
    count, inactive count, largest inactive bound, stalled, iterations of the first solve
    where redone else 0)."""
    if method == MEVP and threshold > 0.0 and n_real > 0:
        bound = stress_speed_bounds_serial(n_real, offsets, neighbours, mdw_x, mdw_y, mass, mass_density, strength,
                                           ghost_parent, ghost_offset, bx, by, ecc_inv2, dt)
        inactive = np.flatnonzero(bound <= threshold).astype(np.int64)
        largest = 0.0     # the bounds are >= 0
        for i in range(inactive.shape[0]):
            largest = max(largest, bound[inactive[i]])
    else:
        inactive = np.zeros(0, np.int64)
        largest = 0.0
    n_active = n_real - inactive.shape[0]
    n_all = u.shape[0]
    saved = np.empty((5, n_all) if retry else (5, 0))
    if retry:
        for i in range(n_all):
            saved[0, i] = u[i]
            saved[1, i] = v[i]
            saved[2, i] = s11[i]
            saved[3, i] = s22[i]
            saved[4, i] = s12[i]
    window = stall_window if retry else 0
    done, residual, estimate = pseudo_iterations_serial(
        method, n_real, u, v, u_old, v_old, mass_density, smoothing_length, floe_thickness, strength, s11, s22, s12,
        offsets, neighbours, mdw_x, mdw_y, correction, corrected, bx, by, u_water, v_water, coriolis,
        water_coefficient, cos_turn, sin_turn, ghost_parent, ghost_reflection, ghost_offset, ecc_inv2, delta_min,
        cice_replacement, dt, alpha_scale, stiffness, alpha_min, evp_damping, min_iterations, max_iterations,
        tolerance, history, relaxation, inactive, uniform_alpha, stop_on_error, error_history, error_exclude,
        check_every, window, stall_factor)
    stalled = retry and n_active > 0 and done < max_iterations and not estimate < error_tolerance
    first = 0
    if retry and n_active > 0 and not estimate < error_tolerance:
        for i in range(n_all):
            u[i] = saved[0, i]
            v[i] = saved[1, i]
            s11[i] = saved[2, i]
            s22[i] = saved[3, i]
            s12[i] = saved[4, i]
        first = done
        done, residual, estimate = pseudo_iterations_serial(
            method, n_real, u, v, u_old, v_old, mass_density, smoothing_length, floe_thickness, strength, s11, s22,
            s12, offsets, neighbours, mdw_x, mdw_y, correction, corrected, bx, by, u_water, v_water, coriolis,
            water_coefficient, cos_turn, sin_turn, ghost_parent, ghost_reflection, ghost_offset, ecc_inv2,
            delta_min, cice_replacement, dt, fallback_alpha_scale, stiffness, alpha_min, evp_damping,
            min_iterations, max_iterations, tolerance, history, relaxation, inactive, uniform_alpha, stop_on_error,
            error_history, error_exclude, check_every, 0, stall_factor)
        done += first
    return done, residual, estimate, n_active, inactive.shape[0], largest, stalled, first


@njit(cache=True, parallel=True)
def explicit_stable_dt(mass_density, smoothing_length, strength, n_real, delta_min, ecc_inv2, stiffness):
    """min_k M_k l_k^2 / (c zeta_max,k (1 + e^-2)), zeta_max = P / (2 Delta_min): the
    explicit-Euler limit of the viscous term (its largest eigenvalue, from a grid-like
    bound c / l^2 on the SPH second-derivative operator). Infinity when P = 0."""
    limit = np.full(n_real, np.inf)
    for k in prange(n_real):
        zeta_max = strength[k] / (2.0 * delta_min)
        if zeta_max > 0.0:
            limit[k] = (mass_density[k] * smoothing_length[k] ** 2
                        / (stiffness * zeta_max * (1.0 + ecc_inv2)))
    return limit.min() if n_real > 0 else np.inf


@dataclass(frozen=True)
class ViscousPlastic:
    """Viscous-plastic rheology and the method that solves it.

    method: "mevp" (default), "evp", or "explicit" (kept to show why it is not used).
    tolerance: m/s, mEVP stops when the rms velocity increment between two
        pseudo-iterations falls below it (1e-6).
    max_iterations: mEVP iteration cap per time step (500).
    min_iterations: mEVP iterations always run (10).
    evp_subcycles: EVP subcycles N per time step (120; Hunke and Dukowicz use 120-240).
    evp_damping: E0 of the EVP elastic modulus (0.36).
    alpha_min: lower bound on the mEVP alpha = beta (5).
    alpha_scale: c~ of the adaptive alpha (0.5, Kimmritz et al. 2016).
    stiffness: c of the adaptive alpha and of the explicit limit (4; a grid-like bound on
        the SPH operator's largest eigenvalue times l^2).
    explicit_safety: fraction of the explicit stability limit below which the
        "explicit" method may run (0.9).
    check_stability: refuse the explicit method above its limit (True; False only for
        the stability benchmark, which shows the blow-up).
    uniform_alpha: mEVP only: every particle relaxes with the largest alpha_k of the
        iteration instead of its own (False). Ice that moves rigidly then stays rigid
        at any tolerance: with local alpha_k the iterates of strong and weak particles
        differ by up to alpha times the tolerance, strain rates of order Delta_min at
        2 km, and a free patch under uniform forcing spreads by about 1 % a day at
        1e-6 m/s (docs/solver.md, "Free edges"). Costs more iterations where alpha varies.
    wall_reaction: the mirror ghost of particle k, at offset d = x_g - x_k across a wall
        or coast, carries Q sigma_k Q - M_k max(b_k . d, 0) d d^T / |d|^2 instead of the
        plain reflection Q sigma_k Q (True): the stress gradient of equilibrium,
        d sigma_nn / dn = -M b_n (b the explicit acceleration: air stress and tilt),
        continued linearly across the boundary, as the wall pressure of Adami et al.
        (2012, J. Comput. Phys. 231, 7057, eq. 27) continues the hydrostatic gradient.
        Only compressive (b . n > 0): a coast pushes, never pulls. With the plain
        reflection the mirrored stress is even about the wall, its SPH gradient vanishes
        there, and the particles within a smoothing length of it feel less than the
        reaction that holds them against an onshore wind (docs/solver.md, "1-D ridging").
    active_set_bound: m/s, mEVP only: particles whose bound dt B_k on the velocity change
        internal stress can cause in this step (``stress_speed_bounds``: their own and
        their neighbours' strength over the kernel gradients) is at or below it are not
        iterated: they take the free-drift velocity and the VP stress of the final field,
        and the residual is judged over the iterated particles. None (the default): the
        tolerance, so a particle left out is at free drift within what the solve is
        converged to; 0 iterates every particle. 1e-4 m/s, below the velocity error the
        default tolerance leaves (rms 1.4e-4 m/s on the Bohai storm), leaves out a quarter
        of the Bohai particles instead of 4 % (docs/bench/mevp-active-set.md).
    stopping: mEVP only: "increment" (the default): stop when the rms velocity increment
        r_p = rms_k |V_k^{p+1} - V_k^p| < tolerance. "error": stop when the rms error estimate
        E_p = rms_k alpha_k |V_k^{p+1} - V_k^p| < error_tolerance. Each pseudo-iteration moves
        the stress 1/alpha of the way to sigma(V^p); for a linear contraction
        e^{p+1} = (1 - 1/alpha) e^p the distance to the fixed point is
        |V^{p+1} - V^p| / (1 - (1 - 1/alpha)) = alpha |V^{p+1} - V^p| (the linearised mEVP
        iteration with alpha = beta >> 1 contracts at about that rate: Kimmritz, Danilov and
        Losch 2015, J. Comput. Phys. 296, 90), so E_p estimates the velocity error
        and r_p understates it by about alpha (745 median on the Bohai storm at 1 km,
        60 s). ``tolerance`` keeps its meaning (the increment) and stays the default of
        ``active_set_bound``. The rms over particles does not stall on a small cluster
        that does not settle (docs/bench/mevp-relaxation.md); the cap is max_iterations.
    error_tolerance: m/s, the bound on E_p for stopping = "error" (5e-5; with
        alpha_scale = 0.2 matches or beats the increment rule at 1e-6 m/s on the Bohai storm
        and the seed case, docs/bench/mevp-relaxation.md).
    error_exclude: stopping = "error" only: fraction of the iterated particles with the
        largest alpha_k |dV_k| left out of E_p, tested every ``error_check_every``
        iterations (0.01: the setting of every check in docs/bench/mevp-relaxation.md;
        0 tests the plain rms only).
    error_check_every: iterations between the tests of the trimmed E_p (10; it needs a sort).
    fallback_alpha_scale: stopping = "error" with alpha_scale below it only: a solve that
        ends at the cap with E_p above error_tolerance is redone from the step's start
        with this c~ (0.5, the default c~; None: never). Below the stability margin of
        the SPH operator (between 0.1 and 0.15 on the Bohai storm, above 0.25 in a tidal
        coastal cell at dt 1800-3600 s and near 0.2 on the 1 km ridging strip) the
        iteration does not settle; the larger c~ does (docs/bench/mevp-relaxation.md,
        checks (b) and (c)). The iterations returned are both solves'.
    stall_window, stall_factor: with the fallback in force (above), the solve at alpha_scale
        also ends early, and is redone at fallback_alpha_scale, when its estimate has
        stalled: m_p > stall_factor * m_{p - stall_window}, m_p = min_{i <= p} E_i the
        smallest untrimmed E so far, tested every ``error_check_every`` iterations
        (``pseudo_iterations``). At that rate E falls by at most
        stall_factor^((max_iterations - p) / stall_window) before the cap (0.95^8 = 0.66
        from p = 100 at W = 50 and the 500 cap), so a solve more than a factor 1.5 above its
        bound cannot reach it unless the iteration speeds up. W = 50, q = 0.95 are chosen on
        the E_p histories of the 1-D ridging case and the Mehlmann box at c~ 0.2
        (docs/bench/mevp-relaxation.md, "Stall detection"): they flag 1,397 of the 1,398
        ridging solves that end at the cap above their bound (median at 100 iterations
        instead of 500), 16 of the 762 that meet it (2 %, redone at the larger c~: dearer,
        not wrong), and none of the 15 Mehlmann solves that meet it, where E falls slowly
        but steadily (W = 30, q = 0.9 flags 2; the plain E_p in place of m_p flags 27
        ridging solves and 4 Mehlmann ones that meet the bound). The solve at the fallback c~ is not tested: it runs to
        its bound or the cap as before. stall_window = 0: never (the cap only).
    pair_lists: "half" (the default) or "full": on two threads or more, the pseudo-iterations
        visit each real-real pair once per pass on symmetric half lists
        (``pseudo_iterations_half``, ``solver.half_pairs``), the same equations to rounding
        (about 1e-15 relative) with internal forces still cancelling pairwise, the same bits
        run to run; with or without gradient correction (it multiplies the summed gradient).
        The full lists are used regardless for lists that are not symmetric and on one
        thread (``solve_serial``). 9-11 % less CPU per Gaussian iteration and 2-3 % per
        Wendland one than "full" at 50,176 particles on the 2-core machine
        (docs/bench/mevp-half-lists.md).
    """

    method: str = "mevp"
    tolerance: float = 1e-6
    max_iterations: int = 500
    min_iterations: int = 10
    evp_subcycles: int = 120
    evp_damping: float = 0.36
    alpha_min: float = 5.0
    alpha_scale: float = 0.5
    stiffness: float = 4.0
    explicit_safety: float = 0.9
    check_stability: bool = True
    uniform_alpha: bool = False
    wall_reaction: bool = True
    active_set_bound: float | None = None
    stopping: str = "increment"
    error_tolerance: float = 5e-5
    error_exclude: float = 0.01
    fallback_alpha_scale: float | None = 0.5
    error_check_every: int = 10
    stall_window: int = 50
    stall_factor: float = 0.95
    pair_lists: str = "half"

    name = "viscous-plastic"
    needs_stress = True

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"ViscousPlastic.method must be one of {sorted(METHODS)}, got {self.method!r}")
        for name in ("tolerance", "evp_damping", "alpha_scale", "stiffness", "explicit_safety"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ViscousPlastic.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("max_iterations", "evp_subcycles", "min_iterations"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ViscousPlastic.{name} must be >= 1, got {getattr(self, name)!r}")
        if self.active_set_bound is not None and not self.active_set_bound >= 0:
            raise ValueError(f"ViscousPlastic.active_set_bound must be >= 0 m/s, got {self.active_set_bound!r}")
        if self.stopping not in STOPPING:
            raise ValueError(f"ViscousPlastic.stopping must be one of {sorted(STOPPING)}, got {self.stopping!r}")
        if not self.error_tolerance > 0:
            raise ValueError(f"ViscousPlastic.error_tolerance must be > 0 m/s, got {self.error_tolerance!r}")
        if not 0.0 <= self.error_exclude < 0.5:
            raise ValueError(f"ViscousPlastic.error_exclude must be in [0, 0.5), got {self.error_exclude!r}")
        if self.fallback_alpha_scale is not None and not self.fallback_alpha_scale > 0:
            raise ValueError(f"ViscousPlastic.fallback_alpha_scale must be > 0 or None, got "
                             f"{self.fallback_alpha_scale!r}")
        if int(self.error_check_every) < 1:
            raise ValueError(f"ViscousPlastic.error_check_every must be >= 1, got {self.error_check_every!r}")
        if int(self.stall_window) < 0:
            raise ValueError(f"ViscousPlastic.stall_window must be >= 0, got {self.stall_window!r}")
        if not 0.0 < self.stall_factor <= 1.0:
            raise ValueError(f"ViscousPlastic.stall_factor must be in (0, 1], got {self.stall_factor!r}")
        if self.pair_lists not in PAIR_LISTS:
            raise ValueError(f"ViscousPlastic.pair_lists must be one of {sorted(PAIR_LISTS)}, got {self.pair_lists!r}")
        if self.alpha_min < 1.0:
            raise ValueError(f"ViscousPlastic.alpha_min must be >= 1, got {self.alpha_min!r}")

    def stable_explicit_dt(self, work: Workspace, params) -> float:
        """The largest dt (s) at which the plain explicit VP step is stable for this state."""
        return float(explicit_stable_dt(work.mass_density, work.smoothing_length, work.strength,
                                        work.n_real, params.delta_min, params.ellipse_ratio ** -2,
                                        self.stiffness))

    def _ghost_offset(self, work: Workspace) -> np.ndarray:
        n = work.n_real
        parent = work.ghost_parent
        if not self.wall_reaction:
            return np.zeros((parent.shape[0], 2))
        return np.ascontiguousarray(np.column_stack([work.x[n:] - work.x[parent], work.y[n:] - work.y[parent]]))

    def active_set(self, work: Workspace, dt: float, params, ghost_offset: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(active, inactive, bound): the real particles mEVP iterates and those it leaves
        at free drift (int64 indices, ascending), and the per-particle bound dt B_k (m/s,
        ``stress_speed_bounds``). Every particle is active for EVP, the explicit method
        and active_set_bound = 0."""
        n = work.n_real
        threshold = self.tolerance if self.active_set_bound is None else float(self.active_set_bound)
        if METHODS[self.method] != MEVP or threshold <= 0 or n == 0:
            return np.arange(n, dtype=np.int64), np.zeros(0, np.int64), np.full(n, np.inf)
        if ghost_offset is None:
            ghost_offset = self._ghost_offset(work)
        ecc_inv2 = params.ellipse_ratio ** -2
        # the one-thread twin for small sets (as pseudo_iterations): each particle's sum is
        # the same arithmetic, so the bounds are bit-identical, without two pool launches
        bounds = stress_speed_bounds if numba.get_num_threads() > 1 else stress_speed_bounds_serial
        bound = bounds(n, work.offsets, work.neighbours, work.mdw_x, work.mdw_y, work.mass,
                                    work.mass_density, work.strength, work.ghost_parent, ghost_offset,
                                    work.bx, work.by, ecc_inv2, float(dt))
        quiet = bound <= threshold
        return np.flatnonzero(~quiet).astype(np.int64), np.flatnonzero(quiet).astype(np.int64), bound

    def _half_lists(self, work: Workspace, inactive: np.ndarray, threads: int):
        """(bounds, start, split, nb, gx, gy) of ``solver.half_pairs.build_half_pairs`` for
        this step's lists and active set, in max(2, threads) ranges (so one and two threads
        give the same bits); None where the lists are not symmetric (the full lists then)."""
        n = work.n_real
        bounds = chunk_bounds(n, max(2, threads))
        frozen = np.zeros(n, np.bool_)
        frozen[inactive] = True
        start, split, nb, gx, gy, balanced = build_half_pairs(n, work.offsets, work.neighbours, work.dw_x,
                                                              work.dw_y, bounds, frozen)
        if not balanced:
            return None
        return bounds, start, split, nb, gx, gy

    def _run_half(self, work: Workspace, dt: float, params, lists, ghost_offset, code: int, alpha_scale: float,
                  min_iterations: int, iterations: int, limit: float, history, relaxation, inactive,
                  on_error: bool, error_history, stall_window: int = 0):
        """``pseudo_iterations_half`` on ``work`` in place with the half ``lists`` of
        :meth:`_half_lists`: (iterations done, rms increment, error estimate)."""
        bounds, start, split, nb, gx, gy = lists
        return pseudo_iterations_half(
            code, work.n_real, work.u, work.v, work.u_old, work.v_old, work.mass, work.mass_density,
            work.smoothing_length, work.floe_thickness, work.strength,
            work.s11, work.s22, work.s12,
            work.offsets, work.neighbours, work.mdw_x, work.mdw_y, work.correction, work.corrected,
            bounds, start, split, nb, gx, gy,
            work.bx, work.by, work.u_water, work.v_water, work.coriolis, work.water_coefficient,
            work.cos_turn, work.sin_turn, work.ghost_parent, work.ghost_reflection, ghost_offset,
            params.ellipse_ratio ** -2, params.delta_min, params.replacement_pressure == "cice", dt,
            float(alpha_scale), self.stiffness, self.alpha_min, self.evp_damping,
            int(min_iterations), int(iterations), float(limit), history, relaxation, inactive,
            bool(self.uniform_alpha), bool(on_error), error_history, float(self.error_exclude),
            int(self.error_check_every), int(stall_window), float(self.stall_factor))

    def _solve_serial(self, work, dt, params, history, stats, code, iterations, relaxation, ghost_offset, warnings):
        """``solve`` on one thread: the active set, the iterations and the redone solve in one
        compiled call (``solve_serial``); the same kernels, order and arguments as the
        multi-thread sequence below, so the same result to the bit
        (tests/solver/test_fused_rebuild.py)."""
        on_error = code == MEVP and self.stopping == "error"
        threshold = self.tolerance if self.active_set_bound is None else float(self.active_set_bound)
        retry = on_error and self.fallback_alpha_scale is not None and self.fallback_alpha_scale > self.alpha_scale
        error_history = np.zeros(history.shape[0])
        done, residual, estimate, active, inactive, largest, stalled, first = solve_serial(
            code, work.n_real, work.u, work.v, work.u_old, work.v_old, work.mass, work.mass_density,
            work.smoothing_length, work.floe_thickness, work.strength, work.s11, work.s22, work.s12,
            work.offsets, work.neighbours, work.mdw_x, work.mdw_y, work.correction, work.corrected,
            work.bx, work.by, work.u_water, work.v_water, work.coriolis, work.water_coefficient,
            work.cos_turn, work.sin_turn, work.ghost_parent, work.ghost_reflection, ghost_offset,
            params.ellipse_ratio ** -2, params.delta_min, params.replacement_pressure == "cice", float(dt),
            float(self.alpha_scale), float(self.stiffness), float(self.alpha_min), float(self.evp_damping),
            int(self.min_iterations), iterations, float(self.error_tolerance if on_error else self.tolerance),
            history, relaxation, float(threshold), bool(self.uniform_alpha), on_error, error_history,
            float(self.error_exclude), int(self.error_check_every), int(self.stall_window), float(self.stall_factor),
            bool(retry), float(self.fallback_alpha_scale or 0.0), float(self.error_tolerance))
        if first:
            how = "stalled above" if stalled else "did not reach"
            warnings.append(f"mEVP error estimate {how} {self.error_tolerance:g} m/s in {first} "
                            f"iterations at alpha_scale {self.alpha_scale:g}; redone at "
                            f"{self.fallback_alpha_scale:g}")
        if stats is not None:
            stats["active"] = int(active)
            stats["inactive"] = int(inactive)
            stats["largest_inactive_bound"] = float(largest)
            stats["stalled"] = bool(stalled)
            stats["fallback_iterations"] = int(first)
            stats["error_estimate"] = float(estimate) if on_error else float("nan")
            stats["error_history"] = error_history[:done].copy()
        return self._finish(code, on_error, active, done, residual, estimate, warnings, dt)

    def _finish(self, code, on_error, active, done, residual, estimate, warnings, dt):
        if on_error and active and not estimate < self.error_tolerance:
            warnings.append(f"mEVP stopped at {done} iterations with error estimate {estimate:.3g} m/s "
                            f"above error tolerance {self.error_tolerance:g} m/s")
        elif code == MEVP and not on_error and active and residual >= self.tolerance:
            warnings.append(f"mEVP stopped at {done} iterations with residual {residual:.3g} m/s "
                            f"above tolerance {self.tolerance:g} m/s")
        if not np.isfinite(residual):
            raise UnstableError(f"viscous-plastic solver ({self.method}) diverged at dt = {dt:g} s "
                                f"(non-finite velocity increment)")
        return done, residual, warnings

    def solve(self, work: Workspace, dt: float, params, history: np.ndarray | None = None,
              stats: dict | None = None) -> tuple[int, float, list[str]]:
        """Advance velocity and stress of the real particles in place.

        Returns (iterations, rms residual in m/s over the iterated particles, warnings).
        ``stats``, when given, receives "active" and "inactive" (particle counts) and
        "largest_inactive_bound" (m/s, the largest dt B_k left at free drift; 0 when
        none), "error_estimate" (m/s, the E_p last tested; NaN for the increment rule),
        "error_history" (E_p of every iteration of the last solve) and
        "fallback_iterations" (iterations of a solve redone at ``fallback_alpha_scale``; 0
        when none) and "stalled" (True where the first solve ended on the stall test of
        ``stall_window``, before the cap). Raises UnstableError for the explicit method above its stability limit."""
        warnings: list[str] = []
        code = METHODS[self.method]
        if code == EXPLICIT:
            limit = self.stable_explicit_dt(work, params)
            if self.check_stability and dt > self.explicit_safety * limit:
                raise UnstableError(
                    f"explicit viscous-plastic step is unstable at dt = {dt:g} s: its limit for this "
                    f"state is {limit:.3g} s (M l^2 / (c zeta_max (1 + e^-2))); use method 'mevp' "
                    f"or 'evp', or dt <= {self.explicit_safety * limit:.3g} s")
            iterations = 1
        elif code == EVP:
            iterations = int(self.evp_subcycles)
        else:
            iterations = int(self.max_iterations)
        if history is None or history.shape[0] < iterations:
            history = np.zeros(iterations)
        relaxation = np.empty(work.n_real)
        ghost_offset = self._ghost_offset(work)
        threads = numba.get_num_threads()
        if threads == 1:
            return self._solve_serial(work, dt, params, history, stats, code, iterations, relaxation, ghost_offset,
                                      warnings)
        active, inactive, bound = self.active_set(work, dt, params, ghost_offset)
        if stats is not None:
            stats["active"] = int(active.size)
            stats["inactive"] = int(inactive.size)
            stats["largest_inactive_bound"] = float(bound[inactive].max()) if inactive.size else 0.0
        kernel = pseudo_iterations if threads > 1 else pseudo_iterations_serial
        lists = None
        if self.pair_lists == "half" and kernel is not pseudo_iterations_serial:
            lists = self._half_lists(work, inactive, threads)
        on_error = code == MEVP and self.stopping == "error"
        limit = self.error_tolerance if on_error else self.tolerance
        error_history = np.zeros(history.shape[0])
        retry = on_error and self.fallback_alpha_scale is not None and self.fallback_alpha_scale > self.alpha_scale
        if retry:
            start = [a.copy() for a in (work.u, work.v, work.s11, work.s22, work.s12)]

        def run(alpha_scale, stall_window=0):
            if lists is not None:
                return self._run_half(work, dt, params, lists, ghost_offset, code, alpha_scale,
                                      int(self.min_iterations), iterations, limit, history, relaxation, inactive,
                                      on_error, error_history, stall_window)
            return kernel(
                code, work.n_real, work.u, work.v, work.u_old, work.v_old, work.mass_density,
                work.smoothing_length, work.floe_thickness, work.strength,
                work.s11, work.s22, work.s12,
                work.offsets, work.neighbours, work.mdw_x, work.mdw_y, work.correction, work.corrected,
                work.bx, work.by, work.u_water, work.v_water, work.coriolis, work.water_coefficient,
                work.cos_turn, work.sin_turn, work.ghost_parent, work.ghost_reflection, ghost_offset,
                params.ellipse_ratio ** -2, params.delta_min, params.replacement_pressure == "cice", dt,
                alpha_scale, self.stiffness, self.alpha_min, self.evp_damping,
                int(self.min_iterations), iterations, limit, history, relaxation, inactive,
                bool(self.uniform_alpha), on_error, error_history, float(self.error_exclude),
                int(self.error_check_every), int(stall_window), float(self.stall_factor))

        done, residual, estimate = run(self.alpha_scale, int(self.stall_window) if retry else 0)
        stalled = retry and active.size > 0 and done < iterations and not estimate < self.error_tolerance
        if stats is not None:
            stats["stalled"] = bool(stalled)
        if retry and active.size and not estimate < self.error_tolerance:
            # the smaller c~ did not settle (below the stability margin of this state):
            # the step again from its start with the fallback c~
            for target, saved in zip((work.u, work.v, work.s11, work.s22, work.s12), start):
                target[...] = saved
            first = done
            done, residual, estimate = run(float(self.fallback_alpha_scale))
            how = "stalled above" if stalled else "did not reach"
            warnings.append(f"mEVP error estimate {how} {self.error_tolerance:g} m/s in {first} "
                            f"iterations at alpha_scale {self.alpha_scale:g}; redone at "
                            f"{self.fallback_alpha_scale:g}")
            if stats is not None:
                stats["fallback_iterations"] = first
            done += first
        if stats is not None:
            stats["error_estimate"] = float(estimate) if on_error else float("nan")
            stats["error_history"] = error_history[:done].copy()
        if stats is not None and "fallback_iterations" not in stats:
            stats["fallback_iterations"] = 0
        return self._finish(code, on_error, active.size, done, residual, estimate, warnings, dt)
