"""The pipeline end to end on small inputs written here through netCDF4 (real formats):
product round trips, volume conservation, determinism, restart, cancellation, failures."""
from __future__ import annotations

import gc
import json
import os
import platform
import re
import sys
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import shapely
from shapely.geometry import shape

from forecast.errors import Cancelled, InputError, SceneError, UnstableConfiguration
from forecast.pipeline import run_forecast
from forecast.products import FIGURES, PRODUCTS, WORK_DIR
from forecast.scene import load_scene

START = np.datetime64("1999-02-08T00:00:00")
BBOX = (121.0, 40.0, 122.5, 41.0)


def write_ice(path: Path) -> None:
    """CMEMS-like ice on a plain 0.01-degree grid: a 0.14 x 0.14 degree patch at 35 cm, 0.9."""
    lon = np.arange(120.9, 122.61, 0.01)
    lat = np.arange(39.9, 41.11, 0.01)
    lon2d, lat2d = np.meshgrid(lon, lat)
    patch = (lon2d >= 121.75) & (lon2d <= 121.89) & (lat2d >= 40.55) & (lat2d <= 40.69)
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("latitude", lat.size)
        nc.createDimension("longitude", lon.size)
        for name, values, units, std in (("latitude", lat, "degrees_north", "latitude"),
                                         ("longitude", lon, "degrees_east", "longitude")):
            var = nc.createVariable(name, "f8", (name,))
            var.units, var.standard_name = units, std
            var[:] = values
        conc = nc.createVariable("siconc", "f4", ("latitude", "longitude"))
        conc.standard_name, conc.units = "sea_ice_area_fraction", "1"
        conc[:] = np.where(patch, 0.9, 0.0)
        thick = nc.createVariable("sithick", "f4", ("latitude", "longitude"))
        thick.standard_name, thick.units = "sea_ice_thickness", "m"
        thick[:] = np.where(patch, 0.35, 0.0)


def write_atmosphere(path: Path, hours: int = 30, wind=(-3.0, -5.0), air_c=-6.0) -> None:
    """Hourly uniform N-NE wind and air temperature on a 0.25-degree grid (ERA5-like names)."""
    lon = np.arange(120.0, 123.01, 0.25)
    lat = np.arange(39.0, 42.01, 0.25)
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("time", hours + 1)
        nc.createDimension("latitude", lat.size)
        nc.createDimension("longitude", lon.size)
        t = nc.createVariable("time", "f8", ("time",))
        t.units, t.calendar, t.standard_name = "hours since 1999-02-08 00:00:00", "standard", "time"
        t[:] = np.arange(hours + 1)
        for name, values, units in (("latitude", lat, "degrees_north"), ("longitude", lon, "degrees_east")):
            var = nc.createVariable(name, "f8", (name,))
            var.units = units
            var[:] = values
        shape3 = (hours + 1, lat.size, lon.size)
        for name, std, units, value in (("u10", "eastward_wind", "m s-1", wind[0]),
                                        ("v10", "northward_wind", "m s-1", wind[1]),
                                        ("t2m", "air_temperature", "K", air_c + 273.15)):
            var = nc.createVariable(name, "f4", ("time", "latitude", "longitude"))
            var.standard_name, var.units = std, units
            var[:] = np.full(shape3, value, np.float32)


def write_tides(path: Path) -> None:
    """One M2 constituent, 0.4 m/s along the bay axis (NE-SW), stronger to the east."""
    lon = np.arange(120.5, 123.01, 0.1)
    lat = np.arange(39.5, 41.51, 0.1)
    amplitude = 0.3 + 0.1 * (lon[None, :] - 121.0) + 0.0 * lat[:, None]
    with netCDF4.Dataset(path, "w") as nc:
        for name, size in (("constituent", 1), ("lat", lat.size), ("lon", lon.size)):
            nc.createDimension(name, size)
        cv = nc.createVariable("constituent", str, ("constituent",))
        cv[0] = "m2"
        for name, values, units in (("lat", lat, "degrees_north"), ("lon", lon, "degrees_east")):
            var = nc.createVariable(name, "f8", (name,))
            var.units = units
            var[:] = values
        for name, values, units in (("u_amplitude", amplitude / np.sqrt(2), "m s-1"), ("u_phase", 0.0 * amplitude, "degrees"),
                                    ("v_amplitude", amplitude / np.sqrt(2), "m s-1"), ("v_phase", 0.0 * amplitude, "degrees")):
            var = nc.createVariable(name, "f4", ("constituent", "lat", "lon"))
            var.units = units
            var[0] = values


SCENE = """
name = "pipeline-test"
start = 1999-02-08T00:00:00Z
duration_hours = 4

[domain]
bbox = [121.0, 40.0, 122.5, 41.0]

[ice]
file = "ice.nc"
spacing_m = 2000

[forcing]
atmosphere = "atmosphere.nc"
tides = "tides.nc"

[output]
interval_hours = 1
checkpoint_interval_hours = 2

[[platforms]]
name = "JZ20-2"
lon = 121.80
lat = 40.55
width_m = 1.5

[[platforms]]
name = "JZ9-3"
lon = 121.82
lat = 40.62
structure = "cone"
width_m = 8.0
natural_frequency_hz = 0.5
"""


def write_scene_folder(folder: Path) -> Path:
    """The scene's ice, atmosphere and tide files and scene.toml, written into ``folder``."""
    write_ice(folder / "ice.nc")
    write_atmosphere(folder / "atmosphere.nc")
    write_tides(folder / "tides.nc")
    (folder / "scene.toml").write_text(SCENE)
    return folder


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory) -> Path:
    return write_scene_folder(tmp_path_factory.mktemp("inputs"))


@pytest.fixture(scope="module")
def finished(scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    scene = load_scene(scene_dir / "scene.toml")
    calls = []
    result = run_forecast(scene, out, progress=lambda f, m: calls.append((f, m)))
    return scene, out, result, calls
FAST = ["physics.rheology=free-drift", "duration_hours=2", "output.checkpoint_interval_hours=1"]


def fast_scene(scene_dir, *extra):
    return load_scene(scene_dir / "scene.toml", FAST + list(extra))


@pytest.fixture(scope="module")
def fast_run(scene_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("fast")
    calls = []
    result = run_forecast(fast_scene(scene_dir), out, progress=lambda f, m: calls.append((f, m)))
    return out, result, calls


def _nc_values(path: Path) -> dict:
    """Every variable's data and every attribute except the creation timestamp."""
    out = {}
    with netCDF4.Dataset(path) as nc:
        out["attrs"] = {k: nc.getncattr(k) for k in nc.ncattrs() if k != "date_created"}
        for name, var in nc.variables.items():
            out[name] = (np.ma.getdata(var[:]).copy(), np.ma.getmaskarray(var[:]).copy(),
                         {k: str(var.getncattr(k)) for k in var.ncattrs()})
    return out


def assert_same_nc(a: Path, b: Path) -> None:
    left, right = _nc_values(a), _nc_values(b)
    assert left.keys() == right.keys()
    assert left["attrs"] == right["attrs"]
    for name in left:
        if name == "attrs":
            continue
        assert np.array_equal(left[name][0], right[name][0], equal_nan=left[name][0].dtype.kind == "f"), name
        assert np.array_equal(left[name][1], right[name][1]), name
        assert left[name][2] == right[name][2], name


def _run_json_without_timestamps(path: Path) -> dict:
    data = json.loads(path.read_text())
    for key in ("created", "timings_s", "resumed_from_iteration"):
        data.pop(key)
    return data


def test_all_products_written_and_progress_reported(fast_run):
    out, result, calls = fast_run
    timings = json.loads((out / "run.json").read_text())["timings_s"]
    # every stage's wall time, the products' included (it was missing: written before it was known)
    assert {"ingest_s", "seed_s", "simulate_s", "products_s", "total_s"} <= set(timings)
    assert sum(timings[k] for k in ("ingest_s", "seed_s", "simulate_s", "products_s")) <= timings["total_s"]
    expected = set(PRODUCTS)
    assert {p.name for p in out.iterdir()} == expected, "every product and nothing else (no work folder)"
    assert set(result.products) == expected
    fractions = [f for f, _ in calls]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(b >= a for a, b in zip(fractions, fractions[1:])), "progress never goes back"
    assert set(FIGURES) <= expected


def test_fields_nc_is_cf_and_conserves_volume(fast_run):
    out, _, _ = fast_run
    with netCDF4.Dataset(out / "fields.nc") as nc:
        assert "CF-1.8" in nc.Conventions and "ACDD-1.3" in nc.Conventions
        for attr in ("title", "summary", "time_coverage_start", "geospatial_lat_min", "scene_digest", "source"):
            assert attr in nc.ncattrs()
        expected = {"siconc": ("sea_ice_area_fraction", "1"), "sithick": ("sea_ice_thickness", "m"),
                    "sivol": ("sea_ice_thickness", "m"), "siu": ("eastward_sea_ice_velocity", "m s-1"),
                    "siv": ("northward_sea_ice_velocity", "m s-1")}
        for name, (std, units) in expected.items():
            var = nc[name]
            assert var.dimensions == ("time", "lat", "lon")
            assert (var.standard_name, var.units) == (std, units)
            assert var.filters()["zlib"] and var.chunking() == [1, nc.dimensions["lat"].size, nc.dimensions["lon"].size]
        assert nc["sivol"].cell_methods == "area: mean" and "where sea_ice" in nc["sithick"].cell_methods
        assert nc["time"].shape[0] == 3, "hourly output over 2 h: 0, 1, 2 h"
        area = nc["cell_area"][:]
        grid_volume = np.array([float(np.sum(np.ma.filled(nc["sivol"][k], 0.0) * area)) for k in range(3)])
        siconc = nc["siconc"][:]
        assert float(siconc.max()) <= 1.0 and float(siconc.min()) >= 0.0
        # computed in float64 before writing: the conservative remap is exact to rounding
        assert float(np.max(nc["ice_volume_error"][:])) < 1e-12
    with netCDF4.Dataset(out / "particles.nc") as nc:
        particle_volume = np.ma.filled(nc["mass"][:], 0.0).sum(axis=0) / 900.0
    # sivol is stored as float32 (relative rounding 6e-8 per cell), so the volume read back
    # agrees to ~1e-8; 1e-6 is that with margin and far inside the 1% requirement.
    assert np.allclose(grid_volume, particle_volume, rtol=1e-6)


def test_netcdf_range_and_fill_attributes_have_the_variable_type(fast_run):
    """CF 2.5.1 / Appendix A: _FillValue, valid_min, valid_max and valid_range are of the
    data variable's type (cf-checker reports a float64 valid_max on a float32 variable)."""
    out, _, _ = fast_run
    checked = 0
    for product in ("fields.nc", "particles.nc"):
        with netCDF4.Dataset(out / product) as nc:
            for var in nc.variables.values():
                for attr in ("_FillValue", "valid_min", "valid_max", "valid_range"):
                    if attr in var.ncattrs():
                        assert np.asarray(var.getncattr(attr)).dtype == var.dtype, f"{product} {var.name}:{attr}"
                        checked += 1
    assert checked >= 18, "five fills and four range bounds in fields.nc, nine fills in particles.nc"


def test_xarray_decodes_products(fast_run):
    xr = pytest.importorskip("xarray")
    out, _, _ = fast_run
    with xr.open_dataset(out / "fields.nc") as ds:
        assert str(ds.time.values[0]).startswith("1999-02-08T00:00")
        assert ds.siconc.attrs["standard_name"] == "sea_ice_area_fraction"
    with xr.open_dataset(out / "particles.nc") as ds:
        assert ds.attrs["featureType"] == "trajectory"
        assert ds.lon.dims == ("trajectory", "time")
        assert ds.trajectory.attrs["cf_role"] == "trajectory_id"
        for name, std in (("u", "eastward_sea_ice_velocity"), ("v", "northward_sea_ice_velocity"),
                          ("lon", "longitude"), ("lat", "latitude")):
            assert ds[name].attrs["standard_name"] == std
        assert ds.mass.attrs["units"] == "kg" and ds.thickness.attrs["units"] == "m"


def _inside(lon, lat):
    return BBOX[0] <= lon <= BBOX[2] and BBOX[1] <= lat <= BBOX[3]


def test_geojson_products_are_rfc7946(fast_run):
    out, _, _ = fast_run
    tracks = json.loads((out / "particles.geojson").read_text())
    assert tracks["type"] == "FeatureCollection" and len(tracks["features"]) > 10
    for feature in tracks["features"]:
        assert feature["geometry"]["type"] == "LineString"
        coords = feature["geometry"]["coordinates"]
        assert len(coords) >= 2 and all(_inside(lon, lat) for lon, lat in coords), "lon/lat order, in the box"
        assert set(feature["properties"]) >= {"id", "time", "thickness_m", "concentration"}
    edges = json.loads((out / "ice_edge.geojson").read_text())
    assert [f["properties"]["time"] for f in edges["features"]] == [
        "1999-02-08T00:00:00Z", "1999-02-08T01:00:00Z", "1999-02-08T02:00:00Z"]
    for feature in edges["features"]:
        geom = feature["geometry"]
        assert geom["type"] == "MultiPolygon" and geom["coordinates"], "ice is present at every time"
        for polygon in geom["coordinates"]:
            for index, ring in enumerate(polygon):
                assert ring[0] == ring[-1] and len(ring) >= 4, "closed linear rings"
                assert all(_inside(lon, lat) for lon, lat in ring)
                signed = shapely.LinearRing(ring).is_ccw
                assert signed == (index == 0), "exterior counter-clockwise, holes clockwise"
        assert shape(geom).is_valid


def _decimals(value: float) -> int:
    text = repr(float(value))
    assert "e" not in text, text
    return len(text.split(".")[1]) if "." in text else 0


def test_geojson_precision_is_that_of_the_products(fast_run):
    """Positions to 1e-6 degree (RFC 7946 section 11.2), each within half of that of
    particles.nc; float32 properties with a float32's digits, giving back particles.nc's value."""
    out, _, _ = fast_run
    tracks = json.loads((out / "particles.geojson").read_text())
    with netCDF4.Dataset(out / "particles.nc") as nc:
        ids = list(np.asarray(nc["trajectory"][:]))
        lon, lat = np.ma.filled(nc["lon"][:], np.nan), np.ma.filled(nc["lat"][:], np.nan)
        thickness, concentration = nc["thickness"][:], nc["concentration"][:]
    for feature in tracks["features"]:
        row = ids.index(feature["properties"]["id"])
        coords = np.array(feature["geometry"]["coordinates"])
        assert max(_decimals(c) for c in coords.ravel()) <= 6
        valid = np.isfinite(lon[row])
        # rounding to 6 decimals moves a position by at most 0.5e-6 degree; the float64
        # nearest the decimal is off by at most 7e-15 near 122 degrees, and 1e-12 covers it
        assert np.max(np.abs(coords[:, 0] - lon[row, valid])) <= 0.5e-6 + 1e-12
        assert np.max(np.abs(coords[:, 1] - lat[row, valid])) <= 0.5e-6 + 1e-12
        last = np.flatnonzero(valid)[-1]
        for key, values in (("thickness_m", thickness), ("concentration", concentration)):
            assert np.float32(feature["properties"][key]) == values[row, last], "the float32 read back exactly"
            assert feature["properties"][key] == float(str(values[row, last])), "a float32's shortest digits"
    edges = json.loads((out / "ice_edge.geojson").read_text())
    for feature in edges["features"]:
        coords = np.array([c for polygon in feature["geometry"]["coordinates"] for ring in polygon for c in ring])
        assert max(_decimals(c) for c in coords.ravel()) <= 6
        assert shape(feature["geometry"]).is_valid, "snapping to 1e-6 degree keeps the polygons valid"


def test_reports(fast_run):
    out, result, _ = fast_run
    report = json.loads((out / "report.json").read_text())
    assert [p["name"] for p in report["platforms"]] == ["JZ20-2", "JZ9-3"]
    for entry in report["platforms"]:
        assert entry["risk_level"] in ("none", "low", "moderate", "high", "severe")
        assert entry["first_arrival"] == "1999-02-08T00:00:00Z", "both sites start inside the patch"
        assert entry["load"]["formula"] and entry["load"]["parameters"]
        # ice at all three hourly records of the 2-h run is 2 h of ice, not 3 (half-hour
        # shares are exact in binary floating point)
        assert min(entry["series"]["concentration"]) >= entry["ice_threshold_concentration"]
        assert entry["hours_with_ice"] == report["scene"]["duration_hours"] == 2.0
    assert report["platforms"][1]["ice_induced_vibration"]["natural_frequency_hz"] == 0.5
    series = report["summary"]
    assert len(series["time"]) == 3 and series["relative_area"][0] == 1.0
    html = (out / "report.html").read_text()
    assert 'src="map.png"' in html and 'src="timeseries.png"' in html and "JZ9-3" in html
    assert (out / "map.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    run = json.loads((out / "run.json").read_text())
    assert run["physics"]["internal_stress"] == {"status": "skipped", "why": 'physics.rheology = "free-drift"'}
    assert run["physics"]["thermodynamics"]["status"] == "ran"
    assert run["physics"]["parameterised_forcing"]["what"], "the atmosphere file has no radiation: it is filled"
    assert set(run["inputs"]) == {str((Path(p)).resolve()) for p in (run["scene"]["ice"]["file"],
                                  run["scene"]["forcing"]["atmosphere"], run["scene"]["forcing"]["tides"])}
    assert run["scene"]["physics"]["ice_strength"] == 1.0e4, "defaults are filled"
    assert run["versions"]["icedrift"]
    # 2 h of free drift in a gentle wind: no particle closes up on another
    pairing = run["particle_pairing"]
    assert pairing["largest_share"] == 0.0 and pairing["largest_share_time"] is None
    assert pairing["closest_pair_m"] > 0.5 * run["seeding"]["spacing_x_m"]
    assert not any("pairing" in w for w in run["warnings"])
    # The layer the kernels ran on: tbb where pyproject pins its wheel (linux x86-64),
    # elsewhere workqueue with the reason recorded.
    if sys.platform == "linux" and platform.machine() == "x86_64":
        assert run["parallel"]["threading_layer"] == "tbb" and run["parallel"]["tbb_fallback_reason"] is None
    else:
        assert run["parallel"]["threading_layer"] == "workqueue" and run["parallel"]["tbb_fallback_reason"]


def test_report_states_the_unit_of_every_series(fast_run):
    out, _, _ = fast_run
    report = json.loads((out / "report.json").read_text())
    units = report["units"]
    assert set(units["summary"]) == set(report["summary"]), "a unit for every summary series, and no other"
    assert set(units["drift"]) == set(report["drift"])
    assert {units["summary"][k] for k in ("mean_u_east", "mean_v_north", "mean_speed", "mean_along_axis")} == {"m s-1"}
    assert units["summary"]["ice_extent_km2"] == "km2" and units["drift"]["net_drift_km"] == "km"


def test_report_html_has_each_platform_figure_of_report_json(fast_run):
    """The page gives what an operator needs to check the risk level: the hours with ice,
    both load formulas with their parameters, and the design load the ratio divides by."""
    out, _, _ = fast_run
    report = json.loads((out / "report.json").read_text())
    html = (out / "report.html").read_text()
    rows = re.findall(r"<tr>(<td>.*?)</tr>", html, flags=re.S)
    assert len(rows) == len(report["platforms"])
    for entry, row in zip(report["platforms"], rows):
        cells = re.findall(r"<td[^>]*>(.*?)</td>", row, flags=re.S)
        assert cells[0] == entry["name"]
        assert cells[3] == f"{entry['hours_with_ice']:.3g}"
        assert cells[8].startswith(f"{entry['load_cross_check']['force_mn']:.3g} MN")
        assert entry["load_cross_check"]["formula"] in cells[8]
        assert cells[9].startswith(f"{entry['design_load_mn']:.3g} MN")
        assert f"h = {entry['design_thickness_m']:.3g} m" in cells[9]
        assert cells[10] == f"{entry['load_ratio']:.3g}"


def test_two_runs_are_bit_identical(scene_dir, fast_run, tmp_path):
    first, _, _ = fast_run
    run_forecast(fast_scene(scene_dir), tmp_path)
    for name in ("fields.nc", "particles.nc"):
        assert_same_nc(first / name, tmp_path / name)
    for name in ("particles.geojson", "ice_edge.geojson", "report.json", "report.html", "map.png", "timeseries.png"):
        assert (first / name).read_bytes() == (tmp_path / name).read_bytes(), name
    assert _run_json_without_timestamps(first / "run.json") == _run_json_without_timestamps(tmp_path / "run.json")


class Crash(RuntimeError):
    pass


def test_restart_from_checkpoint_is_bit_identical(scene_dir, fast_run, tmp_path):
    first, _, _ = fast_run
    scene = fast_scene(scene_dir)

    def crash_after_checkpoint(fraction, message):
        if message.startswith("simulate 1.5"):
            raise Crash("simulated crash")

    with pytest.raises(Crash):
        run_forecast(scene, tmp_path, progress=crash_after_checkpoint)
    assert not any((tmp_path / name).exists() for name in PRODUCTS), "a crashed run leaves no product"
    assert (tmp_path / WORK_DIR / "checkpoint" / "checkpoint.nc").exists()
    result = run_forecast(scene, tmp_path)
    assert result.resumed_from_iteration == 60
    for name in ("fields.nc", "particles.nc"):
        assert_same_nc(first / name, tmp_path / name)
    for name in ("particles.geojson", "ice_edge.geojson", "report.json"):
        assert (first / name).read_bytes() == (tmp_path / name).read_bytes(), name
    assert not (tmp_path / WORK_DIR).exists()


def test_cancel_leaves_nothing(scene_dir, tmp_path):
    count = {"n": 0}

    def cancel():
        count["n"] += 1
        return count["n"] > 30

    with pytest.raises(Cancelled):
        run_forecast(fast_scene(scene_dir), tmp_path, cancel=cancel)
    assert list(tmp_path.iterdir()) == []


def test_forcing_gap_fails_cleanly(scene_dir, tmp_path):
    (tmp_path / "fields.nc").write_bytes(b"stale product of an earlier run")
    with pytest.raises(InputError, match="does not cover the run"):
        run_forecast(load_scene(scene_dir / "scene.toml", ["duration_hours=48"]), tmp_path)
    assert list(tmp_path.iterdir()) == [], "no product, stale or new, survives a failed run"


def test_a_failed_run_removes_the_folders_it_made(scene_dir, tmp_path):
    """A run that fails on bad input into a folder that did not exist leaves no empty run
    folder (nor the parents it made) behind; an existing folder stays."""
    with pytest.raises(InputError, match="does not cover the run"):
        run_forecast(load_scene(scene_dir / "scene.toml", ["duration_hours=48"]), tmp_path / "runs" / "new")
    assert list(tmp_path.iterdir()) == []


def test_a_run_folder_that_cannot_be_made_is_named(scene_dir, tmp_path):
    scene = load_scene(scene_dir / "scene.toml", ["duration_hours=1"])
    (tmp_path / "a-file").write_text("not a folder")
    with pytest.raises(InputError, match=r"a-file: cannot be the run folder: it exists and is not a folder"):
        run_forecast(scene, tmp_path / "a-file")
    with pytest.raises(InputError, match=r"a-file/run: cannot make the run folder: Not a directory"):
        run_forecast(scene, tmp_path / "a-file" / "run")
    assert (tmp_path / "a-file").read_text() == "not a folder"


def test_merged_currents_with_a_tides_file_are_refused(scene_dir, tmp_path):
    """CMEMS's hourly merged surface currents include the tides (FORMATS.md): with a tides
    file as well, the tidal currents would be counted twice."""
    from .readers.product_files import write_cmems_currents

    ocean = write_cmems_currents(tmp_path / "merged.nc", times=START + np.arange(0, 49) * np.timedelta64(3600, "s"))
    with netCDF4.Dataset(ocean, "a") as nc:
        nc.product_id = "cmems_mod_glo_phy_anfc_merged-uv_PT1H-i"
    scene = fast_scene(scene_dir, f"forcing.ocean={ocean}")
    out = tmp_path / "out"
    with pytest.raises(InputError) as refused:
        run_forecast(scene, out)
    message = str(refused.value)
    assert str(ocean) in message and "merged" in message and "forcing.tides" in message
    assert not out.exists() or list(out.iterdir()) == []


def test_a_variable_mapping_reads_files_without_standard_names(scene_dir, tmp_path):
    """FORMATS.md: runs stop on 'missing variables' when a file has neither standard names
    nor known names, and the fix users ask for is a mapping; forcing.variables is one."""
    import shutil

    folder = tmp_path / "inputs"
    shutil.copytree(scene_dir, folder)
    with netCDF4.Dataset(folder / "atmosphere.nc", "a") as nc:
        for old, new in (("u10", "wind_u"), ("v10", "wind_v"), ("t2m", "air_t")):
            nc.renameVariable(old, new)
            nc[new].delncattr("standard_name")
    base = folder / "scene.toml"
    with pytest.raises(InputError, match="missing required variable eastward_wind"):
        run_forecast(load_scene(base, FAST), tmp_path / "refused")
    mapped = FAST + ["forcing.variables.eastward_wind=wind_u", "forcing.variables.northward_wind=wind_v",
                     "forcing.variables.air_temperature=air_t"]
    result = run_forecast(load_scene(base, mapped), tmp_path / "mapped")
    run = json.loads((tmp_path / "mapped" / "run.json").read_text())
    assert "wind_u" in json.dumps(run["provenance"]) and result.summary["particles"] > 0
    # a misspelt name is an error naming it, and an unknown standard name a scene error
    with pytest.raises(InputError, match="table gives 'wind_uu' for eastward_wind, and the file has no variable"):
        run_forecast(load_scene(base, mapped + ["forcing.variables.eastward_wind=wind_uu"]), tmp_path / "typo")
    with pytest.raises(SceneError, match="'eastward_breeze' is not a variable"):
        load_scene(base, FAST + ["forcing.variables.eastward_breeze=wind_u"])


def test_osisaf_without_its_status_flag_is_warned_of(scene_dir, tmp_path):
    """FORMATS.md: land spill-over is severe in Liaodong Bay and only the status flag marks it;
    a subset without the flag runs, but says that it could not be masked."""
    import xarray as xr

    from .readers.product_files import write_osisaf

    path, _, _ = write_osisaf(tmp_path / "osisaf_full.nc")
    with xr.open_dataset(path, decode_cf=False) as ds:
        ds.drop_vars("status_flag").to_netcdf(tmp_path / "osisaf.nc")
    scene = fast_scene(scene_dir, f"ice.file={tmp_path / 'osisaf.nc'}", "ice.default_thickness_m=0.3")
    result = run_forecast(scene, tmp_path / "out")
    said = [w for w in result.warnings if "without its status_flag" in w]
    assert len(said) == 1 and "osisaf.nc" in said[0]
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert any("without its status_flag" in w for w in run["warnings"])


def test_missing_thickness_needs_a_default(scene_dir, tmp_path):
    with netCDF4.Dataset(scene_dir / "ice.nc") as src, netCDF4.Dataset(tmp_path / "conc.nc", "w") as dst:
        for name, dim in src.dimensions.items():
            dst.createDimension(name, len(dim))
        for name in ("latitude", "longitude", "siconc"):
            var = dst.createVariable(name, "f8", src[name].dimensions)
            var.setncatts({k: src[name].getncattr(k) for k in src[name].ncattrs()})
            var[:] = src[name][:]
    with pytest.raises(InputError, match="default_thickness_m"):
        run_forecast(fast_scene(scene_dir, f'ice.file="{tmp_path / "conc.nc"}"'), tmp_path / "out")
    result = run_forecast(fast_scene(scene_dir, f'ice.file="{tmp_path / "conc.nc"}"', "ice.default_thickness_m=0.2",
                                     "duration_hours=1", 'output.products=["particles.nc"]'), tmp_path / "ok")
    assert set(result.products) == {"particles.nc", "run.json"}
    with netCDF4.Dataset(result.products["particles.nc"]) as nc:
        assert np.allclose(nc["thickness"][:, 0], 0.2)


def test_unstable_explicit_method_is_refused(scene_dir, tmp_path):
    scene = load_scene(scene_dir / "scene.toml", ["numerics.rheology_method=explicit", "duration_hours=1"])
    with pytest.raises(UnstableConfiguration, match="explicit"):
        run_forecast(scene, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_platform_on_land_is_refused(scene_dir, tmp_path):
    """A platform placed on land (a swapped or mistyped coordinate) never sees ice, and its
    report would say risk "none": the run is refused naming the platform, and writes nothing.
    121.0 E, 40.95 N is on the Liaodong shore north-west of the bay in GSHHG."""
    scene = load_scene(scene_dir / "scene.toml", ["platforms.1.lon=121.0", "platforms.1.lat=40.95",
                                                  "duration_hours=1"])
    with pytest.raises(SceneError, match=r"key 'platforms\.1': JZ9-3 at 121\.0, 40\.95 lies on land"):
        run_forecast(scene, tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_scene_errors_name_the_key(scene_dir):
    with pytest.raises(SceneError, match="unknown key 'physics.viscosity'"):
        load_scene(scene_dir / "scene.toml", ["physics.viscosity=1"])


def test_restart_carries_the_multi_layer_temperatures(scene_dir, tmp_path):
    """The multi-layer column model keeps layer temperatures between steps: a restart must
    restore them (and the thermodynamic schedule) to stay bit-identical."""
    scene = fast_scene(scene_dir, "numerics.thermodynamics_model=multi-layer", 'output.products=["particles.nc"]')
    run_forecast(scene, tmp_path / "continuous")

    def crash(fraction, message):
        if message.startswith("simulate 1.2"):
            raise Crash("simulated crash")

    with pytest.raises(Crash):
        run_forecast(scene, tmp_path / "restarted", progress=crash)
    result = run_forecast(scene, tmp_path / "restarted")
    assert result.resumed_from_iteration == 60
    assert_same_nc(tmp_path / "continuous" / "particles.nc", tmp_path / "restarted" / "particles.nc")


def write_sloped_ocean(path: Path, slope: float, hours: int = 30) -> None:
    """CMEMS-like still ocean whose surface rises eastward by ``slope`` (m/m)."""
    lon = np.arange(120.5, 123.01, 0.05)
    lat = np.arange(39.5, 41.51, 0.05)
    lon2d, lat2d = np.meshgrid(lon, lat)
    east_m = (lon2d - 121.75) * 111195.0 * np.cos(np.deg2rad(lat2d))
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("time", hours + 1)
        nc.createDimension("latitude", lat.size)
        nc.createDimension("longitude", lon.size)
        t = nc.createVariable("time", "f8", ("time",))
        t.units, t.calendar = "hours since 1999-02-08 00:00:00", "standard"
        t[:] = np.arange(hours + 1)
        for name, values, units in (("latitude", lat, "degrees_north"), ("longitude", lon, "degrees_east")):
            var = nc.createVariable(name, "f8", (name,))
            var.units = units
            var[:] = values
        for name, std, field in (("uo", "eastward_sea_water_velocity", 0.0 * east_m),
                                 ("vo", "northward_sea_water_velocity", 0.0 * east_m),
                                 ("zos", "sea_surface_height_above_geoid", slope * east_m)):
            var = nc.createVariable(name, "f8", ("time", "latitude", "longitude"))
            var.standard_name, var.units = std, "m" if name == "zos" else "m s-1"
            var[:] = np.broadcast_to(field, (hours + 1,) + field.shape)


def test_sea_surface_slope_drives_the_analytic_drift(scene_dir, tmp_path):
    """tilt = "ssh", no wind, still water, no Coriolis: the steady drift balances the slope,
    rho_w C_w |V| V = -rho_i h g grad(ssh), so |V| = sqrt(rho_i h g s / (rho_w C_w)) down the
    slope: 0.02342 m/s for h = 0.35 m and s = 1e-6."""
    slope = 1e-6
    write_sloped_ocean(tmp_path / "ocean.nc", slope)
    write_atmosphere(tmp_path / "calm.nc", wind=(0.0, 0.0))
    scene = load_scene(scene_dir / "scene.toml", [
        "physics.rheology=free-drift", "physics.thermodynamics=false", "physics.coriolis=false",
        "physics.tilt=ssh", f'forcing.ocean="{tmp_path / "ocean.nc"}"', f'forcing.atmosphere="{tmp_path / "calm.nc"}"',
        "duration_hours=8", "output.checkpoint_interval_hours=0",
        'output.products=["report.json"]'])
    scene.forcing.tides = None  # no --set can unset a key: drop the tides file here
    run_forecast(scene, tmp_path / "out")
    series = json.loads((tmp_path / "out" / "report.json").read_text())["summary"]
    expected = np.sqrt(900.0 * 0.35 * 9.81 * slope / (1026.0 * 5.5e-3))
    # spin-up e-folding time M / (rho_w C_w |V|) is about 40 min: after 8 h the approach is
    # complete to 1e-5; the SSH slope is sampled by centred differences (exact for a linear
    # field) and rotated onto the projection (measured error 0.13%), so 1% covers the
    # azimuthal-equidistant scale error away from the centre
    assert series["mean_u_east"][-1] == pytest.approx(-expected, rel=0.01)
    assert abs(series["mean_v_north"][-1]) < 0.01 * expected


def test_wind_drives_the_analytic_free_drift(scene_dir, tmp_path):
    """Uniform wind from the north-east, still water, no Coriolis: the steady free drift is
    down-wind at |V| = sqrt(rho_a C_a / (rho_w C_w)) |U_a| = 1.6626% of the wind (PHYSICS.md
    section 5, case 1), which checks the wind's path from the file through the east/north to
    x/y rotation and back."""
    write_atmosphere(tmp_path / "northeasterly.nc", wind=(-6.0, -8.0))
    scene = load_scene(scene_dir / "scene.toml", [
        "physics.rheology=free-drift", "physics.thermodynamics=false", "physics.coriolis=false",
        f'forcing.atmosphere="{tmp_path / "northeasterly.nc"}"', "duration_hours=2",
        "output.checkpoint_interval_hours=0", 'output.products=["report.json"]'])
    scene.forcing.tides = None  # still water
    run_forecast(scene, tmp_path / "out")
    series = json.loads((tmp_path / "out" / "report.json").read_text())["summary"]
    ratio = np.sqrt(1.3 * 1.2e-3 / (1026.0 * 5.5e-3))
    # spin-up e-folding time about 6 min, so after 2 h the drift is steady to 1e-8; the
    # remaining error is the projection's rotation (measured below 1e-4): 1e-3 relative
    assert series["mean_u_east"][-1] == pytest.approx(-6.0 * ratio, rel=1e-3)
    assert series["mean_v_north"][-1] == pytest.approx(-8.0 * ratio, rel=1e-3)


def test_icedrift_run_command_exit_codes(scene_dir, tmp_path):
    import subprocess
    import sys

    command = [sys.executable, "-m", "service.cli", "run", str(scene_dir / "scene.toml"), "--quiet"]
    bad = subprocess.run(command + ["--out", str(tmp_path / "bad"), "--set", "physics.foo=1"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [f"icedrift: error: {scene_dir / 'scene.toml'}: unknown key 'physics.foo'"]
    ok = subprocess.run(command + ["--out", str(tmp_path / "ok"), "--set", "duration_hours=1", "--set",
                                   "physics.rheology=free-drift", "--set", 'output.products=["report.json"]'],
                        capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert "forecast written to" in ok.stdout and "platform JZ20-2" in ok.stdout
    assert sorted(p.name for p in (tmp_path / "ok").iterdir()) == ["report.json", "run.json"]
    # --out naming a file is bad input: exit 2 and one line naming it (it was exit 1, FileExistsError)
    taken = subprocess.run(command + ["--out", str(tmp_path / "ok" / "run.json")], capture_output=True, text=True,
                           timeout=300)
    assert taken.returncode == 2
    assert taken.stderr.strip().splitlines() == [f"icedrift: error: {tmp_path / 'ok' / 'run.json'}: cannot be the "
                                                 "run folder: it exists and is not a folder"]


def test_iso_times_matches_the_per_record_text(tmp_path):
    """The products decode a file's times at once; the text must be the per-record one
    (whole hours, a half hour and a proleptic-Gregorian axis)."""
    import netCDF4

    from forecast.writers.geojson import iso_time, iso_times

    with netCDF4.Dataset(tmp_path / "t.nc", "w") as nc:
        nc.createDimension("time", None)
        var = nc.createVariable("time", "f8", ("time",))
        var.units, var.calendar = "hours since 1999-02-08 06:00:00", "proleptic_gregorian"
        var[:] = [0.0, 0.5, 1.0, 25.0, 96.0]
        got = iso_times(var)
        assert got == [iso_time(var, k) for k in range(5)]
        assert got[1] == "1999-02-08T06:30:00Z" and got[-1] == "1999-02-12T06:00:00Z"


def _open_files_under(folder: Path) -> list[str]:
    """The files under ``folder`` this process holds open (Linux /proc/self/fd)."""
    held = []
    for fd in Path("/proc/self/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue                          # closed between the listing and the read
        if target.startswith(str(folder)):
            held.append(target)
    return held


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd to list open files")
def test_no_input_file_is_left_open(scene_dir, tmp_path):
    # A service runs many forecasts in one worker process: every input file a run opens is
    # closed when it ends, whether it finished or its inputs were refused, without waiting
    # for the garbage collector (switched off here) and while the caller keeps the error
    # (its traceback holds the frames that opened the files).
    gc.collect()
    gc.disable()
    try:
        run_forecast(fast_scene(scene_dir, "duration_hours=1"), tmp_path / "ok")
        assert _open_files_under(scene_dir) == []
        with pytest.raises(InputError, match="does not cover the run") as refused:
            run_forecast(load_scene(scene_dir / "scene.toml", ["duration_hours=48"]), tmp_path / "gap")
        assert _open_files_under(scene_dir) == [], refused.value
    finally:
        gc.enable()
