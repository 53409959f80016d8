"""Particle state of the SPH sea-ice model, as a structure of arrays.

Every array has one entry per particle (length N). Units are in the comments and
follow shared PHYSICS.md section 1: ``floe_thickness`` is the thickness h of the
floes a particle stands for, ``mean_thickness`` is hbar = A*h, and
``mass_density`` is M = rho_i * hbar (kg/m2), obtained by SPH summation.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

FLOAT = np.float64


@dataclass
class ParticleState:
    """SoA particle state. Positions are in metres in the scene's local projection."""

    x: np.ndarray                 # m, easting in the local projection
    y: np.ndarray                 # m, northing in the local projection
    lat: np.ndarray               # degrees north, kept for the Coriolis parameter
    u: np.ndarray                 # m/s, velocity along x
    v: np.ndarray                 # m/s, velocity along y
    mass: np.ndarray              # kg, ice mass carried by the particle
    floe_thickness: np.ndarray    # m, h
    smoothing_length: np.ndarray  # m, l
    s11: np.ndarray               # N/m, vertically integrated stress sigma_11
    s22: np.ndarray               # N/m, sigma_22
    s12: np.ndarray               # N/m, sigma_12
    mass_density: np.ndarray      # kg/m2, M = sum_j m_j W_kj
    mean_thickness: np.ndarray    # m, hbar = M / rho_i
    concentration: np.ndarray     # 1, A = min(1, hbar / h)
    reference_mass_density: np.ndarray  # kg/m2, M_k^0 for the smoothing-length law (seed eq. 10)
    reference_smoothing_length: np.ndarray  # m, l0 for the smoothing-length law
    alive: np.ndarray             # bool, False once a particle is retired (left domain, melted)
    ids: np.ndarray               # int64, stable particle identifiers

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    @property
    def n_alive(self) -> int:
        return int(np.count_nonzero(self.alive))

    @classmethod
    def create(
        cls,
        x: np.ndarray,
        y: np.ndarray,
        lat: np.ndarray,
        mass: np.ndarray,
        floe_thickness: np.ndarray,
        smoothing_length: np.ndarray,
        u: np.ndarray | None = None,
        v: np.ndarray | None = None,
    ) -> "ParticleState":
        """Build a state with zero stress; derived fields are filled by the caller's
        first density evaluation (they start as NaN so that a missed update shows)."""
        n = len(x)

        def arr(a, fill=0.0):
            if a is None:
                return np.full(n, fill, dtype=FLOAT)
            return np.ascontiguousarray(np.asarray(a, dtype=FLOAT)).copy()

        nan = np.full(n, np.nan, dtype=FLOAT)
        return cls(
            x=arr(x), y=arr(y), lat=arr(lat), u=arr(u), v=arr(v), mass=arr(mass),
            floe_thickness=arr(floe_thickness), smoothing_length=arr(smoothing_length),
            s11=np.zeros(n), s22=np.zeros(n), s12=np.zeros(n),
            mass_density=nan.copy(), mean_thickness=nan.copy(), concentration=nan.copy(),
            reference_mass_density=nan.copy(), reference_smoothing_length=arr(smoothing_length),
            alive=np.ones(n, dtype=np.bool_), ids=np.arange(n, dtype=np.int64),
        )

    def copy(self) -> "ParticleState":
        return ParticleState(**{name: getattr(self, name).copy() for name in ARRAY_NAMES})

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by field name, in declaration order."""
        return {name: getattr(self, name) for name in ARRAY_NAMES}


# the field names, listed once: dataclasses.fields() costs more than the per-step checks it feeds
ARRAY_NAMES = tuple(f.name for f in fields(ParticleState))
