"""The cells of the stability matrix (forecast.bench.stability): what a cell is, what it
records, and how it is built, as the forecast builds a scene (forecast.simulation.build_model
with the defaults of forecast.scene) or, for the plain explicit VP, at solver level.

Forcing: a uniform wind along +x (east) and an M2 tidal current u_w = U cos(omega t) along
x with its time derivative, served through the scene's local projection centred at 0 E,
40 N by :class:`PatchEnvironment`. The patch: a square lattice at the seed's 2 km
spacing (forecast.verify.dynamics_common.lattice_state), optionally jittered, optionally
with a straight coast 2 spacings east of it on a 500 m land raster.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime, timezone
from types import SimpleNamespace

import numpy as np

from forecast.projection import LocalProjection
from forecast.scene import Numerics, Scene
from forecast.simulation import WIND, build_model
from forecast.verify.dynamics_common import lattice_state
from solver.boundaries_raster import LandRaster
from solver.forcing import DynamicsForcing
from solver.model import DynamicsModel
from solver.params import IceParams
from solver.rheology import make_rheology

SPACING_M = 2000.0          # m, the seed's 0.02 degree particle spacing
M2_PERIOD_S = 44714.16      # s, 12.4206 h
LATITUDE = 40.0             # degrees north, Liaodong Bay
FREE_DRIFT_RATIO = math.sqrt(1.3 * 1.2e-3 / (1026.0 * 5.5e-3))  # 0.0166, PHYSICS.md section 5 case 1
START = datetime(2026, 1, 15, tzinfo=timezone.utc)  # any date: the forcing is analytic
#: the forecast's default [numerics] (forecast.scene): what the matrix tests
DEFAULTS = Numerics()


@dataclass(frozen=True)
class Cell:
    """One configuration of the stability matrix."""

    dt: float = 60.0                 # s, dynamics step
    wind: float = 10.0               # m/s, along +x (towards the coast when coast=True)
    thickness: float = 0.3           # m, floe thickness h
    concentration: float = 0.9       # 1, A
    tide: float = 0.0                # m/s, M2 current amplitude along x
    disorder: float = 0.0            # 1, position jitter as a fraction of the spacing
    coast: bool = False              # land east of the patch, 2 spacings away
    hours: float = 6.0               # h, run length
    side: int = 8                    # particles per side of the square patch
    method: str = DEFAULTS.rheology_method  # "mevp", "evp", "explicit", or "free-drift"
    check_stability: bool = True     # False lets the plain explicit VP run past its limit (solver level)
    gradient_correction: bool = DEFAULTS.gradient_correction

    def label(self) -> str:
        parts = [f"dt={self.dt:g}", f"wind={self.wind:g}", f"h={self.thickness:g}", f"A={self.concentration:g}"]
        if self.tide:
            parts.append(f"tide={self.tide:g}")
        if self.disorder:
            parts.append(f"disorder={self.disorder:g}")
        if self.coast:
            parts.append("coast")
        parts.append(f"{self.hours:g}h")
        if self.method != DEFAULTS.rheology_method:
            parts.append(self.method)
        if self.gradient_correction != DEFAULTS.gradient_correction:
            parts.append(f"correction={'on' if self.gradient_correction else 'off'}")
        return " ".join(parts)


@dataclass
class CellResult:
    """What one cell did (see the module docstring)."""

    label: str
    outcome: str                     # "ok", "refused" (the solver said why), or "blew-up"
    finite: bool = True
    max_speed: float = 0.0           # m/s
    speed_bound: float = 0.0         # m/s, the physical bound of the module docstring
    final_speed: float = 0.0         # m/s, mean ice speed at the end
    free_drift_speed: float = 0.0    # m/s, steady free drift (steady_free_drift) where the cell reaches it, else 0
    ke_growth: float = 0.0           # 1, max KE / (0.5 m_total U_bound^2)
    mass_drift: float = 0.0          # 1, |M_end / M_0 - 1|
    final_residual: float = 0.0      # m/s, rms velocity increment of the last pseudo-iteration
    max_residual: float = 0.0        # m/s, the largest end-of-solve mEVP residual of the kept (sub)steps
    max_iterations: int = 0
    max_substeps: int = 1            # the solver's CFL substeps of one step
    steps: int = 0
    free_drift_steps: int = 0        # steps run as free drift by the stress bound (forecast/skips.py)
    redone_steps: int = 0            # steps redone after an unconverged mEVP solve (forecast/skips.py)
    largest_split: int = 1           # most substeps of a redone step
    unresolved_splits: int = 0       # redone steps still above the limit at the finest split
    wall_s: float = 0.0
    message: str = ""
    warnings: list[str] = field(default_factory=list)

    @property
    def bounded(self) -> bool:
        """Finite, within the physical speed bound and without kinetic-energy blow-up."""
        # 1e-9 m/s: below it the speed is rounding
        return self.finite and self.max_speed <= self.speed_bound + 1e-9 and self.ke_growth <= 1.0


def speed_bound(cell: Cell) -> float:
    return cell.tide + 1.5 * FREE_DRIFT_RATIO * cell.wind + 0.1


def steady_free_drift(cell: Cell) -> tuple[float, float]:
    """The steady free-drift speed (m/s) of ice of the cell's floe thickness h in its
    wind over still water, and its spin-up time (s), from the default [physics].

    With no internal stress and no turning angle, 0 = tau_a - rho_w C_w |V| V - rho_i h f k x V,
    tau_a = rho_a C_a |U_a| U_a. Taking the magnitude, |tau_a|^2 = s^2 ((rho_w C_w s)^2 +
    (rho_i h f)^2) for s = |V|, a quadratic in q = s^2:
        q = (-(rho_i h f)^2 + sqrt((rho_i h f)^4 + 4 (rho_w C_w)^2 |tau_a|^2)) / (2 (rho_w C_w)^2).
    The spin-up time is rho_i h / (rho_w C_w s) (V(t) = s tanh(t / that) without Coriolis)."""
    phys = cell_scene(cell).physics
    tau = phys.air_density * phys.air_drag * cell.wind ** 2
    if tau <= 0.0:
        return 0.0, 0.0
    drag = phys.water_density * phys.water_drag
    rotation = phys.ice_density * cell.thickness * 2.0 * IceParams().earth_rotation * math.sin(math.radians(LATITUDE))
    q = (-rotation ** 2 + math.sqrt(rotation ** 4 + 4.0 * drag ** 2 * tau ** 2)) / (2.0 * drag ** 2)
    speed = math.sqrt(q)
    return speed, phys.ice_density * cell.thickness / (drag * speed)


def _patch(cell: Cell):
    """The particle state of ``cell`` and its coast (a LandRaster, or None)."""
    rng = np.random.default_rng(2026)
    state = lattice_state(cell.side, cell.side, SPACING_M, cell.thickness, cell.concentration, lat=LATITUDE)
    if cell.disorder:
        jitter = cell.disorder * SPACING_M
        state.x += rng.uniform(-jitter, jitter, state.n)
        state.y += rng.uniform(-jitter, jitter, state.n)
    land = None
    if cell.coast:
        # land east of x_coast, on a 500 m raster; distance = |x - x_coast| (exact for a straight coast)
        x_coast = cell.side * SPACING_M + 2.0 * SPACING_M
        cell_m = 500.0
        x0, y0 = -20.0 * SPACING_M, -20.0 * SPACING_M
        nx = int((x_coast + 10 * SPACING_M - x0) / cell_m)
        ny = int((cell.side * SPACING_M + 40 * SPACING_M) / cell_m)
        centres = x0 + (np.arange(nx) + 0.5) * cell_m
        mask = np.repeat((centres >= x_coast).astype(np.uint8)[None, :], ny, axis=0)
        distance = np.repeat(np.abs(centres - x_coast)[None, :], ny, axis=0)
        land = LandRaster(x0, y0, cell_m, cell_m, mask, distance)
    return state, land


def build_cell(cell: Cell):
    """The particle state and a solver-level dynamics model of ``cell`` (the solver
    class's defaults; used for the plain explicit VP, whose guard a scene cannot turn off)."""
    state, land = _patch(cell)
    if cell.method == "free-drift":
        rheology = make_rheology("free-drift")
    else:
        rheology = make_rheology("viscous-plastic", method=cell.method, check_stability=cell.check_stability)
    model = DynamicsModel(IceParams(), rheology, land=land)
    model.initialise(state)
    return state, model


class PatchEnvironment:
    """The cell's forcing served as forecast.environment.Environment serves it: a uniform
    eastward wind, and an M2 tidal current u_w = U cos(omega t) along east with its time
    derivative (t from the scene start, s)."""

    readers: dict = {}

    def __init__(self, wind: float, tide: float):
        self.wind = float(wind)
        self.tide = float(tide)

    def sample(self, names, when, lon, lat) -> dict:
        n = np.asarray(lon).size
        out = {}
        for name in names:
            if name not in WIND:
                raise KeyError(f"the stability patch serves only {WIND}, not {name!r}")
            out[name] = np.full(n, self.wind if name == WIND[0] else 0.0)
        return out

    def water_velocity(self, when, lon, lat):
        t = (np.datetime64(when, "ms") - np.datetime64(START.replace(tzinfo=None), "ms")) / np.timedelta64(1, "s")
        omega = 2.0 * math.pi / M2_PERIOD_S
        n = np.asarray(lon).size
        z = np.zeros(n)
        return (np.full(n, self.tide * math.cos(omega * t)), z.copy(),
                np.full(n, -self.tide * omega * math.sin(omega * t)), z.copy())


def cell_scene(cell: Cell) -> Scene:
    """A scene with the forecast defaults but for the cell's dt (and method and gradient
    correction when the cell sets them); thermodynamics off (a dynamics matrix)."""
    every = DEFAULTS.dt_thermodynamics / cell.dt
    numerics = {"dt_dynamics": cell.dt, "gradient_correction": cell.gradient_correction,
                # the thermodynamic step must be a whole multiple of dt (it is not run here)
                "dt_thermodynamics": DEFAULTS.dt_thermodynamics if every == round(every) and every >= 1 else cell.dt}
    physics = {"thermodynamics": False}
    if cell.method == "free-drift":
        physics["rheology"] = "free-drift"
    else:
        numerics["rheology_method"] = cell.method
    steps = max(1, int(round(cell.hours * 3600.0 / cell.dt)))
    return Scene.model_validate({
        "name": "stability-cell", "start": START, "duration_hours": steps * cell.dt / 3600.0,
        "domain": {"bbox": (-1.0, 39.0, 1.0, 41.0), "land": "none"}, "ice": {"file": "analytic-patch"},
        "forcing": {"atmosphere": "analytic-patch"}, "physics": physics, "numerics": numerics,
        "output": {"interval_hours": cell.dt / 3600.0, "checkpoint_interval_hours": 0.0}})


def build_forecast_cell(cell: Cell):
    """The particle state and the forecast model (forecast.simulation.build_model) of ``cell``."""
    state, land = _patch(cell)
    inputs = SimpleNamespace(land=land, open_boundary=None, projection=LocalProjection(0.0, LATITUDE),
                             environment=PatchEnvironment(cell.wind, cell.tide), thermo_variables=())
    return state, build_model(cell_scene(cell), inputs, state)


def tidal_forcing(n: int, wind: float, tide: float, t_mid: float) -> DynamicsForcing:
    omega = 2.0 * math.pi / M2_PERIOD_S
    u_w = tide * math.cos(omega * t_mid)
    dudt = -tide * omega * math.sin(omega * t_mid)
    z = np.zeros(n)
    return DynamicsForcing(np.full(n, wind), z.copy(), np.full(n, u_w), z.copy(), np.full(n, dudt), z.copy())
