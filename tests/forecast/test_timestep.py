"""The adaptive dynamics step and the coarsened thermodynamics (forecast.timestep): each
triggers where its criterion allows, is recorded for run.json with its reason and
counts, keeps output times and the mass budget, and does not trigger where the forcing
changes fast, the CFL number is high or the column fluxes are not negligible."""
from __future__ import annotations

import json
from pathlib import Path

import netCDF4
import numpy as np
import pytest

from forecast.errors import SceneError
from forecast.pipeline import ingest, run_forecast, seed
from forecast.scene import load_scene
from forecast.simulation import Bookkeeping, Simulation, build_model
from forecast.timestep import ADAPTIVE, THERMO, AdaptiveSteps, ThermoCoarsening, attach, starts_at_multiple

from .test_pipeline import write_scene_folder

RUN = ["duration_hours=2", "output.checkpoint_interval_hours=0", 'output.products=["particles.nc", "fields.nc"]']
ADAPT = ["numerics.dt_max_factor=10", "numerics.thermo_max_coarsening=6"]
FIXED = ["numerics.dt_max_factor=1", "numerics.thermo_max_coarsening=1"]


@pytest.fixture(scope="module")
def inputs_dir(tmp_path_factory) -> Path:
    return write_scene_folder(tmp_path_factory.mktemp("timestep"))


@pytest.fixture(scope="module")
def runs(inputs_dir, tmp_path_factory):
    """The test scene (viscous-plastic, thermodynamics, M2 tide, steady wind) over 2 h at
    fixed dt 60 s and adaptive."""
    out = tmp_path_factory.mktemp("runs")
    for name, sets in (("fixed", FIXED), ("adaptive", ADAPT)):
        run_forecast(load_scene(inputs_dir / "scene.toml", RUN + sets), out / name)
    return out


def _skips(folder: Path) -> dict:
    return json.loads((folder / "run.json").read_text())["bookkeeping"]["skips"]


def test_adaptive_steps_trigger_and_are_recorded(runs):
    skips = _skips(runs / "adaptive")
    rec = skips[ADAPTIVE]
    assert rec["status"] == "applied" and rec["largest_factor"] > 1
    assert "numerics.dt_max_factor = 10" in rec["reason"]
    # every base step of the 2 h is covered exactly once, in fewer dynamics steps
    assert rec["base_steps"] == 120 == sum(int(k) * n for k, n in rec["factor_counts"].items())
    assert rec["steps"] < 120 and sum(rec["limited_by"].values()) == rec["steps"]
    assert rec["largest_factor"] <= 10
    fixed = _skips(runs / "fixed")
    assert ADAPTIVE not in fixed and THERMO not in fixed   # factors of 1: nothing attached
    # the forcing is sampled once per stretch between thermodynamic times (600 s: 12 in 2 h),
    # not once per step
    assert 0 < rec["forcing_evaluations"] <= 12 < rec["steps"]


def test_adaptive_run_keeps_output_times_and_stays_close(runs):
    with netCDF4.Dataset(runs / "fixed" / "particles.nc") as a, netCDF4.Dataset(runs / "adaptive" / "particles.nc") as b:
        np.testing.assert_array_equal(a["time"][:], b["time"][:])
        lat_a, lat_b = np.ma.filled(a["lat"][:], np.nan), np.ma.filled(b["lat"][:], np.nan)
        lon_a, lon_b = np.ma.filled(a["lon"][:], np.nan), np.ma.filled(b["lon"][:], np.nan)
    km = np.hypot((lat_b - lat_a) * 111.2, (lon_b - lon_a) * 111.2 * np.cos(np.radians(40.6)))
    # 0.2 km: a tenth of the 2 km particle spacing after 2 h of a 0.4 m/s tide (about 3 km of drift)
    assert np.nanmax(km) < 0.2


def test_thermodynamics_coarsening_triggers_and_keeps_mass(runs):
    rec = _skips(runs / "adaptive")[THERMO]
    assert rec["status"] == "applied" and rec["deferred"] > 0
    # every 600 s of the 2 h is integrated: 12 intervals, each either run or deferred
    assert rec["column_steps"] + rec["deferred"] == 12 and rec["longest_step_s"] > 600.0
    with netCDF4.Dataset(runs / "fixed" / "fields.nc") as a, netCDF4.Dataset(runs / "adaptive" / "fields.nc") as b:
        vol_a = np.nansum(np.ma.filled(a["sivol"][:], np.nan), axis=(1, 2))
        vol_b = np.nansum(np.ma.filled(b["sivol"][:], np.nan), axis=(1, 2))
    # the deferred time is integrated, not dropped: the ice volume at every output time
    # agrees to 0.5 % (the growth over 2 h is about 1 %; gridding moves with the drift)
    np.testing.assert_allclose(vol_b, vol_a, rtol=5e-3)


def _model(folder, *sets):
    scene = load_scene(folder / "scene.toml", RUN + list(sets))
    inputs = ingest(scene)
    state, _ = seed(scene, inputs)
    model = build_model(scene, inputs, state)
    simulation = Simulation(model, scene.numerics.dt_dynamics, 120, [])
    attach(scene, model, simulation)
    return model, simulation


def test_high_cfl_keeps_the_base_step(inputs_dir):
    model, simulation = _model(inputs_dir, *ADAPT)
    stepper = simulation.time_stepper
    assert stepper.choose(model, 0, 10) == 1            # the first step: no deformation rate yet
    assert model.book.skips[ADAPTIVE]["limited_by"]["deformation"] == 1
    model.book.skips[ADAPTIVE]["deformation_rate_per_s"] = 0.0   # as if the ice had not deformed
    model.book.skips[ADAPTIVE]["last_factor"] = 8       # as if the run had reached k = 8
    quiet = stepper.choose(model, 0, 10)
    assert quiet > 1
    alive = model.state.alive
    # 3 m/s: 180 m per base step, against l of about 2 km; 0.25 l allows fewer than 3 steps
    model.state.u[alive] = 3.0
    fast = stepper.choose(model, 0, 10)
    limit = 0.25 * np.min(model.state.smoothing_length[alive]) / (3.0 * 60.0)
    assert fast == max(1, int(np.floor(limit))) < quiet
    assert model.book.skips[ADAPTIVE]["limited_by"]["cfl"] == 1


def test_fast_changing_wind_keeps_the_base_step(runs, tmp_path):
    """A wind that reverses between +-20 m/s every hour changes the free-drift velocity by
    about 0.03 of itself per minute: k stays at 1 or 2 for eps 0.05."""
    folder = write_scene_folder(tmp_path)
    lon = np.arange(120.0, 123.01, 0.25)
    lat = np.arange(39.0, 42.01, 0.25)
    with netCDF4.Dataset(folder / "atmosphere.nc", "w") as nc:
        nc.createDimension("time", 31)
        nc.createDimension("latitude", lat.size)
        nc.createDimension("longitude", lon.size)
        t = nc.createVariable("time", "f8", ("time",))
        t.units, t.calendar = "hours since 1999-02-08 00:00:00", "standard"
        t[:] = np.arange(31)
        for name, values, units in (("latitude", lat, "degrees_north"), ("longitude", lon, "degrees_east")):
            var = nc.createVariable(name, "f8", (name,))
            var.units = units
            var[:] = values
        sign = np.where(np.arange(31) % 2 == 0, 1.0, -1.0)[:, None, None]
        for name, std, units, value in (("u10", "eastward_wind", "m s-1", 20.0 * sign),
                                        ("v10", "northward_wind", "m s-1", 0.0 * sign),
                                        ("t2m", "air_temperature", "K", 267.15 + 0.0 * sign)):
            var = nc.createVariable(name, "f4", ("time", "latitude", "longitude"))
            var.standard_name, var.units = std, units
            var[:] = np.broadcast_to(value, (31, lat.size, lon.size)).astype(np.float32)
    run_forecast(load_scene(folder / "scene.toml", RUN + ADAPT + ['output.products=["report.json"]']),
                 tmp_path / "out")
    rec = _skips(tmp_path / "out")[ADAPTIVE]
    assert rec["largest_factor"] <= 2
    assert rec["limited_by"]["forcing"] > rec["steps"] // 2
    steady = _skips(runs / "adaptive")[ADAPTIVE]   # the same scene under its steady wind
    assert rec["steps"] > steady["steps"] and steady["largest_factor"] > 2


def test_large_column_changes_are_not_deferred(inputs_dir, tmp_path):
    """With a bound below the column's relative thickness change per step nothing is deferred."""
    run_forecast(load_scene(inputs_dir / "scene.toml", RUN + ADAPT + ["numerics.thermo_thickness_change=1e-7",
                                                                     'output.products=["report.json"]']),
                 tmp_path / "out")
    rec = _skips(tmp_path / "out")[THERMO]
    assert rec["status"] == "not applied" and rec["deferred"] == 0 and rec["column_steps"] == 12
    assert rec["largest_thickness_rate_per_s"] * 600.0 > 1e-7


def test_coarsening_decision_follows_the_rates():
    book = Bookkeeping()
    coarse = ThermoCoarsening(4, 0.002, 0.5, 600.0)
    book.skips[THERMO] = coarse.describe()
    assert coarse.interval(book, must_run=False) == 600.0       # no rates yet: runs
    h = np.array([0.3, 0.5])
    coarse.measured(book, 600.0, h, h * (1 + 1e-4), np.array([-5.0, -6.0]), np.array([-5.01, -6.0]))
    assert coarse.interval(book, must_run=False) == 0.0         # 1e-4 per 600 s: deferred
    assert coarse.interval(book, must_run=False) == 0.0
    assert coarse.interval(book, must_run=False) == 0.0
    assert coarse.interval(book, must_run=False) == 2400.0      # the cap of 4 x 600 s: runs all of it
    assert coarse.interval(book, must_run=True) == 600.0
    coarse.measured(book, 600.0, h, h * (1 + 0.0015), np.array([-5.0, -6.0]), np.array([-5.0, -6.0]))
    assert coarse.interval(book, must_run=False) == 600.0       # 0.0015 per step: two steps exceed 0.002
    coarse.measured(book, 600.0, h, h, np.array([np.nan, -6.0]), np.array([-5.0, -6.0]))
    assert coarse.interval(book, must_run=False) == 600.0       # a column seen for the first time: runs


def test_unconverged_mevp_lowers_the_ceiling():
    book = Bookkeeping()
    stepper = AdaptiveSteps(16, 0.25, 0.05, 0.0, 60.0)
    book.skips[ADAPTIVE] = stepper.describe()
    stepper.after(book, 8, 4)        # a step of 8 that the splitter redid as 4 substeps
    assert book.skips[ADAPTIVE]["ceiling"] == 2
    stepper.after(book, 2, 1)
    stepper.after(book, 2, 1)
    assert book.skips[ADAPTIVE]["ceiling"] == 8
    again = Bookkeeping.from_dict(json.loads(json.dumps(book.as_dict())))
    assert again.skips[ADAPTIVE]["ceiling"] == 8 and again.skips[ADAPTIVE]["factor_counts"] == {"8": 1, "2": 2}


@pytest.mark.parametrize("sets, key", [
    (["numerics.dt_max_factor=0"], "numerics.dt_max_factor"),
    (["numerics.dt_max_factor=61"], "numerics.dt_max_factor"),
    (["numerics.dt_dynamics=600", "numerics.dt_max_factor=10"], "numerics.dt_max_factor"),
    (["numerics.dt_cfl=0.6"], "numerics.dt_cfl"),
    (["numerics.dt_forcing_change=0"], "numerics.dt_forcing_change"),
    (["numerics.thermo_max_coarsening=0"], "numerics.thermo_max_coarsening"),
    (["numerics.thermo_thickness_change=-1"], "numerics.thermo_thickness_change"),
])
def test_bad_settings_name_the_key(inputs_dir, sets, key):
    with pytest.raises(SceneError, match=key.replace(".", r"\.")):
        load_scene(inputs_dir / "scene.toml", sets)


def test_restart_with_adaptive_steps_is_bit_identical(inputs_dir, runs, tmp_path):
    """Checkpoints carry the controller's and the coarsening's state (the 1 h checkpoints
    fall on output times, so the steps are those of the run without checkpoints)."""
    scene = load_scene(inputs_dir / "scene.toml", RUN + ADAPT + ["output.checkpoint_interval_hours=1"])

    class Crash(RuntimeError):
        pass

    def crash(fraction, message):
        if message.startswith("simulate 1.5"):
            raise Crash("simulated crash")

    with pytest.raises(Crash):
        run_forecast(scene, tmp_path, progress=crash)
    result = run_forecast(scene, tmp_path)
    assert result.resumed_from_iteration == 60
    with netCDF4.Dataset(runs / "adaptive" / "particles.nc") as a, netCDF4.Dataset(tmp_path / "particles.nc") as b:
        assert set(a.variables) == set(b.variables)
        for name in a.variables:
            np.testing.assert_array_equal(a[name][:], b[name][:])


def test_fast_deformation_keeps_the_base_step(inputs_dir):
    """A step whose particles changed concentration by 1 % bounds the next step to
    eps_D / (0.01 / k' dt_0) base steps."""
    model, simulation = _model(inputs_dir, *ADAPT)
    stepper = simulation.time_stepper
    model.book.skips[ADAPTIVE]["last_factor"] = 8
    a = model.state.concentration[model.state.alive]
    h = model.state.floe_thickness[model.state.alive]
    stepper.after(model.book, 2, 1, (a, h), (a * 1.01, h))
    rate = model.book.skips[ADAPTIVE]["deformation_rate_per_s"]
    # |1.01 a - a| / a loses ~1e-14 relative to cancellation: approx's default rel 1e-6 absorbs it
    assert rate == pytest.approx(0.01 / 120.0)
    model.book.skips[ADAPTIVE]["last_factor"] = 8
    assert simulation.time_stepper.choose(model, 0, 10) == 1      # 0.002 / (0.01 / 2) < 1 base step
    assert model.book.skips[ADAPTIVE]["limited_by"]["deformation"] == 1


def test_default_factor_is_capped_at_an_hour(inputs_dir):
    """The default factor (10) applies to any dt_dynamics: capped at 3600 s, not refused."""
    scene = load_scene(inputs_dir / "scene.toml", ["numerics.dt_dynamics=900", "numerics.dt_thermodynamics=1800"])
    assert scene.numerics.dt_max_factor == 10 and scene.numerics.step_factor_cap() == 4   # 3600 s / 900 s
    assert load_scene(inputs_dir / "scene.toml").numerics.step_factor_cap() == 10


def test_a_long_step_is_due_when_one_of_its_base_iterations_is_a_multiple():
    """The stress-bound re-check and the rotation refresh run in a step of k base steps
    when one of the base iterations it starts from is a multiple of their period."""
    for every in range(1, 7):
        for iteration in range(0, 30):
            for steps in range(1, 12):
                expected = any(i % every == 0 for i in range(iteration, iteration + steps))
                assert starts_at_multiple(iteration, steps, every) == expected
