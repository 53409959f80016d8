"""Shared set-up for the dynamics verification cases: lattices of particles and
analytic forcing, built from the solver's public API only."""
from __future__ import annotations

import numpy as np

from solver.forcing import DynamicsForcing
from solver.state import ParticleState


def lattice_state(nx: int, ny: int, spacing: float, thickness, concentration=1.0, lat: float = 40.0,
                  x0: float = 0.0, y0: float = 0.0, ice_density: float = 900.0) -> ParticleState:
    """Particles at cell centres x0 + (i + 1/2) spacing, y0 + (j + 1/2) spacing, each
    carrying the ice of its square cell: m = rho_i A h spacing^2, with l0 = spacing.

    ``thickness`` and ``concentration`` are scalars or callables of (x, y) in metres."""
    xs, ys = np.meshgrid(x0 + (np.arange(nx) + 0.5) * spacing, y0 + (np.arange(ny) + 0.5) * spacing)
    x = xs.ravel()
    y = ys.ravel()
    h = thickness(x, y) if callable(thickness) else np.full(x.size, float(thickness))
    a = concentration(x, y) if callable(concentration) else np.full(x.size, float(concentration))
    mass = ice_density * a * h * spacing * spacing
    return ParticleState.create(x, y, np.full(x.size, lat), mass, h, np.full(x.size, spacing))


def isolated_particles(n: int, thickness: float, concentration: float, smoothing_length: float,
                       lat, separation: float = 1.0e5, ice_density: float = 900.0) -> ParticleState:
    """n particles far apart (no neighbours), each with M = rho_i A h exactly:
    m = rho_i A h pi l^2, since M = m W(0) = m / (pi l^2) for the Gaussian."""
    x = np.arange(n) * separation
    y = np.zeros(n)
    mass = np.full(n, ice_density * concentration * thickness * np.pi * smoothing_length ** 2)
    lat_arr = np.broadcast_to(np.asarray(lat, float), (n,)).copy()
    return ParticleState.create(x, y, lat_arr, mass, np.full(n, thickness), np.full(n, smoothing_length))


def uniform_forcing(n: int, u_air=0.0, v_air=0.0, u_water=0.0, v_water=0.0,
                    dudt_water=0.0, dvdt_water=0.0) -> DynamicsForcing:
    """Forcing with per-particle or uniform values (scalars broadcast)."""
    def arr(v):
        return np.broadcast_to(np.asarray(v, float), (n,)).copy()
    return DynamicsForcing(arr(u_air), arr(v_air), arr(u_water), arr(v_water), arr(dudt_water), arr(dvdt_water))


def free_drift_steady(u_air, v_air, thickness, coriolis, air_density=1.3, air_drag=1.2e-3,
                      water_density=1026.0, water_drag=5.5e-3, ice_density=900.0, u_water=0.0, v_water=0.0,
                      water_turning_angle_deg=0.0, tilt_from_currents=False):
    """Analytic steady free drift (PHYSICS.md section 5 case 1) in a current W, with A in
    front of both drags so that it cancels, and the water stress turned by R(theta_w):
        rho_i h f k x V + rho_w C_w |V - W| R(theta_w) (V - W) = rho_a C_a |U_a| U_a + M tilt.
    Without tilt M tilt = 0; with tilt "from currents" (steady W) it is rho_i h f k x W.
    With D = V - W in complex form, (i a + b s e^{i theta}) D = L, a = rho_i h f,
    b = rho_w C_w, s = |D|, L = T - i a W without tilt and L = T with it, so s solves
        s^2 |i a + b s e^{i theta}|^2 = b^2 s^4 + 2 a b sin(theta) s^3 + a^2 s^2 = |L|^2,
    whose left side increases with s for |theta| < 70 degrees (one positive root). At
    theta = 0: s^2 = (-a^2 + sqrt(a^4 + 4 b^2 |L|^2)) / (2 b^2); otherwise the root of the
    quartic (numpy.roots), polished by Newton steps."""
    wind = np.asarray(u_air) + 1j * np.asarray(v_air)
    water = np.asarray(u_water) + 1j * np.asarray(v_water)
    stress = air_density * air_drag * np.abs(wind) * wind
    a = ice_density * np.asarray(thickness) * np.asarray(coriolis)
    b = water_density * water_drag
    load = stress if tilt_from_currents else stress - 1j * a * water
    theta = np.radians(water_turning_angle_deg)
    if theta == 0.0:
        speed = np.sqrt((-a ** 2 + np.sqrt(a ** 4 + 4 * b ** 2 * np.abs(load) ** 2)) / (2 * b ** 2))
    else:
        a_all, load_all = np.broadcast_arrays(a, np.abs(load))
        speed = np.empty(a_all.shape)
        for i in np.ndindex(a_all.shape):
            ai, li = float(a_all[i]), float(load_all[i])
            roots = np.roots([b * b, 2 * ai * b * np.sin(theta), ai * ai, 0.0, -li * li])
            s = max(r.real for r in roots if abs(r.imag) <= 1e-9 * abs(r) and r.real >= 0.0)
            for _ in range(3):
                value = b * b * s ** 4 + 2 * ai * b * np.sin(theta) * s ** 3 + ai * ai * s * s - li * li
                slope = 4 * b * b * s ** 3 + 6 * ai * b * np.sin(theta) * s * s + 2 * ai * ai * s
                if slope > 0.0:
                    s -= value / slope
            speed[i] = s
    turn = np.exp(1j * theta) if theta != 0.0 else 1.0
    velocity = water + load / (1j * a + b * speed * turn)
    return velocity.real, velocity.imag
