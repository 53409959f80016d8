"""The environment: priority order, provenance, coverage checks and ocean + tides."""
from __future__ import annotations

import numpy as np
import pytest

from forecast.environment import Environment
from forecast.errors import InputError
from forecast.readers import ConstantReader, open_reader

from .readers.product_files import BOX, START, hourly, linear_field, write_cmems_currents, write_era5_cds, write_tides

HOUR = np.timedelta64(3600, "s")
EAST, NORTH = "eastward_sea_water_velocity", "northward_sea_water_velocity"
LON, LAT = np.array([120.9, 121.4, 122.2]), np.array([39.8, 40.3, 40.9])


def test_first_reader_in_priority_order_serves(tmp_path):
    era5 = open_reader(write_era5_cds(tmp_path / "era5.nc"), "atmosphere", bbox=BOX)
    uniform = ConstantReader(values={"eastward_wind": 7.0})
    env = Environment({"atmosphere": [uniform, era5]})
    got = env.sample(["eastward_wind", "northward_wind"], START + HOUR, LON, LAT)
    np.testing.assert_array_equal(got["eastward_wind"], 7.0)
    # float32 storage of O(1) values
    np.testing.assert_allclose(got["northward_wind"], linear_field(LON, LAT, 1.0, a=-3.0, b=0.2, c=0.4), atol=1e-5)
    assert env.provenance["eastward_wind"] == "constant 7.0"
    assert env.provenance["northward_wind"].endswith("era5.nc:v10")


def test_a_reader_that_does_not_cover_the_run_falls_back(tmp_path):
    short = open_reader(write_era5_cds(tmp_path / "short.nc", times=hourly(6)), "atmosphere", bbox=BOX)
    long = open_reader(write_era5_cds(tmp_path / "long.nc", times=hourly(48)), "atmosphere", bbox=BOX)
    env = Environment({"atmosphere": [short, long]})
    env.require(["eastward_wind"], START, START + 30 * HOUR)
    assert "long.nc" in env.provenance["eastward_wind"]
    # inside both, the first wins; after the first ends, the second serves
    early = env.sample(["eastward_wind"], START + 2 * HOUR, LON, LAT)["eastward_wind"]
    late = env.sample(["eastward_wind"], START + 20 * HOUR, LON, LAT)["eastward_wind"]
    # linear fields in float32 storage
    np.testing.assert_allclose(early, linear_field(LON, LAT, 2.0), atol=1e-5)
    np.testing.assert_allclose(late, linear_field(LON, LAT, 20.0), atol=1e-5)


def test_missing_variable_names_every_file(tmp_path):
    era5 = open_reader(write_era5_cds(tmp_path / "era5.nc"), "atmosphere", bbox=BOX)
    env = Environment({"atmosphere": era5})
    with pytest.raises(InputError) as info:
        env.require(["specific_humidity"], START, START + HOUR)
    assert "era5.nc has eastward_wind" in str(info.value) and "specific_humidity" in str(info.value)


def test_ocean_and_tides_add(tmp_path):
    ocean = open_reader(write_cmems_currents(tmp_path / "uv.nc"), "ocean", bbox=BOX)
    tides = open_reader(write_tides(tmp_path / "tides.nc"), "tides", bbox=BOX)
    env = Environment({"ocean": ocean, "tides": tides})
    env.require([EAST, NORTH], START, START + 24 * HOUR)
    time = START + np.timedelta64(4 * 3600 + 900, "s")
    u, v, dudt, dvdt = env.water_velocity(time, LON, LAT)
    ocean_values, ocean_rates = ocean.get_with_rates([EAST, NORTH], time, LON, LAT)
    tide_values, tide_rates = tides.get_with_rates([EAST, NORTH], time, LON, LAT)
    # a plain sum: exact in floating point up to the order of addition
    np.testing.assert_allclose(u, ocean_values[EAST] + tide_values[EAST], atol=1e-15)
    np.testing.assert_allclose(v, ocean_values[NORTH] + tide_values[NORTH], atol=1e-15)
    np.testing.assert_allclose(dudt, ocean_rates[EAST] + tide_rates[EAST], atol=1e-18)
    np.testing.assert_allclose(dvdt, ocean_rates[NORTH] + tide_rates[NORTH], atol=1e-18)
    assert "uv.nc:uo" in env.provenance[EAST] and "tides.nc" in env.provenance[EAST]
    sampled = env.sample([EAST, "northward_sea_water_velocity"], time, LON, LAT)
    np.testing.assert_array_equal(sampled[EAST], u)


def test_tides_alone_and_still_water():
    env = Environment({})
    u, v, dudt, dvdt = env.water_velocity(START, LON, LAT)
    for array in (u, v, dudt, dvdt):
        np.testing.assert_array_equal(array, 0.0)
    assert env.provenance[EAST].startswith("none")


def test_constant_ocean_has_zero_rate():
    env = Environment({"ocean": ConstantReader(values={EAST: 0.2, NORTH: -0.1})})
    u, v, dudt, dvdt = env.water_velocity(START, LON, LAT)
    np.testing.assert_array_equal(u, 0.2)
    np.testing.assert_array_equal(v, -0.1)
    np.testing.assert_array_equal(dudt, 0.0)


def test_forcing_gap_message_names_file_and_variable(tmp_path):
    ocean = open_reader(write_cmems_currents(tmp_path / "uv.nc", times=hourly(12)), "ocean", bbox=BOX)
    env = Environment({"ocean": ocean})
    with pytest.raises(InputError) as info:
        env.require([EAST], START, START + 48 * HOUR)
    message = str(info.value)
    assert "uv.nc" in message and "'uo'" in message
    assert "covers 1999-02-08T00:00:00Z .. 1999-02-08T12:00:00Z" in message
    assert "needs 1999-02-08T00:00:00Z .. 1999-02-10T00:00:00Z" in message


def test_ocean_readers_take_turns_in_time_and_tides_add(tmp_path):
    first = open_reader(write_cmems_currents(tmp_path / "first.nc", times=hourly(6)), "ocean", bbox=BOX)
    second = open_reader(write_cmems_currents(tmp_path / "second.nc", times=hourly(30)), "ocean", bbox=BOX)
    tides = open_reader(write_tides(tmp_path / "tides.nc"), "tides", bbox=BOX)
    env = Environment({"ocean": [first, second], "tides": tides})
    env.require([EAST], START, START + 24 * HOUR)
    assert "first.nc:uo" in env.provenance[EAST] and " then " in env.provenance[EAST]
    assert "second.nc:uo" in env.provenance[EAST] and " + " in env.provenance[EAST]
    late = START + 12 * HOUR
    u, _, _, _ = env.water_velocity(late, LON, LAT)
    expected = second.get([EAST], late, LON, LAT)[EAST] + tides.get([EAST], late, LON, LAT)[EAST]
    # a plain sum of the second ocean reader and the tides
    # the same two terms summed: exact, atol 1e-15 is a few ulp of currents of order 1 m/s
    np.testing.assert_allclose(u, expected, atol=1e-15)
    with pytest.raises(InputError, match=r"first.nc, .*second.nc.*the files cover .* \.\. 1999-02-09T06:00:00Z"):
        env.require([EAST], START, START + 40 * HOUR)


def test_tidal_sum_kernel_matches_the_array_formula_bit_for_bit():
    """The compiled sums (1) and (2) of forecast.tides must give numpy's results to the
    last bit (the forecast's products are compared exactly before and after): random
    constants and rotors, 1-12 constituents, 2-100 points; a single point takes the
    numpy path, whose pairwise column sum the loop does not reproduce."""
    from forecast.tides import _harmonic_sums, _numpy_sums

    rng = np.random.default_rng(11)
    for _ in range(300):
        nc, n = int(rng.integers(1, 13)), int(rng.integers(2, 101))
        sampled = rng.normal(size=(4 * nc, n)) * 10.0 ** rng.uniform(-3, 1)
        rotor = rng.normal(size=nc) + 1j * rng.normal(size=nc)
        omega = rng.uniform(1e-5, 2e-4, nc)
        args = (rotor.real.copy(), rotor.imag.copy(), omega * rotor.imag, omega * rotor.real)
        out = np.empty((4, n))
        _harmonic_sums(sampled, *args, out)
        expected = _numpy_sums(sampled, *args)
        assert np.array_equal(out.view(np.int64), expected.view(np.int64)), (nc, n)
