"""A free patch of viscous-plastic ice: what its traction-free edge does (shared PHYSICS.md
sections 2-3; the seed case's "free drift diverges more than VP", docs/seed-case.md).

A square patch, 12 km wide (the seed's 7 x 7 particles at about 1.7 km), h = 0.35 m,
A = 0.95, P0 = 1e4 N/m2, no coast, three forcings:

1. **Uniform wind and uniform tidal current.** Rigid translation, V(x) = V(t), sigma = 0,
   solves the viscous-plastic momentum balance exactly (zero strain rate gives zero
   stress with the replacement pressure P_r = P Delta / max(Delta, Delta_min)), so the
   patch must not deform. Its shape is checked with the mEVP iteration converged
   (tolerance 1e-10 m/s). At the default tolerance, 1e-6 m/s, the per-particle
   relaxation alpha_k (larger at the strong interior than at the weak edge) leaves
   velocity differences of up to alpha times the tolerance (mEVP stops on the increment
   between iterations; alpha is several hundred in the interior here). Over 2 km a few
   1e-6 m/s is a strain rate comparable to Delta_min, so P_r = P Delta / Delta_min is a
   sizeable fraction of P and the patch spreads by 1.0 % (7 x 7) to 1.7 % (14 x 14) a
   day (docs/seed-case.md). That is an iteration error that vanishes
   with the tolerance, reported here beside the converged invariant, and that the
   viscous-plastic option ``uniform_alpha`` (one alpha for all particles) removes at
   the default tolerance.
2. **A steady simple-shear current** u_w = gamma (y - y_c), gamma = 0.05 m/s over 12 km.
   Free drift shears the patch without changing its area (simple shear preserves area;
   the spin-up from rest leaves about 1.4 % in 24 h). Viscous-plastic ice dilates: a
   traction-free edge needs sigma_nn = 0, and on the yield ellipse (centred at -P/2)
   the states with sigma_nn = 0 lie on the divergent side: with one principal stress 0
   the ellipse gives the other as -2P/(1 + e^2), a mean stress -P/(1 + e^2) = -0.2 P
   above the centre, where the normal flow rule opens the ice as it shears (for e = 2,
   divergence = 3/8 of the maximum shear rate; Hibler 1979). The dilation is a property of the
   continuum, so it must not depend on the particle spacing: it is compared at 7 x 7
   and 14 x 14 particles over the same ice.
3. **An oscillating tidal shear**: the M2 current along 30 degrees (the Liaodong Bay
   axis) with an amplitude rising by 0.048 m/s across the patch (the seed sample).
   Free drift is reversible: after two tidal cycles the patch is back to its area.
   Viscous-plastic ice resists convergence but not divergence, so each half cycle's
   shear opens it and nothing closes it again: the area ratchets up.

Area is the square root of the determinant of the particles' position covariance,
which an area-preserving affine map leaves unchanged.
"""
from __future__ import annotations

import math

import numpy as np

from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

from . import CaseResult, case
from .dynamics_common import lattice_state, uniform_forcing

WIDTH = 12.0e3          # m, the seed patch (0.14 degrees of longitude at 40.6 N)
THICKNESS = 0.35        # m, the seed's mean
CONCENTRATION = 0.95    # rafted ice, as in the seed sample
LATITUDE = 40.62
M2_PERIOD = 44714.16    # s
AXIS = math.radians(30.0)   # the tidal axis, degrees east of north
DT = 60.0               # s, the seed's dynamics step


def patch(n: int):
    """n x n particles over the WIDTH x WIDTH patch centred on the origin."""
    spacing = WIDTH / n
    return lattice_state(n, n, spacing, THICKNESS, CONCENTRATION, LATITUDE, x0=-WIDTH / 2, y0=-WIDTH / 2)


def patch_area(state) -> float:
    """sqrt(det cov(x, y)) in m2: invariant under area-preserving affine maps."""
    return float(math.sqrt(np.linalg.det(np.cov(np.vstack([state.x, state.y])))))


def forcing_at(kind: str, state, t: float):
    """The forcing of case ``kind`` ("uniform", "shear", "tidal-shear") at time t (s)."""
    n = state.n
    omega = 2 * math.pi / M2_PERIOD
    if kind == "uniform":
        amp = np.full(n, 0.6)
    elif kind == "tidal-shear":
        amp = 0.6 + 0.048 / WIDTH * state.x
    elif kind == "shear":
        return uniform_forcing(n, u_water=0.05 / WIDTH * state.y)
    else:
        raise ValueError(f"unknown free-edge forcing {kind!r}")
    s, c = math.sin(omega * t), math.cos(omega * t)
    wind = -6.0 if kind == "uniform" else 0.0   # a 6 m/s northerly in the rigid case
    return uniform_forcing(n, v_air=wind, u_water=amp * s * math.sin(AXIS), v_water=amp * s * math.cos(AXIS),
                           dudt_water=amp * omega * c * math.sin(AXIS), dvdt_water=amp * omega * c * math.cos(AXIS))


def run_patch(n: int, rheology: str, kind: str, hours: float, tolerance: float = 1e-6, series: list | None = None,
              uniform_alpha: bool = False):
    """Run the patch; returns (final area / initial area, final state). ``series``, when
    given, receives (hours, area / initial area) every 10 steps; ``uniform_alpha`` is the
    viscous-plastic option of that name."""
    state = patch(n)
    options = ({"tolerance": tolerance, "max_iterations": 5000, "uniform_alpha": uniform_alpha}
               if rheology == "viscous-plastic" else {})
    model = DynamicsModel(IceParams(), make_rheology(rheology, **options))
    model.initialise(state)
    start = patch_area(state)
    for i in range(int(round(hours * 3600 / DT))):
        if series is not None and i % 10 == 0:
            series.append((i * DT / 3600, patch_area(state) / start))
        model.step(state, forcing_at(kind, state, (i + 0.5) * DT), DT)
    return patch_area(state) / start, state


@case("dynamics-free-edge")
def free_edge_case(quick: bool) -> list[CaseResult]:
    """A free viscous-plastic patch: rigid under uniform forcing, dilatant under shear,
    independent of the particle spacing, ratcheted by an oscillating tidal shear."""
    out = []
    hours = 2.0 if quick else 6.0
    rigid, state = run_patch(7, "viscous-plastic", "uniform", hours, tolerance=1e-10)
    loose, _ = run_patch(7, "viscous-plastic", "uniform", hours)
    spread = float(np.hypot(state.u - state.u.mean(), state.v - state.v.mean()).max())
    # mEVP stops on the increment between iterations, and its error is about alpha (here
    # ~3000 iterations of contraction 1 - 1/alpha) times that: ~3e-7 m/s of velocity
    # difference at 1e-10 m/s (measured 4.2e-7), which changes the area by ~4e-7 an hour
    # (measured 3.7e-7/h over 2 h and 3.8e-7/h over 6 h); allowed: 1e-6 an hour
    out.append(CaseResult.check("dynamics-free-edge", "uniform forcing, converged mEVP: |area ratio - 1|",
                                rigid - 1.0, 1e-6 * hours,
                                f"{hours:g} h, 49 particles; at the default tolerance 1e-6 m/s: {loose - 1:.2e}"))
    out.append(CaseResult.check("dynamics-free-edge", "uniform forcing, converged mEVP: max |V - mean V| (m/s)",
                                spread, 1e-6, "a rigid patch moves as one (the increment tolerance is 1e-10 m/s)"))
    same, state = run_patch(7, "viscous-plastic", "uniform", hours, uniform_alpha=True)
    spread = float(np.hypot(state.u - state.u.mean(), state.v - state.v.mean()).max())
    # one alpha for all: every particle computes the same numbers, so the patch stays rigid
    # at the default tolerance; only the rounding of x + dt u at different x remains
    # (1e-16 of 6 km per step), far below 1e-12 of the area
    out.append(CaseResult.check("dynamics-free-edge",
                                "uniform forcing, uniform alpha, tolerance 1e-6: |area ratio - 1|",
                                same - 1.0, 1e-12, f"velocity spread {spread:.1e} m/s"))
    shear_hours = 24.0
    fd, _ = run_patch(7, "free-drift", "shear", shear_hours)
    vp7, _ = run_patch(7, "viscous-plastic", "shear", shear_hours)
    vp14, _ = run_patch(14, "viscous-plastic", "shear", shear_hours)
    # free drift's area changes only while it spins up from rest to V = U_w (the inertial
    # transient is not affine in time): measured 1.4 % in 24 h, a fifth of the
    # viscous-plastic dilation (7.4 %)
    out.append(CaseResult.check("dynamics-free-edge", "steady shear: free-drift / VP area growth",
                                (fd - 1) / (vp7 - 1), 0.35,
                                f"{shear_hours:g} h: free drift {fd - 1:+.4f}, VP {vp7 - 1:+.4f} (7 x 7)"))
    # a continuum property: 7 x 7 and 14 x 14 over the same ice measured 7.4 % and 6.4 %
    # in 24 h; 25 % allows that difference (the edge layer is one smoothing length wide)
    out.append(CaseResult.check("dynamics-free-edge", "steady shear: VP dilation 14x14 / 7x7 - 1",
                                (vp14 - 1) / (vp7 - 1) - 1, 0.25,
                                f"7 x 7 {vp7 - 1:+.4f}, 14 x 14 {vp14 - 1:+.4f}"))
    cycles = 1 if quick else 2
    tide_hours = cycles * M2_PERIOD / 3600
    fd_t, _ = run_patch(7, "free-drift", "tidal-shear", tide_hours)
    vp_t, _ = run_patch(7, "viscous-plastic", "tidal-shear", tide_hours)
    # free drift returns to its area after whole cycles (measured 0.1 % after 24 h);
    # viscous-plastic ice ratchets up by several per cent
    out.append(CaseResult.check("dynamics-free-edge", "tidal shear: free-drift / VP area growth after whole cycles",
                                (fd_t - 1) / (vp_t - 1), 0.1,
                                f"{cycles} M2 cycle(s): free drift {fd_t - 1:+.4f}, VP {vp_t - 1:+.4f}"))
    return out
