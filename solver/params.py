"""Physical parameters of the sea-ice momentum balance (shared PHYSICS.md sections 2-3).

Defaults are the seed values of Ji and Yue (2001) and the shared CONTRACT.md
``[physics]`` table; the Hibler/CICE strength P* = 2.75e4 N/m2 is an option
through ``ice_strength``.
"""
from __future__ import annotations

from dataclasses import dataclass

REPLACEMENT_PRESSURES = ("cice", "hibler")
TILTS = ("from-currents", "ssh", "none")


@dataclass(frozen=True)
class IceParams:
    """Parameters of seed eq. 14 and the Hibler viscous-plastic law (seed eq. 3).

    ice_density: rho_i, kg/m3 (900).
    air_density: rho_a, kg/m3 (1.3).
    water_density: rho_w, kg/m3 (1026).
    air_drag: C_a, 1, 10-m wind (1.2e-3).
    water_drag: C_w, 1 (5.5e-3); 0 switches ocean drag off (inertial-oscillation case).
    water_turning_angle_deg: theta_w, degrees, rotation R(theta_w) of the water stress (0), within +-60.
    ice_strength: P0 (seed) or P*, N/m2 per m of mean thickness (1.0e4).
    strength_concentration_exponent: C in P = P0 hbar exp(-C (1 - A)) (20).
    ellipse_ratio: e, ratio of the yield-ellipse axes (2).
    delta_min: Delta_min, 1/s, viscosity cap zeta <= P / (2 Delta_min) (2e-9).
    replacement_pressure: "cice" P_r = P Delta / max(Delta, Delta_min), or
        "hibler" P_r = P (seed, Hibler 1979).
    tilt: sea-surface tilt "from-currents" (-g grad xi = dU_w/dt + f k x U_w),
        "ssh" (-g grad xi from a sea-surface-height gradient), or "none".
    gravity: g, m/s2 (9.81).
    earth_rotation: Omega, 1/s (7.2921e-5); f = 2 Omega sin(lat) per particle.
    """

    ice_density: float = 900.0
    air_density: float = 1.3
    water_density: float = 1026.0
    air_drag: float = 1.2e-3
    water_drag: float = 5.5e-3
    water_turning_angle_deg: float = 0.0
    ice_strength: float = 1.0e4
    strength_concentration_exponent: float = 20.0
    ellipse_ratio: float = 2.0
    delta_min: float = 2e-9
    replacement_pressure: str = "cice"
    tilt: str = "from-currents"
    gravity: float = 9.81
    earth_rotation: float = 7.2921e-5

    def __post_init__(self):
        positive = ("ice_density", "air_density", "water_density", "ellipse_ratio",
                    "delta_min", "gravity")
        for name in positive:
            value = getattr(self, name)
            if not value > 0.0:
                raise ValueError(f"IceParams.{name} must be > 0, got {value!r}")
        non_negative = ("air_drag", "water_drag", "ice_strength", "strength_concentration_exponent",
                        "earth_rotation")
        for name in non_negative:
            value = getattr(self, name)
            if not value >= 0.0:
                raise ValueError(f"IceParams.{name} must be >= 0, got {value!r}")
        # the steady drift speed s solves b^2 s^4 + 2 a b sin(theta) s^3 + a^2 s^2 = |L|^2, whose
        # left side rises with s (one solution, which the implicit updates converge to) only
        # while sin(theta) > -sqrt(8)/3, i.e. theta > -70.5 degrees; 60 leaves a margin, and
        # observed Ekman turning angles are 0-45 degrees (the scene's bounds)
        if not -60.0 <= self.water_turning_angle_deg <= 60.0:
            raise ValueError(
                f"IceParams.water_turning_angle_deg must be within [-60, 60], got {self.water_turning_angle_deg!r}")
        if self.replacement_pressure not in REPLACEMENT_PRESSURES:
            raise ValueError(f"IceParams.replacement_pressure must be one of {REPLACEMENT_PRESSURES}, "
                             f"got {self.replacement_pressure!r}")
        if self.tilt not in TILTS:
            raise ValueError(f"IceParams.tilt must be one of {TILTS}, got {self.tilt!r}")
