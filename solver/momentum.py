"""Momentum balance of seed eq. 14 with semi-implicit Coriolis and water drag.

    M dV/dt = -M f k x V - M g grad(xi) + tau_a + tau_w + div(sigma)

with f = 2 Omega sin(lat), tau_a = A rho_a C_a |U_a| U_a and
tau_w = A rho_w C_w |U_w - V| R(theta_w) (U_w - V) (shared PHYSICS.md section 2).

One velocity update, for free drift and for every pseudo-iteration of the stress
solvers, solves per particle the 2 x 2 system

    beta (V' - V^p) + gamma (V' - V^n) = dt [ a_sigma + b + (c_w/M) R (U_w - V')
                                             - f k x (V' + V_old) / 2 ]

with c_w = A rho_w C_w |U_w - V^p| lagged, b = tilt + tau_a / M, and a_sigma the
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


@njit(cache=True, parallel=True, fastmath=True)
def free_drift_update(u, v, bx, by, u_water, v_water, water_coefficient, floe_thickness, coriolis,
                      cos_turn, sin_turn, dt, n, picard_passes):
    """Free drift (no internal stress): V^{n+1} from V^n in place, re-lagging the
    water-drag speed ``picard_passes`` times. Returns the squared last increment."""
    residual = 0.0
    for k in prange(n):
        un = u[k]
        vn = v[k]
        up = un
        vp = vn
        last = 0.0
        for _ in range(picard_passes):
            unew, vnew = semi_implicit_velocity(up, vp, un, vn, un, vn, 0.0, 0.0, bx[k], by[k],
                                                u_water[k], v_water[k], water_coefficient,
                                                floe_thickness[k], coriolis[k], cos_turn, sin_turn,
                                                0.0, 1.0, dt)
            last = (unew - up) ** 2 + (vnew - vp) ** 2
            up = unew
            vp = vnew
        u[k] = up
        v[k] = vp
        residual += last
    return residual
