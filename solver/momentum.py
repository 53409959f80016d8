"""Momentum balance of seed eq. 14 with semi-implicit Coriolis and water drag.

    M dV/dt = -M f k x V - M g grad(xi) + tau_a + tau_w + div(sigma)

with f = 2 Omega sin(lat), tau_a = A rho_a C_a |U_a| U_a and
tau_w = A rho_w C_w |U_w - V| R(theta_w) (U_w - V) (shared PHYSICS.md section 2).

One velocity update, for free drift and for every pseudo-iteration of the stress
solvers, solves per particle the 2 x 2 system

    beta (V' - V^p) + gamma (V' - V^n) = dt [ a_sigma + b + (c_w/M) R (U_w - V')
                                             - f k x (V' + V_old) / 2 ]

with c_w = A rho_w C_w |U_w - V^p| lagged (free drift: at V', solved by Newton in
``free_drift_velocity``), b = tilt + tau_a / M, and a_sigma the
stress divergence per unit mass. Crank-Nicolson Coriolis is a rotation with
exactly unit amplitude, so an inertial oscillation neither grows nor decays; the
implicit drag is unconditionally stable. At a steady state the update reproduces
the continuous balance exactly.
  free drift / explicit VP:  beta = 0, gamma = 1, V_old = V^n
  mEVP (Kimmritz et al. 2015): beta = alpha_k, gamma = 1, V_old = V^n
  EVP (Hunke and Dukowicz 1997): beta = N, gamma = 0, V_old = V^p
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .blocks import block_count, block_range


@njit(cache=True, parallel=True, fastmath=True)
def explicit_acceleration(u_air, v_air, tilt_x, tilt_y, floe_thickness, air_coefficient, n):
    """b = tilt + tau_a / M (m/s2). With A in front of the drag, tau_a / M =
    rho_a C_a |U_a| U_a / (rho_i h), independent of concentration;
    air_coefficient = rho_a C_a / rho_i (dimensionless), floe_thickness h in m."""
    bx = np.empty(n)
    by = np.empty(n)
    for k in prange(n):
        speed = math.sqrt(u_air[k] * u_air[k] + v_air[k] * v_air[k])
        scale = air_coefficient * speed / floe_thickness[k]
        bx[k] = tilt_x[k] + scale * u_air[k]
        by[k] = tilt_y[k] + scale * v_air[k]
    return bx, by


@njit(cache=True, fastmath=True)
def explicit_acceleration_serial(u_air, v_air, tilt_x, tilt_y, floe_thickness, air_coefficient, n):
    """``explicit_acceleration`` on one thread without a thread-pool launch (small sets).
    The same arithmetic as the parallel compilation, to the bit: that one contracts
    |U_a|^2 into fma(v, v, u u), which this source order reproduces (a plain serial
    compilation of the parallel source contracts fma(u, u, v v) and differs in the last
    bit; tests/solver/test_small_sets.py checks the two agree)."""
    bx = np.empty(n)
    by = np.empty(n)
    for k in range(n):
        speed = math.sqrt(v_air[k] * v_air[k] + u_air[k] * u_air[k])
        scale = air_coefficient * speed / floe_thickness[k]
        bx[k] = tilt_x[k] + scale * u_air[k]
        by[k] = tilt_y[k] + scale * v_air[k]
    return bx, by


@njit(cache=True, fastmath=True, inline="always")
def semi_implicit_velocity(uk, vk, u_anchor, v_anchor, u_old, v_old, ax, ay, bx, by,
                           u_water, v_water, water_coefficient, floe_thickness, coriolis,
                           cos_turn, sin_turn, beta, gamma, dt):
    """Solve the 2 x 2 update above for one particle; returns (u', v') in m/s.

    water_coefficient = rho_w C_w / rho_i (1), so that c_w / M = that * |U_w - V^p| / h.
    """
    du = u_water - uk
    dv = v_water - vk
    drag = dt * water_coefficient * math.sqrt(du * du + dv * dv) / floe_thickness
    half_f = 0.5 * dt * coriolis
    diag = beta + gamma + drag * cos_turn
    off = drag * sin_turn + half_f
    rhs_x = (beta * uk + gamma * u_anchor + dt * (ax + bx)
             + drag * (cos_turn * u_water - sin_turn * v_water) + half_f * v_old)
    rhs_y = (beta * vk + gamma * v_anchor + dt * (ay + by)
             + drag * (sin_turn * u_water + cos_turn * v_water) - half_f * u_old)
    inv = 1.0 / (diag * diag + off * off)
    return (diag * rhs_x + off * rhs_y) * inv, (diag * rhs_y - off * rhs_x) * inv


@njit(cache=True, fastmath=True, inline="always")
def semi_implicit_velocity_fixed(uk, vk, ax, ay, rhs_x0, rhs_y0, u_water, v_water, drag_factor, half_f,
                                 water_x, water_y, cos_turn, sin_turn, beta, gamma, dt):
    """``semi_implicit_velocity`` with the parts that are fixed over a step precomputed
    (``semi_implicit_constants``); the same update to rounding (the sums are regrouped).
    Returns (u', v') in m/s."""
    du = u_water - uk
    dv = v_water - vk
    drag = drag_factor * math.sqrt(du * du + dv * dv)
    diag = beta + gamma + drag * cos_turn
    off = drag * sin_turn + half_f
    rhs_x = beta * uk + dt * ax + rhs_x0 + drag * water_x
    rhs_y = beta * vk + dt * ay + rhs_y0 + drag * water_y
    inv = 1.0 / (diag * diag + off * off)
    return (diag * rhs_x + off * rhs_y) * inv, (diag * rhs_y - off * rhs_x) * inv


@njit(cache=True, fastmath=True, inline="always")
def semi_implicit_constants(u_old, v_old, bx, by, u_water, v_water, water_coefficient, floe_thickness, coriolis,
                            cos_turn, sin_turn, gamma, dt):
    """The step's fixed parts of ``semi_implicit_velocity`` for one particle, anchored at
    V^n = (u_old, v_old) (mEVP, explicit; for EVP, whose Coriolis term is at V^p and
    gamma = 0, the caller passes zeros and adds half_f (v^p, -u^p)): (rhs_x0, rhs_y0, drag_factor,
    half_f, water_x, water_y) with drag_factor = dt rho_w C_w / (rho_i h) (1/(m/s)),
    half_f = dt f / 2, (water_x, water_y) = R(theta_w) U_w and
    rhs0 = gamma V^n + dt b + half_f (v_old, -u_old)."""
    half_f = 0.5 * dt * coriolis
    return (gamma * u_old + dt * bx + half_f * v_old, gamma * v_old + dt * by - half_f * u_old,
            dt * water_coefficient / floe_thickness, half_f,
            cos_turn * u_water - sin_turn * v_water, sin_turn * u_water + cos_turn * v_water)


#: Newton steps at most for the free-drift drag speed (converges in 3-6 from the start below)
FREE_DRIFT_NEWTON_STEPS = 30
#: relative change of the drag speed at which the Newton iteration stops (near rounding)
FREE_DRIFT_NEWTON_TOLERANCE = 1e-14


@njit(cache=True, fastmath=True, inline="always")
def free_drift_velocity(un, vn, bx, by, u_water, v_water, water_coefficient, floe_thickness, coriolis,
                        cos_turn, sin_turn, dt):
    """One free-drift step (beta = 0, gamma = 1 above) with the water drag implicit in its
    speed too: c_w = A rho_w C_w |U_w - V'| at the new velocity, not lagged. Returns
    (u', v', |ds|^2) in m/s and (m/s)^2, the last Newton change of the drag speed squared.

    With W = V' - U_w (relative velocity), q = dt rho_w C_w / (rho_i h) (1/(m/s)) and
    g = dt f / 2, the update above is M W = r with M = a I + c k x, a = 1 + q s cos(theta),
    c = q s sin(theta) + g, s = |W| and
        r = V^n - U_w + dt b - g k x (U_w + V^n),
    so s solves s^2 (a^2 + c^2) = |r|^2: a quartic with positive coefficients for
    theta, f >= 0 (increasing and convex for s > 0), solved by Newton from the root of
    s (1 + q s) = |r|, then W = (a r - c k x r) / (a^2 + c^2). Lagging s instead (re-evaluated
    a fixed number of times) converges only as 1 - 2 / (q s) per step when q s >> 1 (thin ice at
    long steps: docs/bench/stability.md), and reaches the same V' when it converges.
    """
    q = dt * water_coefficient / floe_thickness
    g = 0.5 * dt * coriolis
    rx = un - u_water + dt * bx + g * (v_water + vn)
    ry = vn - v_water + dt * by - g * (u_water + un)
    r = math.sqrt(rx * rx + ry * ry)
    if not r < math.inf:           # overflowed or NaN forcing: a non-finite velocity the caller refuses
        return math.nan, math.nan, 0.0
    s = 2.0 * r / (1.0 + math.sqrt(1.0 + 4.0 * q * r))
    change = 0.0
    for _ in range(FREE_DRIFT_NEWTON_STEPS):
        a = 1.0 + q * s * cos_turn
        c = q * s * sin_turn + g
        value = s * s * (a * a + c * c) - r * r
        slope = 2.0 * s * (a * a + c * c) + 2.0 * s * s * q * (a * cos_turn + c * sin_turn)
        if not (0.0 < slope < math.inf):   # only where s^4 q^2 overflows (|r| > ~1e150 m/s)
            break
        step = value / slope
        s_new = max(s - step, 0.0)
        change = s_new - s
        s = s_new
        if abs(change) <= FREE_DRIFT_NEWTON_TOLERANCE * (s + 1e-300):
            break
    a = 1.0 + q * s * cos_turn
    c = q * s * sin_turn + g
    inv = 1.0 / (a * a + c * c)
    return u_water + (a * rx + c * ry) * inv, v_water + (a * ry - c * rx) * inv, change * change


# fast-math without "nnan"/"ninf", so that the finiteness guard in free_drift_velocity stays, and
# without "reassoc": with it and "contract" together LLVM made the free-drift loop 3.5x slower
# (100,000 particles, one thread, 22.6 against 6.3 ms on the Intel build machine of
# docs/bench/free-drift-machine.md); the sums then run in loop order
FREE_DRIFT_FASTMATH = {"nsz", "arcp", "contract", "afn"}


@njit(cache=True, parallel=True, fastmath=FREE_DRIFT_FASTMATH)
def free_drift_update(u, v, bx, by, u_water, v_water, water_coefficient, floe_thickness, coriolis,
                      cos_turn, sin_turn, dt, n):
    """Free drift (no internal stress): V^{n+1} from V^n in place, the drag speed solved
    with the new velocity (``free_drift_velocity``). Returns the sum over particles of the
    last squared Newton change of the drag speed, (m/s)^2."""
    blocks = block_count(n)
    sums = np.zeros(blocks)  # added in block order: the same bits under any threading layer (solver.blocks)
    for b in prange(blocks):
        lo, hi = block_range(b, n)
        part = 0.0
        for k in range(lo, hi):
            unew, vnew, last = free_drift_velocity(u[k], v[k], bx[k], by[k], u_water[k], v_water[k],
                                                   water_coefficient, floe_thickness[k], coriolis[k],
                                                   cos_turn, sin_turn, dt)
            u[k] = unew
            v[k] = vnew
            part += last
        sums[b] = part
    residual = 0.0
    for b in range(blocks):
        residual += sums[b]
    return residual
