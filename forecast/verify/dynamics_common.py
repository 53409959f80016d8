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
                      water_density=1026.0, water_drag=5.5e-3, ice_density=900.0, u_water=0.0, v_water=0.0):
    """Analytic steady free drift (PHYSICS.md section 5 case 1) in a current W, without
    tilt, with A in front of both drags so that it cancels:
        rho_i h f k x V + rho_w C_w |V - W| (V - W) = rho_a C_a |U_a| U_a.
    With D = V - W in complex form, (i a + b s) D = T - i a W, a = rho_i h f, b = rho_w C_w,
    s = |D|, so |i a + b s| s = |T - i a W| and
    s^2 = (-a^2 + sqrt(a^4 + 4 b^2 |T - i a W|^2)) / (2 b^2)  (W = 0: still water)."""
    wind = np.asarray(u_air) + 1j * np.asarray(v_air)
    water = np.asarray(u_water) + 1j * np.asarray(v_water)
    stress = air_density * air_drag * np.abs(wind) * wind
    a = ice_density * np.asarray(thickness) * np.asarray(coriolis)
    b = water_density * water_drag
    load = stress - 1j * a * water
    speed_sq = (-a ** 2 + np.sqrt(a ** 4 + 4 * b ** 2 * np.abs(load) ** 2)) / (2 * b ** 2)
    velocity = water + load / (1j * a + b * np.sqrt(speed_sq))
    return velocity.real, velocity.imag
