"""Free drift: no internal stress (shared PHYSICS.md section 5, case 1)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..momentum import free_drift_update
from ..workspace import Workspace


@dataclass(frozen=True)
class FreeDrift:
    """Ice moves under Coriolis, wind, water drag and tilt alone (div sigma = 0).

    Each step solves the semi-implicit update of ``solver.momentum`` with the water-drag
    speed |U_w - V'| taken at the new velocity (Newton on its scalar equation,
    ``solver.momentum.free_drift_velocity``), so the step is exact for any drag number
    dt rho_w C_w |U_w - V| / (rho_i h), thin ice at long steps included.
    """

    name = "free-drift"
    needs_stress = False

    def solve(self, work: Workspace, dt: float, params=None, history=None) -> tuple[int, float, list[str]]:
        """Advance the real particles' velocity in place; returns (iterations, residual, warnings)."""
        n = work.n_real
        residual = free_drift_update(work.u, work.v, work.bx, work.by, work.u_water, work.v_water,
                                     work.water_coefficient, work.floe_thickness, work.coriolis,
                                     work.cos_turn, work.sin_turn, dt, n)
        work.s11[:n] = 0.0
        work.s22[:n] = 0.0
        work.s12[:n] = 0.0
        rms = math.sqrt(residual / n) if n else 0.0
        return 1, rms, []
