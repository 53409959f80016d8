"""Mehlmann et al. (2021, JAMES 13, e2021MS002523) box: a moving cyclone over compact
ice in a closed 512 km box (PHYSICS.md section 5 case 7). The checks are the ones a
benchmark without an analytic answer allows: it runs 2 days without instability
(finite, bounded velocities, every mEVP step finished), mass is conserved, and the
deformation field is localised in linear kinematic features (its shear is strongly
intermittent). The figure is made by ``icedrift bench solver-mehlmann``."""
from __future__ import annotations

import math

import numpy as np

from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

from . import CaseResult, case
from .dynamics_common import lattice_state, uniform_forcing

BOX = 512.0e3           # m
CYCLONE_SPEED = 51.2e3 / 86400.0  # m/s, centre moves from the middle towards the NE corner
WIND_ANGLE = math.radians(72.0)


def mehlmann_params() -> IceParams:
    # f = 1.46e-4 at lat 90 with Omega = 7.3e-5; no sea-surface tilt in the benchmark
    return IceParams(ice_strength=27500.0, delta_min=2e-9, earth_rotation=7.3e-5, tilt="none")


def mehlmann_wind(x, y, t):
    """(u_a, v_a) m/s: s = 1e-5 exp(-r / 100 km), (u_a, v_a) = -30 s R(72 deg)(x', y')."""
    centre = 0.5 * BOX + CYCLONE_SPEED * t
    xr = x - centre
    yr = y - centre
    s = 1.0e-5 * np.exp(-np.hypot(xr, yr) / 1.0e5)
    c, sn = math.cos(WIND_ANGLE), math.sin(WIND_ANGLE)
    return -30.0 * s * (c * xr + sn * yr), -30.0 * s * (-sn * xr + c * yr)


def run_mehlmann(spacing: float = 8000.0, hours: float = 48.0, dt: float = 1800.0,
                 max_iterations: int = 300, jitter: float = 0.0, seed: int = 2021):
    """Run the box; returns (state, model, list of StepDiagnostics).

    jitter: each particle of the square lattice is displaced by a uniform random
    offset in [-jitter, jitter] x spacing in x and in y (fixed ``seed``), so that the
    lattice's diagonals are not preferred directions; 0 keeps the regular lattice.
    The thickness field is evaluated at the displaced positions, and the masses are
    then corrected (``MASS_PASSES`` passes of m_k <- m_k H(x_k) / hbar_k with the
    density summation) so that the disorder does not seed a +-10 % noise in hbar,
    hence in P, that the benchmark does not have (see ``relax_masses``).

    dt = 30 min with 300 mEVP iterations keeps the 8 km, 2-day run to about two
    CPU minutes on the 2-core machine (mEVP is stable at any dt; Mehlmann et al. use
    shorter steps, so features here are smoother than theirs)."""
    if not 0.0 <= jitter < 0.5:
        raise ValueError(f"jitter must be in [0, 0.5) spacings (particles must stay in their cells), got {jitter!r}")
    n_side = int(round(BOX / spacing))
    state = lattice_state(n_side, n_side, spacing, thickness=0.3, lat=90.0)
    if jitter > 0.0:
        rng = np.random.default_rng(seed)
        state.x += rng.uniform(-jitter, jitter, state.n) * spacing
        state.y += rng.uniform(-jitter, jitter, state.n) * spacing
    thickness = 0.3 + 0.005 * (np.sin(0.06e-3 * state.x) + np.sin(0.03e-3 * state.y))
    state.mass[:] = mehlmann_params().ice_density * thickness * spacing * spacing
    state.floe_thickness[:] = thickness
    model = DynamicsModel(mehlmann_params(), make_rheology("viscous-plastic", max_iterations=max_iterations),
                          walls=(0.0, 0.0, BOX, BOX))
    if jitter > 0.0:
        relax_masses(model, state, thickness)
    model.initialise(state)
    u_water = 0.01 * (2.0 * state.y / BOX - 1.0)
    v_water = 0.01 * (1.0 - 2.0 * state.x / BOX)
    history = []
    for n in range(int(round(hours * 3600.0 / dt))):
        ua, va = mehlmann_wind(state.x, state.y, (n + 0.5) * dt)
        history.append(model.step(state, uniform_forcing(state.n, ua, va, u_water, v_water), dt))
    return state, model, history


MASS_PASSES = 8  # hbar noise: 7.5 % rms before, 1.3 % after 5 passes, ~0.8 % after 8 (8 km, jitter 1/4)


def relax_masses(model: DynamicsModel, state, thickness: np.ndarray) -> float:
    """Scale particle masses so that the summed density gives the target mean thickness
    (A = 1: hbar = M / rho_i = H); returns the remaining max relative hbar error.
    The summation is a smoothing of the masses, so the fixed-point passes converge
    where the lattice is not too disordered (jitter < 1/2 spacing)."""
    for _ in range(MASS_PASSES):
        model.initialise(state)
        state.mass *= thickness / state.mean_thickness
    model.initialise(state)
    return float(np.max(np.abs(state.mean_thickness / thickness - 1.0)))


def intermittency(shear: np.ndarray) -> float:
    """Fraction of the total shear carried by the 10 % most deforming particles
    (0.1 for uniform deformation; linear kinematic features concentrate it)."""
    values = np.sort(shear[np.isfinite(shear)])[::-1]
    top = max(1, values.size // 10)
    return float(values[:top].sum() / values.sum())


def forcing_share(t: float, cell: float = 2000.0) -> float:
    """The same top-10 % share for the shear of the wind stress tau_a = rho_a C_a |U_a| U_a
    at time t (s), by centred differences on a ``cell`` grid over the box: the share of a
    deformation field that only follows the forcing's own scale (no localisation)."""
    centres = (np.arange(int(BOX / cell)) + 0.5) * cell
    x, y = np.meshgrid(centres, centres)
    ua, va = mehlmann_wind(x, y, t)
    speed = np.hypot(ua, va)
    tu_y, tu_x = np.gradient(speed * ua, cell)
    tv_y, tv_x = np.gradient(speed * va, cell)
    return intermittency(np.hypot(tu_x - tv_y, tu_y + tv_x).ravel())


@case("dynamics-mehlmann-box")
def mehlmann_case(quick: bool) -> list[CaseResult]:
    """Stability, mass, and localisation judged against the forcing (criterion fixed
    before the runs): a deformation field that only follows the forcing, as a smooth
    viscous response does, is no more intermittent than the shear of the wind stress
    that drives it, so the share of the total shear carried by the 10 % most deforming
    particles must exceed that share for the wind stress at the same time. This is a
    necessary condition for linear kinematic features, not a proof of them (a smooth
    16 km run passes it too); the figures of ``icedrift bench verify-mehlmann-lattices``
    show the features, on the regular and on the jittered lattice."""
    # quick: the same 8 km box for 12 h (3 CPU s), where the share already exceeds the
    # wind stress's (0.178 against 0.164); 16 km is too coarse for features (0.161)
    spacing, hours = (8000.0, 12.0) if quick else (8000.0, 48.0)
    out = []
    for jitter in ((0.0,) if quick else (0.0, 0.25)):
        state, model, history = run_mehlmann(spacing, hours, jitter=jitter)
        label = "regular lattice" if jitter == 0.0 else f"jitter {jitter:g} spacing"
        speed = float(np.nanmax(np.hypot(state.u, state.v)))
        mass_change = abs(history[-1].total_mass / history[0].total_mass - 1.0)
        _, shear = model.strain_rates(state)
        share = intermittency(shear)
        reference = forcing_share(hours * 3600.0)
        finite = all(math.isfinite(d.kinetic_energy) for d in history)
        out += [
            # free drift under the strongest wind (about 11 m/s) is about 0.2 m/s: 1 m/s means a blow-up
            CaseResult("dynamics-mehlmann-box", f"max ice speed m/s after {hours:g} h, {label} (finite, < 1)",
                       speed, 1.0, bool(finite and speed < 1.0), f"{state.n} particles at {spacing / 1e3:g} km"),
            CaseResult.check("dynamics-mehlmann-box", f"relative mass change, {label}", mass_change,
                             1e-13, ""),  # rounding: the solver never changes masses
            CaseResult("dynamics-mehlmann-box",
                       f"shear share of the top 10 % particles, {label} (> wind-stress shear share)",
                       share, reference, bool(share > reference),
                       f"uniform deformation 0.10; wind stress {reference:.3f}"),
        ]
    return out
