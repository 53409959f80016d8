"""Diagnostics of one dynamics step, returned (never printed) by DynamicsModel.step."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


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
    warnings: list[str] = field(default_factory=list)


def alive_picker(alive: np.ndarray):
    """A function returning an array's alive entries: the array itself (no masked
    copy) when no particle is retired."""
    if alive.all():
        return lambda arr: arr
    return lambda arr: arr[alive]


def fill_totals(diag: StepDiagnostics, state, dt: float) -> None:
    """Kinetic energy 0.5 sum m |V|^2, mass, momentum and the CFL number max |V| dt / l
    over the alive particles of ``state``, into ``diag``."""
    pick = alive_picker(state.alive)
    m = pick(state.mass)
    u = pick(state.u)
    v = pick(state.v)
    diag.kinetic_energy = float(0.5 * np.sum(m * (u * u + v * v)))
    diag.total_mass = float(np.sum(m))
    diag.momentum_x = float(np.sum(m * u))
    diag.momentum_y = float(np.sum(m * v))
    diag.cfl = float(np.max(np.hypot(u, v) * dt / pick(state.smoothing_length))) if m.size else 0.0
