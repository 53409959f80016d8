"""Member perturbations: reproducible draws, documented forms, exact transformations."""
import functools

import numpy as np
import pytest

from forecast.ensemble import EnsembleSettings, draw_member, draw_members
from forecast.ensemble.perturbations import (MemberPerturbation, PerturbedWindReader, ScaledCurrentReader,
                                             perturbed_ice_grid, perturbed_tides, translate_field)
from forecast.projection import LocalProjection
from forecast.readers.base import ConstantReader
from forecast.readers.ice import IceGrid
from forecast.tides import HarmonicCurrents


def test_draws_depend_only_on_seed_and_member():
    small = draw_members(EnsembleSettings(members=3, seed=11))
    large = draw_members(EnsembleSettings(members=8, seed=11))
    assert small == large[:3]
    assert draw_members(EnsembleSettings(members=8, seed=12))[1:] != large[1:]
    assert large[0].is_control and not large[1].is_control
    assert not draw_member(EnsembleSettings(members=2, control=False), 0).is_control


def test_spreads_match_the_documented_forms():
    settings = EnsembleSettings(members=1000, seed=5, control=False)
    draws = [draw_member(settings, m) for m in range(4000)]
    speed = np.array([d.wind_speed_factor for d in draws])
    rotation = np.array([d.wind_rotation_deg for d in draws])
    shift = np.array([d.edge_shift_x_m for d in draws])
    # 4000 draws: the standard error of a mean is sigma/63, of a standard deviation sigma/89;
    # 4 standard errors leave a false-failure chance below 1e-4 (truncation at 3 sigma
    # changes the moments by under 0.5%)
    assert np.mean(speed) == pytest.approx(1.0, abs=4 * 0.15 / 63)
    assert np.std(np.log(speed)) == pytest.approx(0.15, rel=4 / 89 + 0.005)
    assert np.std(rotation) == pytest.approx(15.0, rel=4 / 89 + 0.005)
    assert np.std(shift) == pytest.approx(2000.0, rel=4 / 89 + 0.005)
    assert np.max(np.abs(rotation)) <= 3 * 15.0


def test_all_spreads_zero_gives_identity_members():
    off = {name: 0.0 for name in EnsembleSettings().perturbations.model_dump()}
    draws = draw_members(EnsembleSettings(members=3, control=False, perturbations=off))
    assert all(d.is_control for d in draws)


def test_wind_is_scaled_and_rotated_counter_clockwise():
    inner = ConstantReader({"eastward_wind": 3.0, "northward_wind": 4.0, "air_temperature": -5.0})
    reader = PerturbedWindReader(inner, 1.5, 90.0)
    got = reader.get(["northward_wind", "air_temperature", "eastward_wind"], None, np.zeros(2), np.zeros(2))
    # R(90 deg)(3, 4) = (-4, 3); times 1.5; cos(pi/2) is 6e-17, hence the tolerance
    assert got["eastward_wind"] == pytest.approx([-6.0, -6.0], abs=1e-12)
    assert got["northward_wind"] == pytest.approx([4.5, 4.5], abs=1e-12)
    assert np.array_equal(got["air_temperature"], [-5.0, -5.0])
    assert "speed x 1.5000" in reader.provenance["eastward_wind"]


def test_current_amplitude_scales_values_and_rates():
    inner = ConstantReader({"eastward_sea_water_velocity": 0.2, "northward_sea_water_velocity": -0.1})
    reader = ScaledCurrentReader(inner, 0.5)
    values, rates = reader.get_with_rates(["eastward_sea_water_velocity", "northward_sea_water_velocity"], None,
                                          np.zeros(1), np.zeros(1))
    assert values["eastward_sea_water_velocity"][0] == 0.1 and values["northward_sea_water_velocity"][0] == -0.05
    assert rates["eastward_sea_water_velocity"][0] == 0.0


class _Tides:
    def __init__(self, harmonics):
        self.harmonics = harmonics
        self.provenance = {"eastward_sea_water_velocity": "m2"}
        self._cached_time = self._cached = None


def test_tidal_phase_shift_is_a_time_lag():
    amplitude = np.full((1, 2, 2), 0.5)
    tides = _Tides(HarmonicCurrents.from_amplitude_phase(["m2"], amplitude, amplitude * 0 + 30.0,
                                                          amplitude * 0.4, amplitude * 0 + 120.0))
    phase = 20.0
    shifted = perturbed_tides(tides, 0.8, phase)
    omega = tides.harmonics.omega[0]
    lag_s = np.radians(phase) / omega            # 20 degrees of M2: 41.4 minutes
    t = np.datetime64("1999-02-09T03:00:00")
    before = t - np.timedelta64(int(round(lag_s * 1e3)), "ms")
    u_new = shifted.harmonics.currents(t)[0]
    u_old = tides.harmonics.currents(before)[0]
    # nodal factors f, u change by ~1e-5 over 41 minutes; rounding lag_s to 1 ms adds 1e-7 of 0.5 m/s
    assert u_new == pytest.approx(0.8 * u_old, abs=1e-5)
    assert abs(u_new).max() > 0.1


def _regular(n=40, spacing=1000.0):
    x = np.arange(n) * spacing
    return np.meshgrid(x, x * 1.3)


def test_translation_is_exact_for_linear_fields_and_integer_shifts():
    x2d, y2d = _regular()
    linear = 0.002 * x2d - 0.001 * y2d
    moved = translate_field(linear, x2d, y2d, 1700.0, -900.0)
    interior = (slice(3, -3), slice(3, -3))
    # bilinear interpolation reproduces a linear field; f'(x) = f(x - d)
    expected = linear - 0.002 * 1700.0 + 0.001 * (-900.0)
    # values up to ~80: map_coordinates' rounding and the division by a weight of 1 leave ~1e-13; 1e-9 is spare
    assert moved[interior] == pytest.approx(expected[interior], abs=1e-9)
    step = np.where(x2d >= 20000.0, 1.0, 0.0)
    step[20, 10] = np.nan
    moved = translate_field(step, x2d, y2d, 3000.0, 0.0)
    assert np.array_equal(moved[5], np.where(x2d[5] >= 23000.0, 1.0, 0.0))
    # a whole-cell shift moves the missing cell too; a fractional one fills it from its neighbours
    assert np.array_equal(~np.isfinite(moved), (x2d == 13000.0) & (y2d == 20 * 1300.0))
    assert np.isfinite(translate_field(step, x2d, y2d, 3500.0, 0.0)).all()


def test_perturbed_ice_grid_offsets_ice_cells_and_keeps_land():
    projection = LocalProjection(121.5, 40.5)
    lon, lat = np.meshgrid(np.linspace(121.3, 121.7, 21), np.linspace(40.3, 40.7, 21))
    concentration = np.where(lon > 121.5, 0.6, 0.0)
    valid = np.ones(lon.shape, bool)
    valid[0, :] = False
    concentration[~valid] = np.nan
    thickness = np.where(concentration > 0, 0.3, np.nan)
    grid = IceGrid(lon, lat, concentration, thickness, None, None, valid, np.ones(lon.shape), None, "test")
    p = MemberPerturbation(1, thickness_factor=1.5, concentration_offset=0.1)
    member = perturbed_ice_grid(grid, projection, p, 0.15)
    assert np.array_equal(np.isnan(member.concentration), ~valid)
    ice = concentration > 0
    # 0.6 + 0.1 rounds to 0.7, 0.3 x 1.5 to an ulp off 0.45: abs 1e-12 absorbs that
    assert member.concentration[ice] == pytest.approx(0.7, abs=1e-12)
    assert np.all(member.concentration[valid & ~ice] == 0.0)     # open water gains no ice
    assert member.thickness[ice] == pytest.approx(0.45, abs=1e-12)
    moved = perturbed_ice_grid(grid, projection, MemberPerturbation(2, edge_shift_x_m=-5000.0), 0.15)
    # the edge moves 5 km west: ~3 cells of 0.02 deg (1.69 km at 40.5 N)
    edge_before = np.argmax(concentration[10] > 0.3)
    edge_after = np.argmax(moved.concentration[10] > 0.3)
    assert edge_before - edge_after == 3
    assert np.all(np.isfinite(moved.thickness[moved.concentration > 0]))
    assert perturbed_ice_grid(grid, projection, MemberPerturbation(0), 0.15).source == "test"


def test_concentration_offset_keeps_cells_on_their_side_of_the_seeding_threshold():
    from forecast.ensemble.perturbations import offset_concentration

    # thin ice below m = 0.15, ice just above it, pack ice, open water, land (NaN)
    a = np.array([0.10, 0.20, 0.90, 0.0, np.nan])
    same = functools.partial(np.testing.assert_allclose, atol=1e-12)  # 1e-12: rounding of A + offset
    up = offset_concentration(a, 0.1, 0.15, crosses=False)
    same(up, [0.10, 0.30, 1.0, 0.0, np.nan])
    down = offset_concentration(a, -0.2, 0.15, crosses=False)
    same(down, [0.10, 0.15, 0.70, 0.0, np.nan])
    # the seeded set (A >= m) is the control's whatever the offset
    for offset in np.linspace(-0.5, 0.5, 21):
        out = offset_concentration(a, offset, 0.15, crosses=False)
        assert np.array_equal(out >= 0.15, a >= 0.15)
    # crossing allowed: thin ice is lifted over the threshold, weak ice removed
    same(offset_concentration(a, 0.1, 0.15, crosses=True), [0.20, 0.30, 1.0, 0.0, np.nan])
    same(offset_concentration(a, -0.2, 0.15, crosses=True), [0.0, 0.0, 0.70, 0.0, np.nan])


def test_draws_carry_the_threshold_rule_and_the_control_stays_the_control():
    from forecast.ensemble.perturbations import draw_members
    from forecast.ensemble.section import EnsembleSettings

    crossing = EnsembleSettings(members=3, perturbations={"concentration_crosses_threshold": True})
    draws = draw_members(crossing)
    assert all(p.concentration_crosses_threshold for p in draws)
    assert draws[0].is_control and not draws[1].is_control
    assert not any(p.concentration_crosses_threshold for p in draw_members(EnsembleSettings(members=3)))


def test_perturbed_settings_outside_the_scene_bounds_are_refused():
    from forecast.ensemble import load_ensemble_scene
    from forecast.ensemble.perturbations import perturb_scene
    from forecast.errors import SceneError

    from .test_settings import SEED

    scene, _ = load_ensemble_scene(SEED)
    member = perturb_scene(scene, MemberPerturbation(4, air_drag_factor=1.5, water_drag_factor=0.5))
    # one float64 product each (1.2e-3 x 1.5, 5.5e-3 x 0.5): approx's default rel 1e-6 absorbs its last-bit rounding
    assert member.physics.air_drag == pytest.approx(1.8e-3) and member.physics.water_drag == pytest.approx(2.75e-3)
    assert member.output.checkpoint_interval_hours == 0.0 and scene.physics.air_drag == 1.2e-3
    with pytest.raises(SceneError, match="member 4 draws physics.air_drag") as info:
        perturb_scene(scene, MemberPerturbation(4, air_drag_factor=10.0))
    assert info.value.key == "ensemble.perturbations.air_drag"
