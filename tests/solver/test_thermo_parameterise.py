"""Parameterised forcing: sun position, Zillman, Laevastu, Koenig-Langlo, humidity."""
from __future__ import annotations

import numpy as np
import pytest

from solver.errors import StateError
from solver.forcing import ThermoForcing
from solver.thermo.params import STEFAN_BOLTZMANN
from solver.thermo.parameterise import (SOLAR_CONSTANT, fill_missing, humidity_from_dew_point,
                                        humidity_from_relative,
                                        koenig_langlo_longwave, laevastu_cloud_factor,
                                        zillman_clear_sky_shortwave)
from solver.thermo.sun import cos_solar_zenith, solar_declination

# Tolerances of 1e-12 to 1e-15 (relative) or 1e-15 (absolute) are floating-point rounding of
# closed forms evaluated in a different order; every looser tolerance has its own comment.


def test_equinox_noon_sun_is_overhead_at_the_equator():
    mu = cos_solar_zenith(0.0, 0.0, np.datetime64("2026-03-20T12:07:00"))
    # Declination within 0.01 rad of 0 at the equinox and solar noon near 12:07 UTC
    # (equation of time -7.5 min): cos Z > cos(0.02 rad).
    assert mu > np.cos(0.02)
    assert cos_solar_zenith(0.0, 0.0, np.datetime64("2026-03-20T00:07:00")) < -0.99


def test_bohai_february_noon_elevation():
    hours = np.arange(0, 24 * 60) / 60.0
    times = np.datetime64("1999-02-08T00:00:00") + (hours * 3600).astype("timedelta64[s]")
    mu = np.array([cos_solar_zenith(40.6, 121.8, t) for t in times])
    noon_utc = hours[mu.argmax()]
    gamma = 2 * np.pi * (39 - 1 + (noon_utc - 12.0) / 24.0) / 365.0
    expected = np.sin(np.pi / 2 - np.deg2rad(40.6) + solar_declination(gamma))
    # the noon maximum of cos Z is sin(90 - lat + delta); one-minute sampling changes
    # it by sin(90 - lat + delta) (1 - cos(0.25 deg)) < 1e-5
    assert mu.max() == pytest.approx(expected, abs=1e-5)
    assert np.deg2rad(-16) < solar_declination(gamma) < np.deg2rad(-14)  # Feb 8: delta about -15 deg
    # local solar noon: 12 h - 121.8/15 h = 3.88 h UTC, plus 14 min for the equation of time
    assert 3.8 < noon_utc < 4.2


def test_zillman_and_laevastu_closed_forms():
    # the code's 1.085 + 0.10 and 1 - 0.6 round to the literals 1.185 and 0.4: exact here, rel 1e-14 (~45 ulp) is spare
    assert zillman_clear_sky_shortwave(1.0, 0.0) == pytest.approx(SOLAR_CONSTANT / 1.185, rel=1e-14)
    assert zillman_clear_sky_shortwave(-0.3, 500.0) == 0.0
    assert zillman_clear_sky_shortwave(0.5, 500.0) < zillman_clear_sky_shortwave(0.5, 0.0)
    assert laevastu_cloud_factor(1.0) == pytest.approx(0.4, rel=1e-14)
    assert laevastu_cloud_factor(0.0) == 1.0


def test_koenig_langlo_longwave():
    # 0.765 + 0.22 and -10 + 273.15 round to these literals; numpy's and Python's x**4 may differ by an ulp: rel 1e-14
    assert koenig_langlo_longwave(-10.0, 0.0) == pytest.approx(0.765 * STEFAN_BOLTZMANN * 263.15 ** 4, rel=1e-14)
    assert koenig_langlo_longwave(-10.0, 1.0) == pytest.approx(0.985 * STEFAN_BOLTZMANN * 263.15 ** 4, rel=1e-14)


def test_humidity_from_relative_humidity():
    q = humidity_from_relative(np.array([-10.0, 5.0]), 0.9)
    e_ice = 611.15 * np.exp(22.452 * -10 / (272.55 - 10))
    # the same Buck formula and operations in another order: a few ulp, inside rel 1e-14
    assert q[0] == pytest.approx(0.622 * 0.9 * e_ice / (101325 - 0.378 * 0.9 * e_ice), rel=1e-14)
    assert q[1] > q[0]


def test_fill_missing_fills_only_what_is_absent_and_says_so():
    n = 3
    forcing = ThermoForcing(air_temperature=np.full(n, -6.0), wind_speed=np.full(n, 5.0),
                            longwave_down=np.full(n, 250.0), cloud_fraction=np.full(n, 0.2))
    lat, lon = np.full(n, 40.6), np.array([121.7, 121.8, 121.9])
    filled, notes = fill_missing(forcing, lat, lon, np.datetime64("1999-02-08T04:00:00"))
    assert np.all(filled.longwave_down == 250.0)
    assert any("Zillman" in s for s in notes) and any("Parkinson" in s for s in notes)
    assert not any("longwave" in s for s in notes) and not any("cloud_fraction" in s for s in notes)
    assert np.all(filled.shortwave_down > 300.0)  # winter noon, light cloud: about 400 W/m2
    night, _ = fill_missing(forcing, lat, lon, np.datetime64("1999-02-08T16:00:00"))
    assert np.all(night.shortwave_down == 0.0)


def test_fill_missing_without_cloud_uses_a_stated_constant():
    forcing = ThermoForcing(air_temperature=np.full(2, -6.0), wind_speed=np.full(2, 5.0))
    filled, notes = fill_missing(forcing, 40.6, 121.8, np.datetime64("1999-02-08T04:00:00"))
    assert any("cloud_fraction" in s and "0.5" in s for s in notes)
    # fill_missing calls this same function at cloud 0.5: exact under approx's default rel 1e-6
    assert filled.longwave_down == pytest.approx(koenig_langlo_longwave(-6.0, 0.5))


def test_fill_missing_passes_nan_through_to_the_column_check():
    from forecast.verify.thermo import column_state
    from solver.thermo import ThermoParams, make_thermo

    raw = ThermoForcing(air_temperature=np.array([-5.0, np.nan]), wind_speed=np.full(2, 5.0))
    filled, _ = fill_missing(raw, 40.6, 121.8, np.datetime64("1999-02-08T04:00:00"))
    assert np.isfinite(filled.longwave_down[0]) and np.isnan(filled.longwave_down[1])
    with pytest.raises(StateError, match="air_temperature.*first index 1"):
        make_thermo("zero-layer", ThermoParams(), 2).step(column_state(2, 0.2, 0.8), filled, 600.0)


@pytest.mark.parametrize("change, message", [
    ({"cloud_fraction": np.array([0.2, 1.4])}, "cloud_fraction"),
    ({"air_temperature": np.array([-5.0, 75.0])}, "air_temperature"),
    ({"cloud_fraction": np.full(3, 0.5)}, "shape"),
])
def test_fill_missing_rejects_bad_values(change, message):
    base = dict(air_temperature=np.full(2, -6.0), wind_speed=np.full(2, 5.0))
    base.update(change)
    with pytest.raises(StateError, match=message):
        fill_missing(ThermoForcing(**base), 40.6, 121.8, np.datetime64("1999-02-08T04:00:00"))
    with pytest.raises(StateError, match="time_utc"):
        fill_missing(ThermoForcing(air_temperature=np.full(2, -6.0), wind_speed=np.full(2, 5.0)),
                     40.6, 121.8, "yesterday")


def test_humidity_from_dew_point_uses_saturation_over_water():
    e = 611.21 * np.exp(17.502 * -12.0 / (240.97 - 12.0))  # Buck (1981), water, -12 C
    assert humidity_from_dew_point(-12.0) == pytest.approx(0.622 * e / (101325 - 0.378 * e), rel=1e-14)
    # a dew point equal to the air temperature is saturation over water: above the ice value
    assert humidity_from_dew_point(-12.0) > humidity_from_relative(-12.0, 1.0)
