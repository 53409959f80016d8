"""Benchmark ``icedrift bench seed-forecast-side``: the seed case's costs outside the solver.

In process, on the sample's forecast model (samples/liaodong_1999: 49 particles) after
30 steps that load every kernel from numba's cache:

- per call, the forecast's own work in a step (the inverse projection of the particles,
  the dynamics forcing with its wind and water-velocity parts at successive step
  middles, the state copy the step splitter may restore) and the thermodynamic forcing
  at successive thermodynamic steps: CPU time (``time.process_time``), the least of
  five batches (the machine is shared; the least is the cost with the least
  interference);
- the two streaming writers: 97 hourly records of the model's snapshot into fields.nc
  and particles.nc and their close (CPU seconds in all, as a 96 h run writes them);
- the products made from those files: the summary series, the platform site series,
  the particles and ice-edge GeoJSON (CPU ms per call, the least of three).

Results and their context in docs/bench/seed-fixed-costs.md.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from . import benchmark
from .seed_step import warm_seed_model

WARM_UP_STEPS = 30
OUTPUT_RECORDS = 97          # hourly records of the 96 h seed case


def least_cpu_us(fn, calls: int, batches: int = 5, reset=None) -> float:
    """CPU microseconds per call of ``fn``: the least over ``batches`` batches of
    ``calls`` calls (``reset()`` runs before each batch, untimed)."""
    best = float("inf")
    for _ in range(batches):
        if reset is not None:
            reset()
        fn()
        start = time.process_time()
        for _ in range(calls):
            fn()
        best = min(best, (time.process_time() - start) / calls * 1e6)
    return best


def _per_step_parts(model, dt: float, calls: int) -> dict:
    from forecast.simulation import WIND

    lon, lat = model.positions()
    angle = model.rotation(lon, lat)
    env = model.environment
    count = [WARM_UP_STEPS]

    def reset():
        count[0] = WARM_UP_STEPS

    def middle():
        count[0] += 1
        return model.time_at((count[0] + 0.5) * dt)

    def thermo_time():
        count[0] += 1
        return model.time_at(WARM_UP_STEPS * dt + count[0] * model.thermo_dt)

    return {
        "positions_us": least_cpu_us(model.positions, calls),
        "dynamics_forcing_us": least_cpu_us(lambda: model.dynamics_forcing(middle(), lon, lat, angle), calls,
                                            reset=reset),
        "wind_sample_us": least_cpu_us(lambda: env.sample(WIND, middle(), lon, lat), calls, reset=reset),
        "water_velocity_us": least_cpu_us(lambda: env.water_velocity(middle(), lon, lat), calls, reset=reset),
        "save_state_us": least_cpu_us(model._save_state, calls),
        "thermo_forcing_us": least_cpu_us(lambda: model.thermo_forcing(thermo_time(), lon, lat),
                                          max(1, calls // 10), reset=reset),
    }


def _writers_and_products(scene, inputs, model, work: Path, dt: float) -> dict:
    from forecast.pipeline import build_simulation
    from forecast.report.summary import summary_series
    from forecast.risk import site_series
    from forecast.writers.geojson import export_ice_edge, export_particles

    simulation, fields, particles, _ = build_simulation(scene, inputs, model, work, "bench")
    every = fields.schedule.steps
    for writer in (fields, particles):
        writer.initialise(simulation)
    spent = {fields: 0.0, particles: 0.0}
    for record in range(OUTPUT_RECORDS):
        simulation.iteration = record * every
        simulation.snapshot()
        for writer in (fields, particles):
            start = time.process_time()
            writer.write(simulation)
            spent[writer] += time.process_time() - start
    for writer in (fields, particles):
        start = time.process_time()
        writer.close(simulation)
        spent[writer] += time.process_time() - start
    fields_nc, particles_nc = work / "fields.nc", work / "particles.nc"
    extents = export_ice_edge(fields_nc, work / "ice_edge.geojson", inputs.water_geometry, scene.domain.bbox)
    sites = [(p.lon, p.lat) for p in scene.platforms]
    products = {
        "summary_series_ms": least_cpu_us(lambda: summary_series(particles_nc, extents, scene.physics.ice_density),
                                          1, 3) / 1e3,
        "site_series_ms": least_cpu_us(lambda: site_series(particles_nc, inputs.projection, sites,
                                                           scene.physics.ice_density, scene.numerics.kernel),
                                       1, 3) / 1e3,
        "export_particles_ms": least_cpu_us(lambda: export_particles(particles_nc, work / "particles.geojson"),
                                            1, 3) / 1e3,
        "export_ice_edge_ms": least_cpu_us(lambda: export_ice_edge(fields_nc, work / "ice_edge.geojson",
                                                                   inputs.water_geometry, scene.domain.bbox),
                                           1, 3) / 1e3,
    }
    return {"fields_writer_97_records_s": spent[fields], "particles_writer_97_records_s": spent[particles],
            **products}


@benchmark("seed-forecast-side")
def seed_forecast_side_benchmark(quick: bool) -> dict:
    scene, inputs, state, model, dt = warm_seed_model(WARM_UP_STEPS)
    load_before = os.getloadavg()[0]
    parts = _per_step_parts(model, dt, 100 if quick else 400)
    with tempfile.TemporaryDirectory(prefix="icedrift-bench-") as tmp:
        outputs = _writers_and_products(scene, inputs, model, Path(tmp), dt)
    steps = int(round(scene.duration_hours * 3600.0 / dt))
    per_step = parts["positions_us"] + parts["dynamics_forcing_us"] + parts["save_state_us"]
    return {"particles": int(state.n_alive), "load_before": load_before, "load_after": os.getloadavg()[0],
            **parts, **outputs,
            "per_step_forecast_side_us": per_step,
            "projected_96h_forecast_side_cpu_s": (per_step * steps + parts["thermo_forcing_us"] * steps
                                                  / model.thermo_every) / 1e6}
