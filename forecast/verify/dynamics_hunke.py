"""Hunke (2001, J. Comput. Phys. 170, 18-38) box, the CICE test ``box2001`` (PHYSICS.md
section 5 case 8): 80 x 80 cells of 16 km in a closed box, floes 2 m thick with the
concentration rising linearly from 0 at the western wall to 1 at the eastern one, a
wind that varies in space and with a 4-day period, and a steady ocean gyre.

The forcing is CICE's ``box2001_data_atm`` and ``box2001_data_ocn``, with the cell index i
(j) read as the position x / L (y / L):

    u_a = 5 + (sin(2 pi t / 4 d) - 3) sin(2 pi x / L) sin(pi y / L)
    v_a = 5 + (sin(2 pi t / 4 d) - 3) sin(pi x / L) sin(2 pi y / L)
    u_w = 0.2 y / L - 0.1,   v_w = -0.2 x / L + 0.1

Its parameters are CICE's: P* = 27,500 N/m2, f = 1.46e-4 1/s, no sea-surface tilt. The
wind always has u_a and v_a between 1 and 9 m/s, so it drives the ice north-east, against
the compact eastern ice and the walls.

The box has no analytic answer as a whole. The checks are those it allows:
- **Free drift where the ice is weak.** In the open west, P = P* hbar exp(-C (1 - A)) is
  negligible (below 0.02 N/m at A <= 0.3), so each particle must move at the local steady
  free drift with the current, which has an exact solution
  (``dynamics_common.free_drift_steady``).
  It is compared when the wind's time factor is at an extremum (t = 1, 5 or 9 days), where
  the quasi-steady lag vanishes to first order.
- **The yield curve.** Every particle's stress lies on or inside the elliptical yield curve
  of the largest strength it has had: the mEVP iterate is a convex combination of
  viscous-plastic stresses and of the step's starting stress (``run_hunke``).
- **Internal stress holds the compact ice.** Against the eastern wall (A >= 0.95) the ice
  must move at less than half its free-drift speed: the criterion was fixed before the run.
  The estimate behind it: the wind stress, about 0.08 N/m2, integrated over the 300 km of
  strong ice (A > 0.75) is about 2.4e4 N/m, the order of the strength there (P = 1.9e4 N/m
  at A = 0.95), so the stress must carry a large part of the load, as in Hunke's figures.
- **Stability and mass**: finite, bounded speeds; masses unchanged.
"""
from __future__ import annotations

import math

import numpy as np

from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

from . import CaseResult, case
from .dynamics_common import free_drift_steady, lattice_state, uniform_forcing

CELLS = 80
SPACING = 16.0e3                 # m
BOX = CELLS * SPACING            # 1,280 km
THICKNESS = 2.0                  # m, floe thickness h
PERIOD = 4.0 * 86400.0           # s, the wind's period
DT = 3600.0                      # s, CICE's box2001 step (npt = 240 steps of 1 h)


def hunke_params() -> IceParams:
    # f = 2 Omega sin(90 deg) = 1.46e-4 with Omega = 7.3e-5 (CICE coriolis = 'constant')
    return IceParams(ice_strength=27500.0, delta_min=2e-9, earth_rotation=7.3e-5, tilt="none")


def hunke_wind(x, y, t):
    """(u_a, v_a) m/s at positions x, y (m) and time t (s)."""
    factor = math.sin(2.0 * math.pi * t / PERIOD) - 3.0
    return (5.0 + factor * np.sin(2.0 * np.pi * x / BOX) * np.sin(np.pi * y / BOX),
            5.0 + factor * np.sin(np.pi * x / BOX) * np.sin(2.0 * np.pi * y / BOX))


def hunke_current(x, y):
    """(u_w, v_w) m/s: the steady gyre."""
    return 0.2 * y / BOX - 0.1, -0.2 * x / BOX + 0.1


def initial_concentration(x, y):
    return x / BOX


def strength(params: IceParams, mean_thickness, concentration) -> np.ndarray:
    """P = P* hbar exp(-C (1 - A)), N/m (as the solver computes it)."""
    return (params.ice_strength * np.asarray(mean_thickness)
            * np.exp(-params.strength_concentration_exponent * (1.0 - np.asarray(concentration))))


def yield_excess(s11, s22, s12, strength_n_m, ellipse_ratio: float) -> np.ndarray:
    """F - 1 per particle, F = ((sigma_I + P/2) / (P/2))^2 + (sigma_II / (P / (2 e)))^2 with
    sigma_I = (s11 + s22) / 2 and sigma_II = sqrt(((s11 - s22) / 2)^2 + s12^2): at most 0 on
    or inside the yield ellipse of strength P; NaN where P = 0."""
    half = 0.5 * np.asarray(strength_n_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        sigma_i = 0.5 * (s11 + s22)
        sigma_ii = np.hypot(0.5 * (s11 - s22), s12)
        f = ((sigma_i + half) / half) ** 2 + (sigma_ii * ellipse_ratio / half) ** 2
    return np.where(half > 0.0, f - 1.0, np.nan)


def run_hunke(days: float, max_iterations: int = 300):
    """The box for ``days`` days at 1-h steps; returns (state, model, diagnostics, the
    largest strength P each particle had at the start of any step).

    The running maximum is what bounds the stress: each solve starts from the last step's
    stress and relaxes it towards stresses on or inside the current yield ellipse, so the
    iterate stays in the convex hull of the ellipses of every strength it has seen. The
    ellipses are copies of one another scaled about the origin, which lies on all of them,
    so that hull is the ellipse of the largest strength."""
    state = lattice_state(CELLS, CELLS, SPACING, THICKNESS, initial_concentration, lat=90.0)
    params = hunke_params()
    model = DynamicsModel(params, make_rheology("viscous-plastic", max_iterations=max_iterations),
                          walls=(0.0, 0.0, BOX, BOX))
    model.initialise(state)
    history = []
    largest = np.zeros(state.n)
    for n in range(int(round(days * 86400.0 / DT))):
        ua, va = hunke_wind(state.x, state.y, (n + 0.5) * DT)
        uw, vw = hunke_current(state.x, state.y)
        # the strength this step's solve uses: that of the density at the step's start
        largest = np.maximum(largest, strength(params, state.mean_thickness, state.concentration))
        history.append(model.step(state, uniform_forcing(state.n, ua, va, uw, vw), DT))
    return state, model, history, largest


@case("dynamics-hunke-box")
def hunke_case(quick: bool) -> list[CaseResult]:
    """Free drift in the open west, the yield curve, the compact east held by its stress,
    stability and mass (module docstring)."""
    # quick: one day, the first extremum of the wind's time factor (sin = 1); full: nine
    # days, the third, after 216 of CICE's 240 steps
    days = 1.0 if quick else 9.0
    params = hunke_params()
    state, model, history, largest = run_hunke(days)
    t = days * 86400.0
    f = 2.0 * params.earth_rotation
    ua, va = hunke_wind(state.x, state.y, t)
    uw, vw = hunke_current(state.x, state.y)
    ue, ve = free_drift_steady(ua, va, state.floe_thickness, f, params.air_density, params.air_drag,
                               params.water_density, params.water_drag, params.ice_density, uw, vw)
    expected = np.hypot(ue, ve)
    speed = np.hypot(state.u, state.v)
    margin = 3.0 * SPACING    # the walls' ghosts and the velocity limit act within about 2 cells
    inner = ((state.x > margin) & (state.x < BOX - margin) & (state.y > margin) & (state.y < BOX - margin))
    open_west = inner & (state.concentration <= 0.3)
    compact = (state.concentration >= 0.95) & (state.y > margin) & (state.y < BOX - margin)
    error = np.hypot(state.u - ue, state.v - ve)[open_west] / expected[open_west]
    held = float(np.mean(speed[compact]) / np.mean(expected[compact])) if compact.any() else math.nan
    excess = yield_excess(state.s11, state.s22, state.s12, largest, params.ellipse_ratio)
    finite = all(math.isfinite(d.kinetic_energy) for d in history) and bool(np.all(np.isfinite(speed)))
    fastest = float(np.max(speed)) if finite else math.nan
    mass_change = abs(history[-1].total_mass / history[0].total_mass - 1.0)
    label = f"after {days:g} d"
    return [
        # 1 %: the quasi-steady lag at the extremum is second order, (tau 2 pi / 4 d)^2 with
        # the drag time tau of about an hour, 3e-3; the forcing of the last step is taken half
        # a step earlier, 5e-4; P at A <= 0.3 adds stress forces under 1e-4 of the drag
        CaseResult.check("dynamics-hunke-box", f"max relative error against steady free drift, A <= 0.3, {label}",
                         float(np.max(error)), 1e-2, f"{int(open_west.sum())} particles away from the walls"),
        # the mEVP iterate stays inside the ellipse of the largest strength it has seen
        # (run_hunke); 1e-9 allows for rounding
        CaseResult.check("dynamics-hunke-box", f"largest yield-curve excess F - 1 (largest P of the run), {label}",
                         max(0.0, float(np.nanmax(excess))), 1e-9, f"{state.n} particles"),
        CaseResult("dynamics-hunke-box", f"compact ice (A >= 0.95): mean speed / free-drift speed, {label} (< 0.5)",
                   held, 0.5, bool(held < 0.5), f"{int(compact.sum())} particles"),
        # free drift under the strongest wind (9 m/s) with the 0.1 m/s gyre is about 0.25 m/s
        CaseResult("dynamics-hunke-box", f"max ice speed m/s, {label} (finite, < 1)", fastest, 1.0,
                   bool(finite and fastest < 1.0), f"{len(history)} steps of {DT:g} s"),
        CaseResult.check("dynamics-hunke-box", f"relative mass change, {label}", mass_change, 1e-13,
                         ""),  # rounding: the solver never changes masses
    ]
