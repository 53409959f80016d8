"""The forecast pipeline: ingest, seed, simulate, write products (shared CONTRACT.md).

``run_forecast(scene, out_dir)`` runs one forecast into ``out_dir``:

1. ingest: open the readers (cropped to the box and the run's window), check that the
   forcing covers the run, build the land raster and the water geometry;
2. seed: particles from the ice grid (forecast.seeding);
3. simulate: the dynamics and thermodynamics (forecast.simulation), with fields.nc,
   particles.nc and checkpoints written on their schedules;
4. products: GeoJSON, platform risk, report.json/html with figures, run.json.

Everything is written inside ``out_dir/.work`` and renamed into ``out_dir`` only when
the whole run has succeeded, run.json last; a failed run leaves no product that looks
complete. A bad input or an unstable configuration raises a UserError subclass and
removes the partial work, and the run folder if the run made it; ``cancel()`` returning
True raises Cancelled, likewise. An ``out_dir`` that is a file or cannot be made is an
InputError naming it. Any other failure keeps the latest checkpoint, and the next run
of the same scene into the same folder resumes from it (bit-identical to an
uninterrupted run).
"""
from __future__ import annotations

import shutil
import time as wallclock
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from forecast.errors import Cancelled, InputError, SceneError, UserError
from forecast.products import FIGURES, PRODUCTS, WORK_DIR, make_run_folder, remove_made_folders
from forecast.scene import Scene, scene_digest, steps
from forecast.simulation import Simulation, build_model
from forecast.timestep import attach as attach_time_steps
from forecast.writers.base import time_interval
from forecast.writers.checkpoint import CheckpointWriter, load_checkpoint, restore_streams
from forecast.writers.fields import FieldsWriter
from forecast.writers.sph_interpolation import OutputGrid
from forecast.writers.trajectories import TrajectoryWriter

CHECKPOINT_DIR = "checkpoint"
#: share of the progress bar given to each stage (ingest+seed, simulate, products)
STAGES = (0.05, 0.90, 0.05)


WIND = ["eastward_wind", "northward_wind"]
WATER = ["eastward_sea_water_velocity", "northward_sea_water_velocity"]
SSH = "sea_surface_height_above_geoid"
THERMO_OPTIONAL = ["dew_point_temperature", "specific_humidity", "surface_downwelling_shortwave_flux_in_air",
                   "surface_downwelling_longwave_flux_in_air", "cloud_area_fraction"]


@dataclass
class Inputs:
    """What ingest found: readers behind the environment, the ice grid, the coast."""

    projection: object
    environment: object
    ice_grid: object
    thickness_source: str
    land: object
    water_geometry: object
    open_boundary: tuple[float, float, float, float]
    thermo_variables: tuple[str, ...]
    provenance: dict[str, str] = field(default_factory=dict)  # the ice; the environment records the forcing
    warnings: list[str] = field(default_factory=list)          # what ingest noticed, for run.json and the CLI


def _check_mapped(reader, mapping: dict[str, str], asked, key: str, path: str) -> None:
    """Each variable the scene's ``key`` table names for a standard name this reader was
    asked for must be in the file: a misspelt name is an error, not a variable left out."""
    for standard_name, var_name in mapping.items():
        if standard_name in asked and standard_name not in reader.variables:
            raise InputError(path, f"{key} gives '{var_name}' for {standard_name}, and the file has no "
                             f"variable of that name", variable=var_name)


def _check_platforms_on_water(scene: Scene, water) -> None:
    """A platform whose position lies on land never sees ice: its report would say risk
    "none" for a misplaced coordinate. Refuse it, naming the platform (a point on the
    coastline itself counts as water)."""
    import shapely

    for index, platform in enumerate(scene.platforms):
        if not shapely.covers(water, shapely.Point(platform.lon, platform.lat)):
            raise SceneError(f"platforms.{index}", f"{platform.name} at {platform.lon}, {platform.lat} lies on "
                             f"land in the coastline of domain.land = {scene.domain.land!r}; a platform must "
                             "stand in water")


def ingest(scene: Scene) -> Inputs:
    """Open and check every input of ``scene``."""
    from forecast import coast
    from forecast.environment import Environment
    from forecast.projection import LocalProjection
    from forecast.readers import open_reader

    bbox = tuple(scene.domain.bbox)
    t0, t1 = _datetime64(scene.start), _datetime64(scene.end)
    projection = LocalProjection.for_bbox(bbox)
    with ExitStack() as ice_files:               # read at once: closed when the grid is read
        ice_map = scene.ice.variables or None
        ice_reader = ice_files.enter_context(
            open_reader(scene.ice.file, "ice", bbox, (t0, t0), required=["sea_ice_area_fraction"], mapping=ice_map))
        # the thickness is looked for in the ice file only when no thickness file is given
        _check_mapped(ice_reader, scene.ice.variables,
                      ("sea_ice_area_fraction",) + (("sea_ice_thickness",) if scene.ice.thickness_file is None else ()),
                      "ice.variables", scene.ice.file)
        grid = ice_reader.grid(t0)
        ingest_warnings = []
        if getattr(ice_reader, "layout", None) == "osisaf" and getattr(ice_reader, "flag_name", None) is None:
            # FORMATS.md: land spill-over is severe in Liaodong Bay; only the flag marks it
            ingest_warnings.append(f"{scene.ice.file} is OSI SAF concentration without its status_flag: coastal "
                                   "cells with passive-microwave land spill-over cannot be masked and may "
                                   "seed ice that is not there; give the file with status_flag")
        thickness_source = f"{scene.ice.file}"
        if scene.ice.thickness_file is not None:
            thick_reader = ice_files.enter_context(
                open_reader(scene.ice.thickness_file, "ice", bbox, (t0, t0),
                            variables=["sea_ice_thickness"], required=["sea_ice_thickness"], mapping=ice_map))
            sampled = thick_reader.get(["sea_ice_thickness"], t0, grid.lon2d, grid.lat2d)["sea_ice_thickness"]
            grid.thickness = np.asarray(sampled, float)
            thickness_source = f"{scene.ice.thickness_file}"
    if grid.thickness is None:
        if scene.ice.default_thickness_m is None:
            raise InputError(scene.ice.file, "no sea_ice_thickness in the ice file; give ice.thickness_file "
                             "or ice.default_thickness_m", variable="sea_ice_thickness")
        thickness_source = f"ice.default_thickness_m = {scene.ice.default_thickness_m} m"
    elif scene.ice.default_thickness_m is not None:
        thickness_source += f" (ice.default_thickness_m = {scene.ice.default_thickness_m} m where it has none)"

    thermo_vars: tuple[str, ...] = ()
    atmosphere_required = list(WIND)
    if scene.physics.thermodynamics:
        atmosphere_required.append("air_temperature")
    with ExitStack() as forcing_files:           # closed here only if ingest fails
        forcing_map = scene.forcing.variables or None
        atmosphere_asked = atmosphere_required + (THERMO_OPTIONAL if scene.physics.thermodynamics else [])
        atmosphere = forcing_files.enter_context(open_reader(
            scene.forcing.atmosphere, "atmosphere", bbox, (t0, t1),
            variables=atmosphere_asked, required=atmosphere_required, mapping=forcing_map))
        _check_mapped(atmosphere, scene.forcing.variables, atmosphere_asked, "forcing.variables",
                      scene.forcing.atmosphere)
        if scene.physics.thermodynamics:
            thermo_vars = tuple(v for v in THERMO_OPTIONAL if v in atmosphere.variables)
        readers = {"atmosphere": atmosphere}
        if scene.forcing.ocean is not None:
            ocean_required = WATER + ([SSH] if scene.physics.tilt == "ssh" else [])
            readers["ocean"] = forcing_files.enter_context(
                open_reader(scene.forcing.ocean, "ocean", bbox, (t0, t1), required=ocean_required,
                            mapping=forcing_map))
            _check_mapped(readers["ocean"], scene.forcing.variables, ocean_required, "forcing.variables",
                          scene.forcing.ocean)
        elif scene.physics.tilt == "ssh":
            raise SceneError("physics.tilt", 'tilt = "ssh" needs forcing.ocean with sea_surface_height_above_geoid')
        if scene.forcing.tides is not None:
            if "ocean" in readers and readers["ocean"].tides_included:
                raise InputError(scene.forcing.ocean, f"{readers['ocean'].tides_included}, so forcing.tides would "
                                 "add them a second time: leave out forcing.tides, or give currents without tides")
            readers["tides"] = forcing_files.enter_context(open_reader(scene.forcing.tides, "tides", bbox))
        environment = Environment(readers)
        environment.require(atmosphere_required + (WATER if len(readers) > 1 else []), t0, t1)
        land = coast.land_raster(bbox, projection, scene.domain.land, scene.domain.land_cell_m)
        water = coast.water_geometry(bbox, scene.domain.land)
        _check_platforms_on_water(scene, water)
        forcing_files.pop_all()                  # kept open: the environment reads them as the run goes
    provenance = {"sea_ice_area_fraction": grid.source, "sea_ice_thickness": thickness_source}
    return Inputs(projection, environment, grid, thickness_source, land, water, projection.box_extent(bbox, 50),
                  thermo_vars, provenance, ingest_warnings)


def seed(scene: Scene, inputs: Inputs):
    """Particles from the ice grid at the scene's spacing, on water, in the box."""
    from forecast.seeding import seed_particles

    grid = inputs.ice_grid
    concentration = np.where(grid.valid, grid.concentration, np.nan)
    spacing_m = scene.ice.spacing_metres if scene.ice.spacing_deg is None else None
    return seed_particles(grid.lon2d, grid.lat2d, concentration, grid.thickness, tuple(scene.domain.bbox),
                          spacing_m, scene.ice.min_concentration, inputs.land, inputs.projection,
                          ice_density=scene.physics.ice_density, default_thickness_m=scene.ice.default_thickness_m,
                          u_east=grid.u_ice, v_north=grid.v_ice, source=str(scene.ice.file),
                          spacing_deg=scene.ice.spacing_deg, warnings=list(inputs.warnings))


@dataclass
class RunResult:
    """What a finished run produced."""

    out_dir: Path
    products: dict[str, Path]
    summary: dict
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    resumed_from_iteration: int | None = None


class _Progress:
    """Maps stage progress onto 0..1 and calls the caller's callback (throttled)."""

    def __init__(self, callback, cancel):
        self.callback = callback
        self.cancel = cancel
        self._last = -1.0

    def report(self, fraction: float, message: str, force: bool = False) -> None:
        if self.callback is not None and (force or fraction - self._last >= 0.002):
            self._last = fraction
            self.callback(min(max(fraction, 0.0), 1.0), message)

    def check_cancel(self, where: str) -> None:
        if self.cancel is not None and self.cancel():
            raise Cancelled(f"cancelled during {where}")


def _datetime64(value) -> np.datetime64:
    return np.datetime64(value.replace(tzinfo=None), "ms")


def _water_mask(land):
    """water_at(lon2d, lat2d) for the output grid from the land raster (outside: water)."""

    def water_at(x2d, y2d):
        i = np.floor((x2d - land.x0) / land.dx).astype(np.int64)
        j = np.floor((y2d - land.y0) / land.dy).astype(np.int64)
        ny, nx = land.land.shape
        inside = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
        water = np.ones(x2d.shape, bool)
        water[inside] = land.land[j[inside], i[inside]] == 0
        return water

    return water_at


def _global_attributes(scene: Scene, digest: str, kind: str) -> dict:
    from forecast.report.runinfo import software_versions
    from forecast.scene import canonical_json

    lon_min, lat_min, lon_max, lat_max = scene.domain.bbox
    version = software_versions()["icedrift"]
    return {
        "Conventions": "CF-1.8, ACDD-1.3",
        "title": f"icedrift sea-ice drift forecast {scene.name} ({kind})",
        "summary": "Lagrangian SPH sea-ice drift forecast with viscous-plastic rheology and thermodynamics "
                   "(Ji and Yue 2001).",
        "keywords": "sea ice, drift, forecast, SPH, viscous-plastic",
        "standard_name_vocabulary": "CF Standard Name Table v84",
        "source": f"icedrift {version}",
        "history": f"created by icedrift {version} from scene {scene.name}",
        "processing_level": "forecast",
        "product_version": version,
        "geospatial_lat_min": lat_min, "geospatial_lat_max": lat_max, "geospatial_lat_units": "degrees_north",
        "geospatial_lon_min": lon_min, "geospatial_lon_max": lon_max, "geospatial_lon_units": "degrees_east",
        "time_coverage_start": scene.start.strftime("%Y-%m-%dT%H:%M:%SZ"),
        "time_coverage_end": scene.end.strftime("%Y-%m-%dT%H:%M:%SZ"),
        "time_coverage_duration": f"PT{scene.duration_hours:g}H",
        "time_coverage_resolution": f"PT{scene.output.interval_hours:g}H",
        "date_created": wallclock.strftime("%Y-%m-%dT%H:%M:%SZ", wallclock.gmtime()),
        "scene_name": scene.name, "scene_digest": digest, "scene": canonical_json(scene),
    }


def build_simulation(scene: Scene, inputs: Inputs, model, work: Path, digest: str):
    """The simulation of ``model`` with the product writers of ``scene`` in ``work``.

    Returns (simulation, fields writer, particles writer, other writers). Ensemble
    members build their runs through it too, so a member and a single forecast write
    the same products the same way."""
    dt = scene.numerics.dt_dynamics
    start = _datetime64(scene.start)
    every_output = time_interval(scene.output.interval_hours, dt)
    grid = OutputGrid.for_bbox(scene.domain.bbox, scene.output.grid_spacing_deg, inputs.projection,
                               lambda lon, lat: _water_mask(inputs.land)(*inputs.projection.forward(lon, lat)))
    fields = FieldsWriter(work / "fields.nc", every_output, grid, start, scene.physics.ice_density,
                          scene.numerics.kernel, _global_attributes(scene, digest, "gridded fields"))
    particles = TrajectoryWriter(work / "particles.nc", every_output, start, model.state.ids,
                                 _global_attributes(scene, digest, "particle trajectories"))
    writers = [fields, particles]
    streams = [fields, particles]
    if scene.output.checkpoint_interval_hours > 0:
        writers.append(CheckpointWriter(work / CHECKPOINT_DIR,
                                        time_interval(scene.output.checkpoint_interval_hours, dt), streams, digest))
    simulation = Simulation(model, dt, steps(scene, scene.duration_hours), writers)
    attach_time_steps(scene, model, simulation)
    return simulation, fields, particles, streams


def _clear_products(out_dir: Path) -> None:
    for name in PRODUCTS:
        (out_dir / name).unlink(missing_ok=True)


def _publish(work: Path, out_dir: Path, names: list[str]) -> dict[str, Path]:
    """Rename the finished products into the run folder, run.json last."""
    published = {}
    ordered = [n for n in names if n != "run.json"] + ["run.json"]
    for name in ordered:
        source = work / name
        if source.exists():
            target = out_dir / name
            source.replace(target)
            published[name] = target
    return published


def run_forecast(scene: Scene, out_dir: Path, progress: Callable[[float, str], None] | None = None,
                 cancel: Callable[[], bool] | None = None, resume: bool = True,
                 on_stage: Callable[[str], None] | None = None) -> RunResult:
    """Run ``scene`` into ``out_dir`` (see the module docstring).

    on_stage: called with "ingest", "seed", "simulate" and "products" as each stage
    begins (``icedrift run`` uses it to keep what the run has loaded so far out of the
    garbage collector's work, forecast.runcli)."""
    from forecast.report import make_products

    def begin(stage: str) -> None:
        if on_stage is not None:
            on_stage(stage)

    out_dir = Path(out_dir)
    made = make_run_folder(out_dir)
    work = out_dir / WORK_DIR
    _clear_products(out_dir)
    meter = _Progress(progress, cancel)
    timings: dict[str, float] = {}
    started = wallclock.perf_counter()
    simulation = None
    inputs = None
    try:
        meter.report(0.0, "ingest", force=True)
        begin("ingest")
        t = wallclock.perf_counter()
        digest = scene_digest(scene)
        inputs = ingest(scene)
        timings["ingest_s"] = wallclock.perf_counter() - t
        meter.check_cancel("ingest")
        meter.report(STAGES[0] * 0.6, "seed", force=True)
        begin("seed")
        t = wallclock.perf_counter()
        state, seeding = seed(scene, inputs)
        model = build_model(scene, inputs, state)
        timings["seed_s"] = wallclock.perf_counter() - t
        meter.check_cancel("seeding")

        checkpoint = load_checkpoint(work / CHECKPOINT_DIR) if resume else None
        if checkpoint is not None and checkpoint.digest != digest:
            checkpoint = None
        if checkpoint is None and work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True, exist_ok=True)
        simulation, fields, particles, streams = build_simulation(scene, inputs, model, work, digest)
        resumed = None
        if checkpoint is not None:
            simulation.restore(checkpoint.iteration, checkpoint.arrays, checkpoint.bookkeeping)
            restore_streams(checkpoint, streams, simulation)
            resumed = checkpoint.iteration

        def on_step(iteration: int, total: int) -> None:
            hours = iteration * simulation.dt / 3600.0
            meter.report(STAGES[0] + STAGES[1] * iteration / total, f"simulate {hours:.1f} h")

        begin("simulate")
        t = wallclock.perf_counter()
        simulation.run(on_step, cancel, fresh=checkpoint is None)
        simulation.close()
        timings["simulate_s"] = wallclock.perf_counter() - t
        meter.report(STAGES[0] + STAGES[1], "products", force=True)
        begin("products")
        t = wallclock.perf_counter()
        summary, warnings = make_products(scene, inputs, model, simulation, fields, seeding, work, digest,
                                          timings, started, resumed)
        timings["products_s"] = wallclock.perf_counter() - t
        names = list(scene.output.products)
        if "report.html" in names:
            names += list(FIGURES)
        published = _publish(work, out_dir, names)
        shutil.rmtree(work, ignore_errors=True)
        meter.report(1.0, "done", force=True)
        timings["total_s"] = wallclock.perf_counter() - started
        return RunResult(out_dir, published, summary, warnings, timings, resumed)
    except (UserError, Cancelled):
        _close_quietly(simulation)
        shutil.rmtree(work, ignore_errors=True)
        _clear_products(out_dir)
        remove_made_folders(made)
        raise
    except BaseException:
        _close_quietly(simulation)
        _keep_only_checkpoint(work)
        _clear_products(out_dir)
        raise
    finally:
        if inputs is not None:                   # the forcing files (a service runs many forecasts)
            inputs.environment.close()


def _close_quietly(simulation) -> None:
    if simulation is None:
        return
    for writer in simulation.writers:
        try:
            writer.close(simulation)
        except (OSError, RuntimeError, ValueError):
            continue


def _keep_only_checkpoint(work: Path) -> None:
    """After an unexpected failure keep the latest checkpoint (for resuming), nothing else."""
    if not work.exists():
        return
    for entry in work.iterdir():
        if entry.name == CHECKPOINT_DIR:
            continue
        if entry.is_dir():
            shutil.rmtree(entry, ignore_errors=True)
        else:
            entry.unlink(missing_ok=True)
