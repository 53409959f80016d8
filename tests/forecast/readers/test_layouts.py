"""Each product layout of FORMATS.md, written through netCDF4 and read back."""
from __future__ import annotations

import netCDF4
import numpy as np
import pytest
from .product_files import (BOX, START, linear_field, osisaf_concentration_percent, osisaf_xy, write_cmems_currents,
                      write_cmems_ice, write_era5_cds, write_era5_legacy, write_osisaf, write_plain, write_tides)

from forecast.readers import GriddedReader, IceReader, TidalReader, open_reader

HOUR = np.timedelta64(3600, "s")


def _points(n=200, seed=1):
    rng = np.random.default_rng(seed)
    return rng.uniform(BOX[0], BOX[2], n), rng.uniform(BOX[1], BOX[3], n)


def test_era5_new_cds(tmp_path):
    path = write_era5_cds(tmp_path / "era5.nc")
    reader = open_reader(path, "atmosphere", bbox=BOX, time_window=(START + 2 * HOUR, START + 10 * HOUR))
    assert isinstance(reader, GriddedReader) and reader.layout == "era5-cds"
    # standard_name "unknown" on every variable: all found by their ERA5 names
    assert set(reader.variables) == {"eastward_wind", "northward_wind", "air_temperature",
                                     "surface_downwelling_shortwave_flux_in_air", "cloud_area_fraction"}
    assert reader.coverage.time_start == START + 2 * HOUR and reader.coverage.time_end == START + 10 * HOUR
    lon, lat = _points()
    time = START + np.timedelta64(5 * 3600 + 1234, "s")
    hours = 5 + 1234 / 3600
    got = reader.get(list(reader.variables), time, lon, lat)
    # fields are linear in lon, lat and time, so bilinear/linear sampling is exact up to
    # float32 storage (relative 6e-8; values here are at most ~200)
    np.testing.assert_allclose(got["eastward_wind"], linear_field(lon, lat, hours), atol=1e-5)
    np.testing.assert_allclose(got["northward_wind"], linear_field(lon, lat, hours, a=-3.0, b=0.2, c=0.4), atol=1e-5)
    # K -> degC: the file holds 268.15 K + field, so degC = field - 5
    np.testing.assert_allclose(got["air_temperature"], linear_field(lon, lat, hours, a=-6.0) - 5.0, atol=3e-5)
    # accumulated J m-2 per hour / 3600 s = W m-2 (float32 of values near 4e5: 0.03 J/m2 = 1e-5 W/m2)
    np.testing.assert_allclose(got["surface_downwelling_shortwave_flux_in_air"],
                               linear_field(lon, lat, hours, a=100.0, b=5.0, c=3.0, d=1.0), atol=1e-4)
    assert "converted from K" in reader.provenance["air_temperature"]
    assert "3600 s" in reader.provenance["surface_downwelling_shortwave_flux_in_air"]


def test_era5_accumulations_are_hourly_whatever_the_sampling(tmp_path):
    """ERA5 sums ssrd/strd over the hour ending at each record, so a download every 3 h
    holds 1-h sums: the flux is J m-2 / 3600 s, not / 10800 s (FORMATS.md; a reader that
    divided by the file's spacing gave a third of the flux, silently)."""
    every_3h = START + np.arange(0, 25, 3) * HOUR
    path = write_era5_cds(tmp_path / "era5_3h.nc", times=every_3h)
    reader = open_reader(path, "atmosphere", bbox=BOX)
    lon, lat = _points()
    got = reader.get(["surface_downwelling_shortwave_flux_in_air"], START + 6 * HOUR, lon, lat)
    # the file holds 3600 s x the field at each record: the field again, to float32 storage
    np.testing.assert_allclose(got["surface_downwelling_shortwave_flux_in_air"],
                               linear_field(lon, lat, 6.0, a=100.0, b=5.0, c=3.0, d=1.0), atol=1e-4)
    note = reader.provenance["surface_downwelling_shortwave_flux_in_air"]
    assert "over 3600 s (ERA5's period; records every 10800 s)" in note


def test_era5_accumulations_need_no_uniform_axis(tmp_path):
    """The period is ERA5's, not the spacing, so an uneven download still reads (a gap
    longer than the rule of ``TimeAxis`` is refused on its own)."""
    times = START + np.array([0, 1, 2, 4, 5, 6]) * HOUR
    path = write_era5_cds(tmp_path / "era5_uneven.nc", times=times)
    reader = open_reader(path, "atmosphere", bbox=BOX)
    lon, lat = _points()
    got = reader.get(["surface_downwelling_shortwave_flux_in_air"], START + 5 * HOUR, lon, lat)
    np.testing.assert_allclose(got["surface_downwelling_shortwave_flux_in_air"],
                               linear_field(lon, lat, 5.0, a=100.0, b=5.0, c=3.0, d=1.0), atol=1e-4)


def test_era5_legacy_packed(tmp_path):
    path = write_era5_legacy(tmp_path / "legacy.nc")
    reader = open_reader(path, "atmosphere", bbox=BOX, variables=["eastward_wind", "air_temperature"])
    assert reader.layout == "era5-legacy"
    assert set(reader.variables) == {"eastward_wind", "air_temperature"}
    lon, lat = _points()
    got = reader.get(["eastward_wind", "air_temperature"], START + 7 * HOUR, lon, lat)
    # int16 packing over the field's range (~6 m/s, ~6 K) / 65000 steps: 1e-4 rounding
    np.testing.assert_allclose(got["eastward_wind"], linear_field(lon, lat, 7.0), atol=2e-4)
    np.testing.assert_allclose(got["air_temperature"], linear_field(lon, lat, 7.0, a=-6.0) - 5.0, atol=2e-4)


@pytest.mark.parametrize("packed", [False, True])
def test_cmems_currents_top_level(tmp_path, packed):
    path = write_cmems_currents(tmp_path / "uv.nc", packed=packed)
    reader = open_reader(path, "ocean", bbox=BOX)
    assert reader.layout == "cmems"
    lon, lat = _points()
    values, rates = reader.get_with_rates(["eastward_sea_water_velocity", "northward_sea_water_velocity"],
                                          START + np.timedelta64(9000, "s"), lon, lat)
    # packed: scale 6.1e-5 m/s; float32: 3e-8 relative
    tol = 1e-4 if packed else 1e-6
    np.testing.assert_allclose(values["eastward_sea_water_velocity"],
                               linear_field(lon, lat, 2.5, a=0.2, b=0.05, c=0.1, d=0.01), atol=tol)
    # the rate of the linear-in-time interpolant is d = +-0.01 m/s per hour exactly
    np.testing.assert_allclose(rates["eastward_sea_water_velocity"], 0.01 / 3600, atol=2 * tol / 3600)
    np.testing.assert_allclose(rates["northward_sea_water_velocity"], -0.01 / 3600, atol=2 * tol / 3600)
    assert "top level depth=0.494" in reader.provenance["eastward_sea_water_velocity"]


def test_cmems_ice_grid(tmp_path):
    concentration = np.full((1, 31, 37), 0.9)
    concentration[0, :3, :] = np.nan              # land rows in the south
    thickness = np.where(np.isnan(concentration), np.nan, 0.3)
    path = write_cmems_ice(tmp_path / "ice.nc", concentration=concentration, thickness=thickness)
    reader = open_reader(path, "ice", bbox=BOX)
    assert isinstance(reader, IceReader) and reader.layout == "cmems"
    grid = reader.grid(START)
    assert grid.concentration.shape == grid.lon2d.shape == grid.thickness.shape
    assert (~grid.valid).sum() == 3 * grid.lon2d.shape[1]
    # float32 storage of 0.9 and 0.3: relative 6e-8
    np.testing.assert_allclose(grid.concentration[grid.valid], 0.9, rtol=1e-6)
    np.testing.assert_allclose(grid.thickness[grid.valid], 0.3, rtol=1e-6)
    # cell area of a 1/12-degree cell at latitude phi: R^2 (pi/12/180)^2 cos(phi); the
    # centred-difference estimate is exact to O(dlat^2) = 1e-5 relative
    expected = (6371008.8 * np.radians(1 / 12)) ** 2 * np.cos(np.radians(grid.lat2d))
    np.testing.assert_allclose(grid.cell_area, expected, rtol=1e-4)
    # sampling fills the land rows from the nearest sea cell (float32 as above)
    got = reader.get(["sea_ice_area_fraction"], START, np.array([121.0]), np.array([39.05]))
    np.testing.assert_allclose(got["sea_ice_area_fraction"], 0.9, rtol=1e-6)


def test_osisaf_polar_stereographic(tmp_path):
    path, lon2d, lat2d = write_osisaf(tmp_path / "osisaf.nc", land_cells=[(50, 40), (50, 41)], spill_cells=[(51, 40)])
    reader = open_reader(path, "ice", bbox=BOX)
    assert reader.layout == "osisaf" and reader.geometry.index_map is not None
    # the uncertainty shares the standard name; the reader must pick ice_conc itself
    assert reader.sources["sea_ice_area_fraction"].var_name == "ice_conc"
    lon, lat = _points()
    x_km, y_km = osisaf_xy(lon, lat)
    got = reader.get(["sea_ice_area_fraction"], START, lon, lat)["sea_ice_area_fraction"]
    flagged_x, flagged_y = osisaf_xy(lon2d[[50, 50, 51], [40, 41, 40]], lat2d[[50, 50, 51], [40, 41, 40]])
    distance = np.hypot(x_km[:, None] - flagged_x[None], y_km[:, None] - flagged_y[None]).min(axis=1)
    near_flag = distance < 15.0          # within 1.5 cells: the bilinear stencil touches a filled cell
    assert near_flag.any() and np.isfinite(got).all()
    got, x_km, y_km = got[~near_flag], x_km[~near_flag], y_km[~near_flag]
    # the field is linear in projected x, y, so only the lon/lat -> index lookup errs:
    # its table has half the 10-km spacing and the index is smooth in lon/lat, measured
    # error below 1e-5 cells; 1e-5 fraction = 2e-4 cell of the 0.05 %/km gradient
    np.testing.assert_allclose(got, osisaf_concentration_percent(x_km, y_km) / 100.0, atol=1e-5)
    grid = reader.grid(START)
    rows = reader.geometry.select["yc"].start
    cols = reader.geometry.select["xc"].start
    for j, i in ((50, 40), (50, 41), (51, 40)):            # land (fill) and land spill-over flags
        assert not grid.valid[j - rows, i - cols]
    assert grid.valid.sum() == grid.valid.size - 3
    assert grid.thickness is None and grid.u_ice is None
    # the 10-km cells: polar-stereographic scale at 40N makes them (10 km / k)^2 with
    # k = (1 + sin 70) / (1 + sin lat) ~ 1.19 at 40N, i.e. 60-80 km2
    assert 5.0e7 < grid.cell_area.min() and grid.cell_area.max() < 8.5e7


def test_plain_longitudes_0_360(tmp_path):
    path = write_plain(tmp_path / "plain.nc", {"uas": (None, "m/s", {}), "tas": ("air_temperature", "degC", {"a": -4})})
    reader = open_reader(path, "atmosphere", bbox=BOX)
    assert reader.layout == "plain"
    lon, lat = _points()
    got = reader.get(["eastward_wind", "air_temperature"], START + 3 * HOUR, lon, lat)
    # linear fields, float32 storage of O(1) values
    np.testing.assert_allclose(got["eastward_wind"], linear_field(lon, lat, 3.0), atol=1e-5)
    np.testing.assert_allclose(got["air_temperature"], linear_field(lon, lat, 3.0, a=-4), atol=1e-5)


def test_plain_box_across_greenwich(tmp_path):
    """A 0..360 grid and a box across 0 degrees: the crop joins both ends of the axis."""
    path = write_plain(tmp_path / "global.nc", {"uas": (None, "m s-1", {})})
    box = (-3.0, 40.0, 3.0, 44.0)
    reader = open_reader(path, "atmosphere", bbox=box)
    lon = np.array([-2.9, -0.25, 0.0, 0.3, 2.9])
    lat = np.full(5, 42.0)
    got = reader.get(["eastward_wind"], START, lon, lat)["eastward_wind"]
    # linear in longitude across the seam, float32 storage
    np.testing.assert_allclose(got, linear_field(lon, lat, 0.0), atol=1e-5)
    assert reader.geometry.lon2d.min() < -3.0 and reader.geometry.lon2d.max() > 3.0


def test_tides_file(tmp_path):
    path = write_tides(tmp_path / "tides.nc")
    reader = open_reader(path, "tides", bbox=BOX)
    assert isinstance(reader, TidalReader)
    assert reader.harmonics.constituents == ("m2", "s2", "k1", "o1")
    assert reader.coverage.time_start is None


def test_crop_reads_only_the_box_and_window(tmp_path):
    path = write_era5_cds(tmp_path / "era5.nc", times=START + np.arange(200) * HOUR,
                          lon=np.arange(100.0, 140.01, 0.25), lat=np.arange(55.0, 24.99, -0.25))
    reader = open_reader(path, "atmosphere", bbox=BOX, time_window=(START, START + 24 * HOUR),
                         variables=["eastward_wind"])
    ny, nx = reader.geometry.shape
    # box 2 x 1.5 degrees plus 0.5 margin and one node each side at 0.25 degrees
    assert nx == int(round((2.0 + 1.0) / 0.25)) + 1 and ny == int(round((1.5 + 1.0) / 0.25)) + 1
    lon, lat = _points(10)
    for hour in range(0, 25):
        reader.get(["eastward_wind"], START + hour * HOUR, lon, lat)
    # every hourly slice read once: 25 slices of ny * nx float32
    assert reader.bytes_read == 25 * ny * nx * 4


def test_era5_expver_dimension_merges_versions(tmp_path):
    """Older CDS files mixing ERA5 and ERA5T carry expver as a dimension, each version
    NaN where the other holds the data; the reader takes the valid one."""
    import netCDF4

    times = START + np.arange(4) * HOUR
    lon, lat = np.arange(120.0, 123.01, 0.25), np.arange(41.5, 38.99, -0.25)
    path = tmp_path / "expver.nc"
    with netCDF4.Dataset(path, "w") as nc:
        for name, size in (("valid_time", 4), ("expver", 2), ("latitude", lat.size), ("longitude", lon.size)):
            nc.createDimension(name, size)
        vt = nc.createVariable("valid_time", "i8", ("valid_time",))
        vt.units = "seconds since 1970-01-01"
        vt[:] = (times - np.datetime64("1970-01-01T00:00:00", "s")).astype("int64")
        nc.createVariable("latitude", "f8", ("latitude",))[:] = lat
        nc["latitude"].units = "degrees_north"
        nc.createVariable("longitude", "f8", ("longitude",))[:] = lon
        nc["longitude"].units = "degrees_east"
        u = nc.createVariable("u10", "f4", ("valid_time", "expver", "latitude", "longitude"),
                              fill_value=np.float32(np.nan))
        u.units = "m s**-1"
        lon2d, lat2d = np.meshgrid(lon, lat)
        data = np.full((4, 2, lat.size, lon.size), np.nan)
        for k in range(4):
            data[k, 0 if k < 2 else 1] = linear_field(lon2d, lat2d, k)    # ERA5 then ERA5T
        u[:] = np.ma.masked_invalid(data)
    reader = open_reader(path, "atmosphere", bbox=BOX)
    lon_p, lat_p = _points(50)
    for hour in (0.5, 1.5, 2.5):
        got = reader.get(["eastward_wind"], START + np.timedelta64(int(hour * 3600), "s"), lon_p, lat_p)
        # each hour from the version that holds it; linear fields in float32
        np.testing.assert_allclose(got["eastward_wind"], linear_field(lon_p, lat_p, hour), atol=1e-5)
    assert "expver" in reader.provenance["eastward_wind"]


def test_status_flag_values_variant(tmp_path):
    """A status flag with flag_values (not bit masks): 'land' and 'missing' values masked."""
    import netCDF4

    path, _, _ = write_osisaf(tmp_path / "osisaf.nc")
    with netCDF4.Dataset(path, "a") as nc:
        flag = nc["status_flag"]
        flag.delncattr("flag_masks")
        flag.flag_values = np.array([0, 1, 2, 3], np.int16)
        flag.flag_meanings = "nominal land missing_data open_water"
        values = flag[:]
        values[0, 45, 45] = 2
        values[0, 46, 46] = 3
        flag[:] = values
    reader = open_reader(path, "ice", bbox=BOX)
    grid = reader.grid()
    rows, cols = reader.geometry.select["yc"].start, reader.geometry.select["xc"].start
    assert not grid.valid[45 - rows, 45 - cols] and grid.valid[46 - rows, 46 - cols]


def test_two_dimensional_rectilinear_lat_lon(tmp_path):
    """2-D lat/lon that happen to be a regular lattice take the fast regular path."""
    import netCDF4

    lon, lat = np.arange(119.0, 124.01, 0.2), np.arange(38.0, 42.01, 0.2)
    lon2d, lat2d = np.meshgrid(lon, lat)
    path = tmp_path / "rect2d.nc"
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("y", lat.size)
        nc.createDimension("x", lon.size)
        nc.createVariable("nav_lon", "f8", ("y", "x"))[:] = lon2d
        nc.createVariable("nav_lat", "f8", ("y", "x"))[:] = lat2d
        var = nc.createVariable("sithick", "f4", ("y", "x"))
        var.units = "cm"
        var[:] = 100.0 * np.abs(linear_field(lon2d, lat2d, 0.0))
    reader = open_reader(path, "ice", bbox=BOX)
    assert reader.geometry.regular is not None
    lon_p, lat_p = _points(50)
    got = reader.get(["sea_ice_thickness"], START, lon_p, lat_p)["sea_ice_thickness"]
    # cm -> m; the field is positive over the box so abs() keeps it linear; float32
    np.testing.assert_allclose(got, linear_field(lon_p, lat_p, 0.0), atol=1e-6)
    assert "converted from cm" in reader.provenance["sea_ice_thickness"]


def test_noleap_calendar_and_day_units(tmp_path):
    import netCDF4

    path = write_cmems_currents(tmp_path / "uv.nc", times=START + np.arange(3) * HOUR)
    with netCDF4.Dataset(path, "a") as nc:
        nc["time"].calendar = "noleap"
        nc["time"].units = "days since 1999-02-08 00:00:00"
        nc["time"][:] = np.arange(3) / 24.0
    reader = open_reader(path, "ocean", bbox=BOX)
    np.testing.assert_array_equal(reader.time_axis.times, START + np.arange(3) * HOUR)


def test_era5_cds_zip_of_step_types(tmp_path):
    """The CDS delivers a zip of one file per step type; it reads as one reader."""
    import zipfile

    instant = write_era5_cds(tmp_path / "data_stream-oper_stepType-instant.nc", with_accum=False)
    accum = write_era5_cds(tmp_path / "data_stream-oper_stepType-accum.nc", with_accum=True)
    import netCDF4

    with netCDF4.Dataset(accum, "a") as nc:          # the accum file holds only the fluxes
        for name in ("u10", "v10", "t2m", "tcc"):
            nc.renameVariable(name, f"unused_{name}")
    archive = tmp_path / "era5.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.write(instant, instant.name)
        zf.write(accum, accum.name)
    reader = open_reader(archive, "atmosphere", bbox=BOX,
                         required=["eastward_wind", "surface_downwelling_shortwave_flux_in_air"])
    assert set(reader.variables) >= {"eastward_wind", "air_temperature", "surface_downwelling_shortwave_flux_in_air"}
    lon, lat = _points(20)
    got = reader.get(["eastward_wind", "surface_downwelling_shortwave_flux_in_air"], START + 2 * HOUR, lon, lat)
    # linear fields in float32 (fluxes near 4e5 J/m2: 1e-4 W/m2)
    np.testing.assert_allclose(got["eastward_wind"], linear_field(lon, lat, 2.0), atol=1e-5)
    np.testing.assert_allclose(got["surface_downwelling_shortwave_flux_in_air"],
                               linear_field(lon, lat, 2.0, a=100.0, b=5.0, c=3.0, d=1.0), atol=1e-4)
    assert reader.provenance["eastward_wind"].startswith(f"{archive}[data_stream-oper_stepType-instant.nc]:u10")
    assert "stepType-accum.nc]:ssrd" in reader.provenance["surface_downwelling_shortwave_flux_in_air"]
    from pathlib import Path

    extracted = Path(reader.readers[0].path).parent
    assert extracted.exists()
    reader.close()
    assert not extracted.exists()


def test_variable_mapping_for_files_without_standard_names(tmp_path):
    path = write_plain(tmp_path / "odd.nc", {"wind_x": (None, "m s-1", {}), "wind_y": (None, "m s-1", {"a": 1.0})})
    reader = open_reader(path, "atmosphere", bbox=BOX, mapping={"eastward_wind": "wind_x", "northward_wind": "wind_y"},
                         required=["eastward_wind", "northward_wind"])
    got = reader.get(["northward_wind"], START, np.array([121.0]), np.array([40.0]))
    # linear field in float32
    np.testing.assert_allclose(got["northward_wind"], linear_field(121.0, 40.0, 0.0, a=1.0), atol=1e-5)


def test_cmems_ice_velocity(tmp_path):
    import netCDF4

    path = write_cmems_ice(tmp_path / "ice.nc")
    with netCDF4.Dataset(path, "a") as nc:
        for name, std, value in (("usi", "eastward_sea_ice_velocity", 0.12), ("vsi", "northward_sea_ice_velocity", -0.05)):
            var = nc.createVariable(name, "f4", ("time", "latitude", "longitude"))
            var.units, var.standard_name = "m s-1", std
            var[:] = np.full(var.shape, value)
    grid = open_reader(path, "ice", bbox=BOX).grid(START)
    # float32 storage
    np.testing.assert_allclose(grid.u_ice, 0.12, rtol=1e-6)
    np.testing.assert_allclose(grid.v_ice, -0.05, rtol=1e-6)


def test_float32_twelfth_degree_axes_are_regular(tmp_path):
    """float32 coordinates of a 1/12-degree grid deviate ~1e-4 cell from a lattice."""
    reader = open_reader(write_cmems_currents(tmp_path / "uv.nc"), "ocean", bbox=BOX)
    assert reader.geometry.regular is not None


def test_stretched_latitude_axis_goes_through_the_lookup_table(tmp_path):
    lat = 36.0 + 8.0 * np.linspace(0.0, 1.0, 41) ** 1.5           # spacing 0.02 .. 0.3 degrees
    path = write_plain(tmp_path / "stretched.nc", {"uas": (None, "m s-1", {})}, lon=np.arange(118.0, 125.01, 0.25),
                       lat=lat)
    reader = open_reader(path, "atmosphere", bbox=BOX)
    assert reader.geometry.regular is None and reader.geometry.index_map is not None
    lon_p, lat_p = _points(300)
    got = reader.get(["eastward_wind"], START, lon_p, lat_p)["eastward_wind"]
    # the fractional index is piecewise linear in lat with kinks at the nodes, where the
    # table (0.12-degree spacing here) smooths it; with the 0.8/degree gradient that
    # measured at most 4.2e-4 on 20,000 points; 2e-3 leaves a factor ~5
    np.testing.assert_allclose(got, linear_field(lon_p, lat_p, 0.0), atol=2e-3)


def test_flags_embedded_in_the_data_are_not_data(tmp_path):
    """NSIDC-style concentration: ubyte with scale_factor 0.01, valid_range 0..100 and
    flag values 251-255 (pole hole, unused, coast, land, missing) in the same variable."""
    import netCDF4

    lon, lat = np.arange(120.0, 123.01, 0.25), np.arange(39.0, 41.51, 0.25)
    raw = np.full((1, lat.size, lon.size), 80, np.uint8)
    raw[0, 3, 4], raw[0, 5, 6] = 254, 253                  # land and coast
    path = tmp_path / "nsidc_like.nc"
    with netCDF4.Dataset(path, "w") as nc:
        for name, size in (("time", 1), ("lat", lat.size), ("lon", lon.size)):
            nc.createDimension(name, size)
        nc.createVariable("time", "f8", ("time",))[:] = [0.0]
        nc["time"].units = "days since 1999-02-08"
        nc.createVariable("lat", "f8", ("lat",))[:] = lat
        nc["lat"].units = "degrees_north"
        nc.createVariable("lon", "f8", ("lon",))[:] = lon
        nc["lon"].units = "degrees_east"
        var = nc.createVariable("cdr_seaice_conc", "u1", ("time", "lat", "lon"), fill_value=np.uint8(255))
        var.standard_name, var.units = "sea_ice_area_fraction", "1"
        var.scale_factor = np.float32(0.01)
        var.valid_range = np.array([0, 100], np.uint8)
        var.flag_values = np.array([251, 252, 253, 254], np.uint8)
        var.flag_meanings = "pole_hole_mask unused_value coastal_mask land_mask"
        var.set_auto_scale(False)
        var[:] = raw
    grid = open_reader(path, "ice", bbox=BOX).grid()
    assert (~grid.valid).sum() == 2
    # 80 * 0.01 in float32
    np.testing.assert_allclose(grid.concentration[grid.valid], 0.8, rtol=1e-6)


def test_transposed_dimensions_and_decreasing_longitude(tmp_path):
    """Fields stored (time, lon, lat) with longitude east to west read the same."""
    import netCDF4

    lon, lat = np.arange(124.0, 118.99, -0.25), np.arange(38.0, 42.01, 0.25)
    path = tmp_path / "transposed.nc"
    with netCDF4.Dataset(path, "w") as nc:
        for name, size in (("time", 3), ("lon", lon.size), ("lat", lat.size)):
            nc.createDimension(name, size)
        nc.createVariable("time", "f8", ("time",))[:] = np.arange(3.0)
        nc["time"].units = "hours since 1999-02-08 00:00"
        nc.createVariable("lon", "f8", ("lon",))[:] = lon
        nc["lon"].units = "degrees_east"
        nc.createVariable("lat", "f8", ("lat",))[:] = lat
        nc["lat"].units = "degrees_north"
        var = nc.createVariable("u10", "f4", ("time", "lon", "lat"))
        var.units = "m s-1"
        lat2d, lon2d = np.meshgrid(lat, lon)
        var[:] = np.stack([linear_field(lon2d, lat2d, h) for h in range(3)])
    reader = open_reader(path, "atmosphere", bbox=BOX)
    lon_p, lat_p = _points(100)
    got = reader.get(["eastward_wind"], START + np.timedelta64(5400, "s"), lon_p, lat_p)["eastward_wind"]
    # linear field in float32
    np.testing.assert_allclose(got, linear_field(lon_p, lat_p, 1.5), atol=1e-5)


def test_window_in_memory_gives_the_per_slice_values(tmp_path):
    """A variable's time window read at once (within the budget) serves exactly the
    values of the slice-by-slice reads, and counts the same bytes; a zero budget keeps
    every read per slice."""
    path = write_era5_cds(tmp_path / "era5.nc", times=START + np.arange(30) * HOUR)
    names = ["eastward_wind", "northward_wind"]
    window = open_reader(path, "atmosphere", bbox=BOX, time_window=(START, START + 24 * HOUR), variables=names)
    sliced = open_reader(path, "atmosphere", bbox=BOX, time_window=(START, START + 24 * HOUR), variables=names)
    sliced.window_budget = 0
    lon, lat = _points(10)
    for minutes in range(0, 24 * 60 + 1, 50):
        when = START + np.timedelta64(minutes * 60, "s")
        a, b = window.get(names, when, lon, lat), sliced.get(names, when, lon, lat)
        for name in names:
            assert np.array_equal(a[name], b[name])
    ny, nx = window.geometry.shape
    assert window.window_bytes == 2 * 25 * ny * nx * 8 and sliced.window_bytes == 0
    assert window.bytes_read == sliced.bytes_read == 2 * 25 * ny * nx * 4


def test_merged_currents_are_known_to_include_the_tides(tmp_path):
    """By the product id in a global attribute, or by the merged product's own tidal and
    total velocity variables; plain CMEMS currents are not flagged."""
    plain = write_cmems_currents(tmp_path / "uv.nc")
    assert open_reader(plain, "ocean", bbox=BOX).tides_included is None
    by_id = write_cmems_currents(tmp_path / "merged_id.nc")
    with netCDF4.Dataset(by_id, "a") as nc:
        nc.product_id = "cmems_mod_glo_phy_anfc_merged-uv_PT1H-i"
    assert "merged surface currents" in open_reader(by_id, "ocean", bbox=BOX).tides_included
    by_names = write_cmems_currents(tmp_path / "merged_vars.nc")
    with netCDF4.Dataset(by_names, "a") as nc:
        dims = nc["uo"].dimensions
        nc.createVariable("utide", "f4", dims)[:] = 0.0
    assert "utide" in open_reader(by_names, "ocean", bbox=BOX).tides_included
