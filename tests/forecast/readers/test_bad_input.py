"""Bad input: each case gives an InputError naming the file, the variable and the problem."""
from __future__ import annotations

import netCDF4
import numpy as np
import pytest

from forecast.environment import Environment
from forecast.errors import InputError
from forecast.readers import open_reader

from .product_files import BOX, START, hourly, write_cmems_ice, write_era5_cds, write_plain, write_tides

HOUR = np.timedelta64(3600, "s")


def test_missing_required_variable_lists_what_was_found(tmp_path):
    path = write_plain(tmp_path / "wind_only.nc", {"uas": (None, "m s-1", {}), "psl": (None, "Pa", {})})
    with pytest.raises(InputError) as info:
        open_reader(path, "atmosphere", bbox=BOX, required=["eastward_wind", "air_temperature"])
    message = str(info.value)
    assert str(path) in message and "air_temperature" in message
    assert "t2m" in message and "found: uas (no standard_name, m s-1), psl (no standard_name, Pa)" in message


def test_missing_variable_in_environment_require(tmp_path):
    path = write_plain(tmp_path / "wind_only.nc", {"uas": (None, "m s-1", {})})
    env = Environment({"atmosphere": open_reader(path, "atmosphere", bbox=BOX)})
    with pytest.raises(InputError) as info:
        env.require(["eastward_wind", "air_temperature"], START, START + HOUR)
    assert "air_temperature" in str(info.value) and str(path) in str(info.value)
    assert "has eastward_wind" in str(info.value)


def test_unconvertible_units(tmp_path):
    path = write_plain(tmp_path / "bad_units.nc", {"uas": (None, "K", {})})
    with pytest.raises(InputError) as info:
        open_reader(path, "atmosphere", bbox=BOX)
    message = str(info.value)
    assert str(path) in message and "'uas'" in message and "units 'K' cannot be converted to m s-1" in message


def test_fraction_in_percent_without_units(tmp_path):
    path = write_plain(tmp_path / "tcc.nc", {"tcc": (None, "1", {"a": 50.0})})
    reader = open_reader(path, "atmosphere", bbox=BOX)
    with pytest.raises(InputError, match="not a fraction 0..1"):
        reader.get(["cloud_area_fraction"], START, np.array([121.0]), np.array([40.0]))


def test_forcing_not_covering_the_run_prints_both_ranges(tmp_path):
    path = write_era5_cds(tmp_path / "short.nc", times=hourly(24))
    reader = open_reader(path, "atmosphere", bbox=BOX, time_window=(START, START + 96 * HOUR))
    env = Environment({"atmosphere": reader})
    with pytest.raises(InputError) as info:
        env.require(["eastward_wind"], START, START + 96 * HOUR)
    message = str(info.value)
    assert str(path) in message and "'u10'" in message
    assert "covers 1999-02-08T00:00:00Z .. 1999-02-09T00:00:00Z" in message
    assert "needs 1999-02-08T00:00:00Z .. 1999-02-12T00:00:00Z" in message


@pytest.mark.parametrize("layout", ["era5", "plain"])
def test_a_run_wholly_outside_the_forcing_is_told_so(tmp_path, layout):
    """Stale forcing (a run that starts after the file ends) cuts the reader's window down
    to one record: the error must be the coverage one, with both ranges, not the
    accumulated flux's 'a single time step' (what a file with ssrd used to give)."""
    if layout == "era5":
        path = write_era5_cds(tmp_path / "old.nc", times=hourly(24))
    else:
        path = write_plain(tmp_path / "old.nc", {"uas": (None, "m s-1", {}), "vas": (None, "m s-1", {}),
                                                 "rsds": ("surface_downwelling_shortwave_flux_in_air", "J m-2",
                                                          {"a": 3.6e5})})
    later = START + 30 * 24 * HOUR
    reader = open_reader(path, "atmosphere", bbox=BOX, time_window=(later, later + 24 * HOUR))
    env = Environment({"atmosphere": reader})
    with pytest.raises(InputError) as info:
        env.require(["eastward_wind"], later, later + 24 * HOUR)
    message = str(info.value)
    assert "forcing does not cover the run" in message and str(path) in message
    assert "covers 1999-02-08T00:00:00Z .. 1999-02-09T00:00:00Z" in message


def test_a_gap_in_the_forcing_inside_the_run_is_refused(tmp_path):
    """12 hourly records missing: interpolating across them would invent half a day of wind."""
    times = np.concatenate([hourly(6), START + np.arange(18, 25) * HOUR])
    path = write_era5_cds(tmp_path / "gappy.nc", times=times, with_accum=False)
    with pytest.raises(InputError) as info:
        open_reader(path, "atmosphere", bbox=BOX, time_window=(START, START + 24 * HOUR))
    message = str(info.value)
    assert str(path) in message and "'valid_time'" in message
    assert "gap of 12 h from 1999-02-08T06:00:00Z to 1999-02-08T18:00:00Z" in message and "1 h apart" in message


def test_a_gap_outside_the_run_and_a_short_one_are_accepted(tmp_path):
    times = np.concatenate([hourly(6), START + np.arange(18, 25) * HOUR])
    path = write_era5_cds(tmp_path / "gappy.nc", times=times, with_accum=False)
    # the run's window lies after the gap
    open_reader(path, "atmosphere", bbox=BOX, time_window=(START + 19 * HOUR, START + 24 * HOUR))
    # one record missing (a 2-h step among 1-h ones): within GAP_FACTOR, interpolated
    times = START + np.array([0, 1, 2, 4, 5, 6]) * HOUR
    open_reader(write_era5_cds(tmp_path / "one_missing.nc", times=times, with_accum=False), "atmosphere", bbox=BOX)


def test_missing_atmosphere_values_are_refused_not_filled(tmp_path):
    """A NaN wind over the box is missing data (CONTRACT: NaN where the ice is is an error):
    filling it from a neighbour, as currents are filled on land, would invent the forcing."""
    path = write_era5_cds(tmp_path / "holed.nc", with_accum=False)
    with netCDF4.Dataset(path, "a") as nc:
        nc["u10"][5, 8, 8] = np.nan                     # 1999-02-08T05Z, 121.0E 40.0N
    reader = open_reader(path, "atmosphere", bbox=BOX)
    lon, lat = np.array([121.3]), np.array([40.2])
    reader.get(["eastward_wind"], START + 2 * HOUR, lon, lat)   # the records before are whole
    with pytest.raises(InputError) as info:
        reader.get(["eastward_wind"], START + 4 * HOUR + HOUR // 2, lon, lat)
    message = str(info.value)
    assert str(path) in message and "'u10'" in message
    assert "1 missing values in the box (with its margin) at 1999-02-08T05:00:00Z, the first at 121.000E 40.000N" in message


def test_sampling_outside_the_time_range(tmp_path):
    reader = open_reader(write_era5_cds(tmp_path / "era5.nc"), "atmosphere", bbox=BOX)
    with pytest.raises(InputError, match="outside the forcing"):
        reader.get(["eastward_wind"], START + 30 * HOUR, np.array([121.0]), np.array([40.0]))


def test_box_outside_the_data(tmp_path):
    path = write_era5_cds(tmp_path / "era5.nc")
    with pytest.raises(InputError) as info:
        open_reader(path, "atmosphere", bbox=(10.0, 50.0, 12.0, 52.0))
    assert str(path) in str(info.value) and "outside the data" in str(info.value)
    assert "lon 119.000..124.000" in str(info.value)


def test_box_outside_a_curvilinear_grid(tmp_path):
    from .product_files import write_osisaf

    path, _, _ = write_osisaf(tmp_path / "osisaf.nc")
    with pytest.raises(InputError, match="outside the data"):
        open_reader(path, "ice", bbox=(-60.0, 70.0, -50.0, 75.0))


def test_nan_inside_the_ice_area(tmp_path):
    thickness = np.full((1, 31, 37), 0.3)
    thickness[0, 15, 20] = np.nan
    path = write_cmems_ice(tmp_path / "ice.nc", thickness=thickness)
    reader = open_reader(path, "ice", bbox=BOX)
    with pytest.raises(InputError) as info:
        reader.grid(START)
    message = str(info.value)
    assert str(path) in message and "'sithick'" in message and "1 missing values inside the ice area" in message


def test_missing_concentration_where_thickness_says_ice(tmp_path):
    concentration = np.full((1, 31, 37), 0.8)
    concentration[0, 10, 10] = np.nan
    path = write_cmems_ice(tmp_path / "ice.nc", concentration=concentration)
    with pytest.raises(InputError, match="'siconc'.*missing concentrations"):
        open_reader(path, "ice", bbox=BOX).grid(START)


def test_truncated_file(tmp_path):
    path = write_era5_cds(tmp_path / "era5.nc", times=hourly(200), lon=np.arange(100.0, 140.0, 0.25),
                          lat=np.arange(55.0, 25.0, -0.25))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as info:
        reader = open_reader(path, "atmosphere", bbox=BOX)
        for hour in range(0, 200, 10):
            reader.get(["eastward_wind", "northward_wind", "air_temperature"], START + hour * HOUR,
                       np.array([121.0]), np.array([40.0]))
    assert str(path) in str(info.value) and "truncated or corrupt" in str(info.value)


def test_corrupt_file(tmp_path):
    path = tmp_path / "garbage.nc"
    path.write_bytes(b"CDF\x01" + bytes(range(256)) * 4)
    with pytest.raises(InputError, match="garbage.nc.*not a readable NetCDF file"):
        open_reader(path, "atmosphere", bbox=BOX)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="nothere.nc: file not found"):
        open_reader(tmp_path / "nothere.nc", "ocean")


def _rewrite_times(path, name, hours):
    with netCDF4.Dataset(path, "a") as nc:
        values = nc[name][:]
        nc[name][:] = values[0] + np.asarray(hours) * 3600


def test_non_monotonic_time(tmp_path):
    path = write_era5_cds(tmp_path / "era5.nc", times=hourly(4))
    _rewrite_times(path, "valid_time", [0, 1, 3, 2, 4])
    with pytest.raises(InputError) as info:
        open_reader(path, "atmosphere", bbox=BOX)
    assert "'valid_time'" in str(info.value) and "not monotonic" in str(info.value)
    assert "1999-02-08T02:00:00Z at index 3 follows 1999-02-08T03:00:00Z" in str(info.value)


def test_duplicated_times(tmp_path):
    path = write_era5_cds(tmp_path / "era5.nc", times=hourly(4))
    _rewrite_times(path, "valid_time", [0, 1, 1, 2, 3])
    with pytest.raises(InputError, match=r"'valid_time'.*duplicated time 1999-02-08T01:00:00Z at indices 1 and 2"):
        open_reader(path, "atmosphere", bbox=BOX)


def test_unknown_tidal_constituent(tmp_path):
    path = write_tides(tmp_path / "tides.nc", constituents=("m2", "zz9"), u_amp=[0.5, 0.1], u_phase=[0, 0],
                       v_amp=[0.2, 0.1], v_phase=[0, 0])
    with pytest.raises(InputError, match="unknown tidal constituent 'zz9'"):
        open_reader(path, "tides", bbox=BOX)


def test_tides_missing_phase(tmp_path):
    path = write_tides(tmp_path / "tides.nc")
    with netCDF4.Dataset(path, "a") as nc:
        nc.renameVariable("v_phase", "v_phs")
    with pytest.raises(InputError, match=r"missing tidal variables \['v_phase'\]"):
        open_reader(path, "tides", bbox=BOX)


def test_box_partly_outside_the_forcing(tmp_path):
    path = write_era5_cds(tmp_path / "era5.nc")            # lon 119..124, lat 38..42
    with pytest.raises(InputError) as info:
        open_reader(path, "atmosphere", bbox=(122.0, 40.0, 125.5, 41.0))
    assert str(path) in str(info.value) and "not the whole box" in str(info.value)


def test_ice_grid_may_cover_part_of_the_box(tmp_path):
    """No ice data means no ice: an ice analysis smaller than the box is accepted."""
    path = write_cmems_ice(tmp_path / "ice.nc")           # lon 120..123, lat 39..41.5
    reader = open_reader(path, "ice", bbox=(121.0, 40.0, 124.0, 41.0))
    assert reader.coverage.lon_max == pytest.approx(123.0, abs=1e-4)


def test_osisaf_missing_value_inside_the_ice_without_a_flag(tmp_path):
    from .product_files import write_osisaf

    path, _, _ = write_osisaf(tmp_path / "osisaf.nc", land_cells=[(30, 30)])
    with netCDF4.Dataset(path, "a") as nc:
        values = nc["ice_conc"][:]
        values[0, 48, 30] = np.ma.masked                   # fill value, status flag 0
        nc["ice_conc"][:] = values
    reader = open_reader(path, "ice", bbox=BOX)
    with pytest.raises(InputError, match=r"'ice_conc'.*1 missing values inside the ice area that the status flag"):
        reader.grid()


def test_zip_without_netcdf(tmp_path):
    import zipfile

    archive = tmp_path / "era5.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("readme.txt", "no data here")
    with pytest.raises(InputError, match=r"era5.zip: the zip holds no NetCDF files \(found \['readme.txt'\]\)"):
        open_reader(archive, "atmosphere", bbox=BOX)


def test_zip_missing_required_variable_lists_members(tmp_path):
    import zipfile

    instant = write_era5_cds(tmp_path / "instant.nc", with_accum=False)
    archive = tmp_path / "era5.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.write(instant, instant.name)
    with pytest.raises(InputError, match=r"era5.zip.*missing required variable surface_downwelling_shortwave.*"
                                         r"found: instant.nc: .*u10"):
        open_reader(archive, "atmosphere", bbox=BOX, required=["surface_downwelling_shortwave_flux_in_air"])


def test_undeclared_fill_value_is_refused(tmp_path):
    """A fill value the file does not declare would reach the solver as a 1e36 m/s wind."""
    path = write_era5_cds(tmp_path / "era5.nc", with_accum=False)
    with netCDF4.Dataset(path, "a") as nc:
        values = nc["u10"][:]
        values[3, 5, 5] = 9.96921e36
        nc["u10"][:] = values
    reader = open_reader(path, "atmosphere", bbox=BOX)
    with pytest.raises(InputError, match=r"'u10'.*outside the plausible -150..150 for eastward_wind"):
        for hour in range(5):
            reader.get(["eastward_wind"], START + hour * HOUR, np.array([121.0]), np.array([40.0]))
