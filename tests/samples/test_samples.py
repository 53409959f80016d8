"""The sample scenes: the generator runs, its files are in the product layouts the
readers handle, the committed files are what it makes, and they seed as documented."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import xarray as xr

from forecast import coast
from forecast.projection import LocalProjection
from forecast.readers import open_reader
from forecast.scene import load_scene
from forecast.seeding import seed_particles

SAMPLES = Path(__file__).resolve().parents[2] / "samples"


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("samples")
    subprocess.run([sys.executable, str(SAMPLES / "make_samples.py"), "liaodong_1999", "bohai_storm", "--out",
                    str(out)], check=True, capture_output=True, text=True, timeout=300)
    return out


@pytest.mark.parametrize("name", ["liaodong_1999", "bohai_storm"])
def test_committed_samples_are_what_the_generator_makes(generated, name):
    for path in sorted((SAMPLES / name).glob("*.nc")):
        with xr.open_dataset(path) as committed, xr.open_dataset(generated / name / path.name) as fresh:
            xr.testing.assert_identical(committed, fresh)
    assert (SAMPLES / name / "scene.toml").read_text() == (generated / name / "scene.toml").read_text()


@pytest.mark.parametrize("name", ["liaodong_1999", "bohai_storm"])
def test_files_say_they_are_synthetic(name):
    for path in sorted((SAMPLES / name).glob("*.nc")):
        with netCDF4.Dataset(path) as ds:
            assert "synthetic" in ds.source, path.name


def test_seed_atmosphere_is_the_era5_new_cds_layout():
    with netCDF4.Dataset(SAMPLES / "liaodong_1999" / "atmosphere.nc") as ds:
        assert ds["valid_time"].dtype == np.int64 and ds["valid_time"].units == "seconds since 1970-01-01"
        assert np.all(np.diff(ds["latitude"][:]) < 0)
        assert "number" in ds.variables and "expver" in ds.variables
        assert ds["u10"].dtype == np.float32 and ds["u10"].standard_name == "unknown"
        assert ds["ssrd"].units == "J m**-2"
    reader = open_reader(SAMPLES / "liaodong_1999" / "atmosphere.nc", "atmosphere", (120.9, 39.9, 122.5, 41.0))
    assert {"eastward_wind", "northward_wind", "air_temperature"} <= set(reader.variables)


def test_storm_atmosphere_is_the_era5_legacy_packed_layout():
    with netCDF4.Dataset(SAMPLES / "bohai_storm" / "atmosphere.nc") as ds:
        ds.set_auto_maskandscale(False)
        assert ds["u10"].dtype == np.int16 and hasattr(ds["u10"], "scale_factor")
        assert ds["time"].dtype == np.int32 and ds["time"].units.startswith("hours since 1900-01-01")
    with xr.open_dataset(SAMPLES / "bohai_storm" / "atmosphere.nc") as ds:
        speed = np.hypot(ds["u10"], ds["v10"])
        assert 10.0 <= float(speed.max()) <= 20.0          # a cold surge: 10-20 m/s
        assert float(ds["v10"].mean()) < -5.0               # northerly


def test_tides_layout():
    with xr.open_dataset(SAMPLES / "liaodong_1999" / "tides.nc") as ds:
        assert ds["u_amplitude"].dims == ("constituent", "lat", "lon")
        assert [str(c) for c in ds["constituent"].values] == ["m2", "s2", "k1", "o1"]
        m2 = ds.sel(constituent="m2") if "constituent" in ds.coords else ds.isel(constituent=0)
        # M2 peak current: 0.36-0.70 m/s in the eastern bay (seed); near-rectilinear, so
        # the major axis is the vector sum of the in-phase components
        peak = np.sqrt(m2["u_amplitude"] ** 2 + m2["v_amplitude"] ** 2)
        assert 0.36 - 0.01 <= float(peak.min()) and float(peak.max()) <= 0.70 * 1.01 + 0.01


def test_seed_scene_loads_and_seeds_49_particles():
    scene = load_scene(SAMPLES / "liaodong_1999" / "scene.toml")
    assert scene.name == "liaodong-1999" and scene.duration_hours == 96
    assert scene.numerics.dt_dynamics == 300.0 and scene.numerics.dt_thermodynamics == 600.0
    assert {p.name for p in scene.platforms} == {"JZ9-3", "JZ20-2"}
    bbox = tuple(scene.domain.bbox)
    projection = LocalProjection.for_bbox(bbox)
    land = coast.land_raster(bbox, projection)
    reader = open_reader(scene.ice.file, "ice", bbox, None, required=["sea_ice_area_fraction"])
    grid = reader.grid(np.datetime64("1999-02-08T06:00"))
    concentration = np.where(grid.valid, grid.concentration, np.nan)
    state, report = seed_particles(grid.lon2d, grid.lat2d, concentration, grid.thickness, bbox, None,
                                   scene.ice.min_concentration, land, projection, spacing_deg=scene.ice.spacing_deg)
    assert state.n == 49                                             # seed: 7 x 7 = 49
    # rafted, near-compact ice (seed): 49 cells of 3.75 km2 at concentration 0.95 = 175 km2
    # (the seed's "about 100 km2" cannot be met by compact ice in its 7 x 7 box, docs/samples.md);
    # 2 % allows for the cells' area varying by 0.1 % per 0.02 degrees of latitude and
    # the seeding's land mask at the cell scale
    assert report.ice_area_m2 == pytest.approx(49 * 3.75e6 * 0.95, rel=0.02)
    assert report.mean_floe_thickness_m == pytest.approx(0.35, abs=0.01)   # seed: mean 35 cm
    assert abs(report.volume_relative_difference) < 1e-3
    jz93 = next(p for p in scene.platforms if p.name == "JZ9-3")
    jz202 = next(p for p in scene.platforms if p.name == "JZ20-2")
    assert 121.75 < jz93.lon < 121.89 and 40.55 < jz93.lat < 40.69      # inside the patch
    assert jz202.lat < 40.55                                             # south of the patch


def test_storm_seeds_at_least_50000_particles_at_1_km():
    path = SAMPLES / "bohai_storm" / "ice.nc"
    bbox = (117.5, 37.0, 122.5, 41.0)
    with xr.open_dataset(path) as ds:
        lon2d, lat2d = np.meshgrid(ds["longitude"].values, ds["latitude"].values)
        concentration = ds["siconc"].isel(time=0).values.astype(float)
        thickness = ds["sithick"].isel(time=0).values.astype(float)
    projection = LocalProjection.for_bbox(bbox)
    land = coast.land_raster(bbox, projection)
    state, report = seed_particles(lon2d, lat2d, concentration, thickness, bbox, 1000.0, 0.15, land, projection,
                                   source=str(path))
    assert state.n >= 50_000
    assert not coast.is_land(land, state.x, state.y).any()
    assert abs(report.volume_relative_difference) < 0.01
    _, lat = projection.inverse(state.x, state.y)
    assert np.median(lat) > 39.0                                        # ice along the northern coasts


def test_seed_m2_currents_are_near_rectilinear_along_the_bay_axis():
    """Trace the M2 current vector over one period from the file's constants: the major
    axis must lie 30 degrees east of north (NE-SW) with minor/major 0.1, as built."""
    with xr.open_dataset(SAMPLES / "liaodong_1999" / "tides.nc") as ds:
        m2 = ds.isel(constituent=0)
        point = dict(lat=np.argmin(np.abs(ds["lat"].values - 40.6)), lon=np.argmin(np.abs(ds["lon"].values - 121.8)))
        ua, up, va, vp = (float(m2[name].isel(**point)) for name in ("u_amplitude", "u_phase", "v_amplitude",
                                                                     "v_phase"))
    phase = np.linspace(0.0, 2.0 * np.pi, 3601)
    u = ua * np.cos(phase - np.radians(up))
    v = va * np.cos(phase - np.radians(vp))
    speed = np.hypot(u, v)
    k = np.argmax(speed)
    azimuth = np.degrees(np.arctan2(u[k], v[k])) % 180.0
    # 0.1-degree phase sampling resolves the axis to better than 0.1 degree
    assert azimuth == pytest.approx(30.0, abs=0.2)
    assert speed.min() / speed.max() == pytest.approx(0.10, abs=0.005)
    # 121.8E: 0.36 + 0.34 * 0.8 = 0.632 m/s
    assert speed.max() == pytest.approx(0.632, rel=0.01)


def test_bohai_atmosphere_reads_back_complete_for_a_96_hour_run():
    with netCDF4.Dataset(SAMPLES / "bohai_storm" / "atmosphere.nc") as ds:
        hours = ds["time"][:].astype(np.int64)          # hours since 1900-01-01
        start = (np.datetime64("2010-01-21T00", "h") - np.datetime64("1900-01-01T00", "h")).astype(np.int64)
        assert hours.min() <= start - 6 and hours.max() >= start + 96 + 6
        for name in ("u10", "v10", "t2m", "d2m", "tcc", "ssrd", "strd"):
            # no packed value is the fill value: the night-time zeros of ssrd (the field's minimum)
            # once packed to -32767 and read back as missing, stopping every run at +11 h
            assert np.ma.count_masked(ds[name][:]) == 0, name
