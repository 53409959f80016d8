"""What seeding did, as recorded in run.json."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class SeedingReport:
    """What seeding did, for run.json."""

    source: str
    n_particles: int
    spacing_x_m: float                 # m, lattice spacing along x (mean for a degree lattice)
    spacing_y_m: float                 # m
    spacing_deg: float | None          # degrees, when the lattice is in lon/lat
    min_concentration: float           # 1
    subsamples_per_axis: int
    seeded_volume_m3: float            # sum of particle mass / rho_i
    quadrature_volume_m3: float        # integral of A h over water, box, A >= A_min (sub-samples)
    grid_volume_m3: float              # the same integral as a sum over the ice grid's cells
    volume_relative_difference: float  # (seeded - grid) / grid
    folded_volume_m3: float            # edge ice moved into a neighbouring particle
    lost_volume_m3: float              # edge ice with no particle within the fold radius
    ice_area_m2: float                 # sum of A * cell area over particles
    mean_floe_thickness_m: float
    default_thickness_m: float | None
    default_thickness_particles: int   # particles whose thickness came (partly) from the default
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return asdict(self)
