"""Member perturbations: what differs between ensemble members, and how it is drawn.

Each member m draws its standard-normal numbers z from its own stream,
``numpy.random.default_rng(SeedSequence(seed, spawn_key=(m,)))``, in a fixed order, each
clipped to +-truncation (default 3). A member's draws therefore depend only on (seed, m):
adding members leaves the others unchanged, and the same seed gives the same ensemble.
With ``control = true`` member 0 is unperturbed. The perturbations are constant in space
and time over a member's run (one draw per member and quantity):

- wind (speed and direction), on every reader serving eastward/northward wind:
  ``U' = s R(theta) U``, ``s = exp(sigma_s z_1 - sigma_s^2 / 2)`` (lognormal, mean 1),
  ``theta = sigma_theta z_2`` (counter-clockwise positive). The column thermodynamics
  sees the same perturbed wind speed.
- currents (amplitude and phase): ``U_w' = a U_w``, ``a = exp(sigma_a z_3 - sigma_a^2/2)``,
  on ocean and tidal currents and their time rates; on tides, every constituent's
  Greenwich phase lag g becomes ``g + phi``, ``phi = sigma_phi z_4`` (the constant
  A exp(-i g) is multiplied by exp(-i phi)), i.e. the tide runs phi / omega late.
  An ocean product carries no phase: only its amplitude is perturbed.
- initial thickness: ``h' = f h``, ``f = exp(sigma_h z_5 - sigma_h^2/2)``; also applied to
  ``ice.default_thickness_m``.
- initial concentration: an offset ``delta = sigma_A z_6``. By default it keeps every
  cell on its side of the seeding threshold ``m = ice.min_concentration``:
  ``A' = clip(A + delta, m, 1)`` where ``A >= m``, ``A' = A`` below it (a member seeds
  the control's ice, no more and no less; the edge moves with the translation below).
  With ``concentration_crosses_threshold``: ``A' = clip(A + delta, 0, 1)`` on every cell
  with A > 0 (thin ice may be seeded, which can multiply a member's particle count).
- ice-edge position: the initial ice fields are translated by
  ``(dx, dy) = sigma_e (z_7, z_8)`` metres in the scene's local projection:
  ``A'(x) = A(x - d)``, by bilinear interpolation in grid-index space (the grid's metric
  from the projected cell centres, so curvilinear grids work too); land cells keep their
  mask. Thickness and ice velocity move with it (normalised interpolation over the
  cells that have a value).
- drag coefficients: ``C_a' = exp(sigma_Ca z_9 - sigma_Ca^2/2) C_a``, likewise C_w (z_10).

References: lognormal multiplicative forcing perturbations as in the TOPAZ/neXtSIM
ensembles (Sakov et al. 2012, Ocean Sci. 8, 633; Rabatel et al. 2018, The Cryosphere 12, 935).
"""
from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, replace

import numpy as np
from pydantic import ValidationError
from scipy.ndimage import map_coordinates

from forecast.environment import Environment
from forecast.errors import SceneError
from forecast.readers.base import Reader
from forecast.tides import HarmonicCurrents

WIND = ("eastward_wind", "northward_wind")
WATER = ("eastward_sea_water_velocity", "northward_sea_water_velocity")


@dataclass(frozen=True)
class MemberPerturbation:
    """One member's perturbation (factors 1, angles degrees, shifts m)."""

    member: int
    wind_speed_factor: float = 1.0
    wind_rotation_deg: float = 0.0
    current_amplitude_factor: float = 1.0
    current_phase_deg: float = 0.0
    thickness_factor: float = 1.0
    concentration_offset: float = 0.0
    edge_shift_x_m: float = 0.0
    edge_shift_y_m: float = 0.0
    air_drag_factor: float = 1.0
    water_drag_factor: float = 1.0
    concentration_crosses_threshold: bool = False

    def as_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        """What this member changes, in words, for messages (a refused member's draws are
        in no product: the run writes none)."""
        parts = []
        if self.wind_speed_factor != 1.0 or self.wind_rotation_deg != 0.0:
            parts.append(f"wind x {self.wind_speed_factor:.3f} rotated {self.wind_rotation_deg:+.1f} deg")
        if self.current_amplitude_factor != 1.0 or self.current_phase_deg != 0.0:
            parts.append(f"currents x {self.current_amplitude_factor:.3f}, tidal phase lag "
                         f"{self.current_phase_deg:+.1f} deg")
        if self.thickness_factor != 1.0:
            parts.append(f"initial thickness x {self.thickness_factor:.3f}")
        if self.concentration_offset != 0.0:
            parts.append(f"initial concentration {self.concentration_offset:+.3f}")
        if self.edge_shift_x_m != 0.0 or self.edge_shift_y_m != 0.0:
            parts.append(f"initial ice moved by ({self.edge_shift_x_m:+.0f}, {self.edge_shift_y_m:+.0f}) m")
        if self.air_drag_factor != 1.0:
            parts.append(f"air drag x {self.air_drag_factor:.3f}")
        if self.water_drag_factor != 1.0:
            parts.append(f"water drag x {self.water_drag_factor:.3f}")
        return ", ".join(parts) or "none (the control)"

    @property
    def is_control(self) -> bool:
        return self == MemberPerturbation(self.member,
                                          concentration_crosses_threshold=self.concentration_crosses_threshold)


def _lognormal(sigma: float, z: float) -> float:
    """exp(sigma z - sigma^2 / 2): a factor with mean 1 for z ~ N(0, 1)."""
    return float(np.exp(sigma * z - 0.5 * sigma * sigma))


def member_stream(seed: int, member: int) -> np.random.Generator:
    """The random stream of one member (independent of the member count)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(member,)))


def draw_member(settings, member: int) -> MemberPerturbation:
    """The perturbation of ``member`` under ``settings`` (forecast.ensemble.settings.EnsembleSettings)."""
    sig = settings.perturbations
    if settings.control and member == 0:
        return MemberPerturbation(0, concentration_crosses_threshold=sig.concentration_crosses_threshold)
    z = np.clip(member_stream(settings.seed, member).standard_normal(10), -settings.truncation, settings.truncation)
    return MemberPerturbation(
        member=member,
        wind_speed_factor=_lognormal(sig.wind_speed, z[0]),
        wind_rotation_deg=float(sig.wind_direction_deg * z[1]),
        current_amplitude_factor=_lognormal(sig.current_amplitude, z[2]),
        current_phase_deg=float(sig.current_phase_deg * z[3]),
        thickness_factor=_lognormal(sig.thickness, z[4]),
        concentration_offset=float(sig.concentration * z[5]),
        edge_shift_x_m=float(sig.ice_edge_shift_m * z[6]),
        edge_shift_y_m=float(sig.ice_edge_shift_m * z[7]),
        air_drag_factor=_lognormal(sig.air_drag, z[8]),
        water_drag_factor=_lognormal(sig.water_drag, z[9]),
        concentration_crosses_threshold=sig.concentration_crosses_threshold,
    )


def draw_members(settings) -> list[MemberPerturbation]:
    return [draw_member(settings, m) for m in range(settings.members)]


# ---------------------------------------------------------------- scene
def perturb_scene(scene, perturbation: MemberPerturbation):
    """A copy of ``scene`` with the member's drag coefficients and default thickness.
    A perturbed value outside the scene key's bounds is a SceneError naming both keys."""
    member = scene.model_copy(deep=True)
    changes = (("physics", "air_drag", perturbation.air_drag_factor, "air_drag"),
               ("physics", "water_drag", perturbation.water_drag_factor, "water_drag"),
               ("ice", "default_thickness_m", perturbation.thickness_factor, "thickness"))
    for section, key, factor, spread in changes:
        value = getattr(getattr(scene, section), key)
        if value is None:
            continue
        try:
            setattr(getattr(member, section), key, value * factor)
        except ValidationError as exc:
            raise SceneError(f"ensemble.perturbations.{spread}",
                             f"member {perturbation.member} draws {section}.{key} = {value * factor:.4g}, outside "
                             f"that key's bounds ({exc.errors()[0]['msg']}); lower the spread or "
                             f"ensemble.truncation") from None
    member.output.checkpoint_interval_hours = 0.0
    return member


# ---------------------------------------------------------------- readers
class _Wrapped(Reader):
    """A reader that forwards to another and changes some of its values."""

    def __init__(self, inner: Reader, note: str, changed: tuple[str, ...]):
        super().__init__()
        self.inner = inner
        self.path = inner.path
        self.name = f"perturbed:{inner.name}"
        self.provenance = {k: (f"{v} ({note})" if k in changed else v) for k, v in inner.provenance.items()}

    @property
    def variables(self):
        return self.inner.variables

    @property
    def coverage(self):
        return self.inner.coverage

    def __getattr__(self, name):
        if name in ("inner", "__setstate__", "__getstate__"):
            raise AttributeError(name)
        return getattr(self.inner, name)


class PerturbedWindReader(_Wrapped):
    """Wind ``U' = s R(theta) U`` (theta counter-clockwise); other variables unchanged."""

    def __init__(self, inner: Reader, speed_factor: float, rotation_deg: float):
        super().__init__(inner, f"speed x {speed_factor:.4f}, rotated {rotation_deg:+.2f} deg", WIND)
        self.speed_factor = float(speed_factor)
        self.rotation = float(np.radians(rotation_deg))

    def get(self, names, time, lon, lat):
        names = tuple(names)
        wanted = tuple(dict.fromkeys(names + (WIND if any(n in WIND for n in names) else ())))
        values = dict(self.inner.get(wanted, time, lon, lat))
        if WIND[0] in values:
            c, s = np.cos(self.rotation), np.sin(self.rotation)
            u, v = values[WIND[0]], values[WIND[1]]
            values[WIND[0]] = self.speed_factor * (c * u - s * v)
            values[WIND[1]] = self.speed_factor * (s * u + c * v)
        return {n: values[n] for n in names}


class ScaledCurrentReader(_Wrapped):
    """Currents and their time rates times ``factor`` (an ocean product: no phase)."""

    def __init__(self, inner: Reader, factor: float):
        super().__init__(inner, f"amplitude x {factor:.4f}", WATER)
        self.factor = float(factor)

    def _scale(self, values):
        return {n: (self.factor * v if n in WATER else v) for n, v in values.items()}

    def get(self, names, time, lon, lat):
        return self._scale(self.inner.get(names, time, lon, lat))

    def get_with_rates(self, names, time, lon, lat, want_rates=True):
        if hasattr(self.inner, "get_with_rates"):
            values, rates = self.inner.get_with_rates(names, time, lon, lat, want_rates=want_rates)
        else:
            values = self.inner.get(names, time, lon, lat)
            rates = {n: np.zeros(np.shape(lon)) for n in names} if want_rates else {}
        return self._scale(values), self._scale(rates)


def perturbed_tides(reader, factor: float, phase_deg: float):
    """A copy of a tides reader with every constant A exp(-i g) -> factor A exp(-i (g + phase))."""
    out = copy.copy(reader)
    rotor = factor * np.exp(-1j * np.radians(phase_deg))
    harmonics = reader.harmonics
    out.harmonics = HarmonicCurrents(harmonics.constituents, harmonics.eastward * rotor, harmonics.northward * rotor)
    out._cached_time = None
    out._cached = None
    note = f"amplitude x {factor:.4f}, phase lag {phase_deg:+.2f} deg"
    out.provenance = {k: f"{v} ({note})" for k, v in reader.provenance.items()}
    return out


def perturbed_environment(environment: Environment, p: MemberPerturbation) -> Environment:
    """The member's environment: the same (shared) data behind perturbing wrappers."""
    readers = {}
    for role, group in environment.readers.items():
        wrapped = []
        for reader in group:
            if role == "tides" and hasattr(reader, "harmonics"):
                reader = perturbed_tides(reader, p.current_amplitude_factor, p.current_phase_deg)
            elif any(n in reader.variables for n in WATER):
                reader = ScaledCurrentReader(reader, p.current_amplitude_factor)
            if WIND[0] in reader.variables:
                reader = PerturbedWindReader(reader, p.wind_speed_factor, p.wind_rotation_deg)
            wrapped.append(reader)
        readers[role] = wrapped
    return Environment(readers)


# ---------------------------------------------------------------- initial ice
def _index_displacement(x2d, y2d, dx: float, dy: float):
    """(di, dj) per cell such that J (di, dj) = (dx, dy), J the grid's d(x, y)/d(i, j)."""
    ny, nx = x2d.shape
    xi = np.gradient(x2d, axis=1) if nx > 1 else np.ones_like(x2d)
    yi = np.gradient(y2d, axis=1) if nx > 1 else np.zeros_like(y2d)
    xj = np.gradient(x2d, axis=0) if ny > 1 else np.zeros_like(x2d)
    yj = np.gradient(y2d, axis=0) if ny > 1 else np.ones_like(y2d)
    det = xi * yj - xj * yi
    return (yj * dx - xj * dy) / det, (-yi * dx + xi * dy) / det


def translate_field(values, x2d, y2d, dx: float, dy: float):
    """``f'(x) = f(x - d)`` on a structured grid of projected centres (x2d, y2d, m), by
    bilinear interpolation in index space, normalised over the cells where f is finite
    (NaN where no such cell contributes); beyond the grid the edge values extend."""
    values = np.asarray(values, float)
    if dx == 0.0 and dy == 0.0:
        return values.copy()
    di, dj = _index_displacement(x2d, y2d, dx, dy)
    jj, ii = np.meshgrid(np.arange(values.shape[0], dtype=float), np.arange(values.shape[1], dtype=float),
                         indexing="ij")
    where = [jj - dj, ii - di]
    known = np.isfinite(values)
    total = map_coordinates(np.where(known, values, 0.0), where, order=1, mode="nearest")
    weight = map_coordinates(known.astype(float), where, order=1, mode="nearest")
    out = np.full(values.shape, np.nan)
    # weights below 1e-9 are interpolation round-off of a zero weight, not a contributing cell
    has = weight > 1e-9
    out[has] = total[has] / weight[has]
    return out


def offset_concentration(concentration, offset: float, min_concentration: float, crosses: bool):
    """The concentration offset of the module docstring on an array (NaN kept):
    ``clip(A + offset, m, 1)`` where ``A >= m`` and A unchanged below m, or, when
    ``crosses``, ``clip(A + offset, 0, 1)`` where ``A > 0``."""
    concentration = np.asarray(concentration, float)
    if crosses:
        return np.where(concentration > 0.0, np.clip(concentration + offset, 0.0, 1.0), concentration)
    seeded = concentration >= min_concentration
    return np.where(seeded, np.clip(concentration + offset, min_concentration, 1.0), concentration)


def perturbed_ice_grid(grid, projection, p: MemberPerturbation, min_concentration: float):
    """The member's initial ice grid (forecast.readers.IceGrid): translated, thickness
    scaled, concentration offset (:func:`offset_concentration`, ``min_concentration``
    the scene's ice.min_concentration); land (invalid) cells unchanged."""
    x2d, y2d = projection.forward(grid.lon2d, grid.lat2d)
    shift = (p.edge_shift_x_m, p.edge_shift_y_m)
    concentration = np.where(grid.valid, grid.concentration, np.nan)
    concentration = translate_field(concentration, x2d, y2d, *shift)
    concentration = np.where(np.isfinite(concentration), concentration, 0.0)
    concentration = offset_concentration(concentration, p.concentration_offset, min_concentration,
                                         p.concentration_crosses_threshold)
    concentration = np.where(grid.valid, concentration, np.nan)
    moved = {}
    for name in ("thickness", "u_ice", "v_ice"):
        field = getattr(grid, name)
        if field is None:
            moved[name] = None
            continue
        field = translate_field(np.where(grid.valid, field, np.nan), x2d, y2d, *shift)
        moved[name] = np.where(grid.valid, field, np.nan)
    if moved["thickness"] is not None:
        moved["thickness"] = moved["thickness"] * p.thickness_factor
    source = grid.source if p.is_control else f"{grid.source} (ensemble member {p.member} perturbation)"
    return replace(grid, concentration=concentration, thickness=moved["thickness"], u_ice=moved["u_ice"],
                   v_ice=moved["v_ice"], source=source)


def perturbed_inputs(inputs, p: MemberPerturbation, min_concentration: float):
    """The member's forecast.pipeline.Inputs: perturbed ice grid and environment, the rest
    shared; the control member gets ``inputs`` itself. ``min_concentration``: the
    scene's ice.min_concentration (the seeding threshold)."""
    if p.is_control:
        return inputs
    return replace(inputs, environment=perturbed_environment(inputs.environment, p),
                   ice_grid=perturbed_ice_grid(inputs.ice_grid, inputs.projection, p, min_concentration),
                   provenance=dict(inputs.provenance))
