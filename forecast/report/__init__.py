"""Products made after the simulation: GeoJSON, platform risk, report.json/html and
figures, and run.json (:func:`make_products`)."""
from __future__ import annotations

import dataclasses
import json
import time as wallclock
from pathlib import Path

from forecast.report.figures import draw_map, draw_timeseries
from forecast.report.html import render_html
from forecast.report.pairing import pairing_record, pairing_warning
from forecast.report.runinfo import parallel_record, physics_record, software_versions
from forecast.report.summary import UNITS, drift_statistics, summary_series
from forecast.risk import assess_platform, site_series
from forecast.scene import canonical_json, input_digests
from forecast.simulation import warning_summary
from forecast.writers.geojson import export_ice_edge, export_particles


def _json(data, path: Path) -> None:
    Path(path).write_text(json.dumps(data, indent=1, sort_keys=False, allow_nan=False, default=_plain) + "\n",
                          encoding="utf-8")


def _plain(value):
    if dataclasses.is_dataclass(value):
        return dataclasses.asdict(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)


def _seeding_dict(seeding) -> dict:
    if seeding is None:
        return {}
    if hasattr(seeding, "to_dict"):
        return seeding.to_dict()
    if dataclasses.is_dataclass(seeding):
        return {k: _plain(v) if hasattr(v, "tolist") else v for k, v in dataclasses.asdict(seeding).items()}
    return {"report": str(seeding)}


def make_products(scene, inputs, model, simulation, fields_writer, seeding, work: Path, digest: str,
                  timings: dict, started: float, resumed_from) -> tuple[dict, list[str]]:
    """Write the post-simulation products into ``work``; returns (drift summary, warnings).
    run.json's ``timings_s`` has every stage, this one (``products_s``, up to run.json) too."""
    from forecast import coast

    products_start = wallclock.perf_counter()

    work = Path(work)
    fields_nc, particles_nc = work / "fields.nc", work / "particles.nc"
    if "particles.geojson" in scene.output.products:      # nothing else reads it
        export_particles(particles_nc, work / "particles.geojson")
    extents = export_ice_edge(fields_nc, work / "ice_edge.geojson", inputs.water_geometry, scene.domain.bbox)
    ice_edge = json.loads((work / "ice_edge.geojson").read_text())
    series = summary_series(particles_nc, extents, scene.physics.ice_density)
    drift = drift_statistics(series)
    sites = site_series(particles_nc, inputs.projection, [(p.lon, p.lat) for p in scene.platforms],
                        scene.physics.ice_density, scene.numerics.kernel) if scene.platforms else []
    platforms = [assess_platform(p, s, scene.physics.ice_density, scene.physics.water_density)
                 for p, s in zip(scene.platforms, sites)]
    book = model.book
    warnings = warning_summary(book) + [str(w) for w in getattr(seeding, "warnings", [])]
    pairing = pairing_record(particles_nc, inputs.projection)
    if (pair_warning := pairing_warning(pairing)) is not None:
        warnings.append(pair_warning)
    worst_volume = max(fields_writer.volume_errors) if fields_writer.volume_errors else 0.0
    if worst_volume > 0.01:
        warnings.append(f"gridded ice volume differs from the particles' by {worst_volume:.2%} (more than 1%)")
    scene_data = json.loads(canonical_json(scene))
    report = {"scene": scene_data, "scene_digest": digest, "summary": series, "drift": drift,
              "units": UNITS, "platforms": platforms, "warnings": warnings}
    _json(report, work / "report.json")
    if "report.html" in scene.output.products:
        title = f"{scene.name}: {series['time'][0]} to {series['time'][-1]}" if series["time"] else scene.name
        draw_map(work / "map.png", fields_nc, particles_nc, ice_edge,
                 coast.land_geometry(scene.domain.bbox, scene.domain.land), scene.domain.bbox, scene.platforms, title)
        draw_timeseries(work / "timeseries.png", series, title)
        (work / "report.html").write_text(render_html(report), encoding="utf-8")
    timings = dict(timings)
    timings["products_s"] = wallclock.perf_counter() - products_start
    timings["total_s"] = wallclock.perf_counter() - started
    run = {
        "scene": scene_data, "scene_digest": digest, "inputs": input_digests(scene),
        "provenance": {**inputs.environment.provenance, **inputs.provenance},
        "physics": physics_record(scene, inputs, book), "seeding": _seeding_dict(seeding),
        "bookkeeping": book.as_dict(), "grid_volume_error_max": worst_volume, "particle_pairing": pairing,
        "resumed_from_iteration": resumed_from, "warnings": warnings,
        "timings_s": {k: round(v, 4) for k, v in timings.items()}, "versions": software_versions(),
        "parallel": parallel_record(),
        "created": wallclock.strftime("%Y-%m-%dT%H:%M:%SZ", wallclock.gmtime()),
    }
    _json(run, work / "run.json")
    return {"drift": drift, "platforms": {p["name"]: p["risk_level"] for p in platforms},
            "final_mean_thickness_m": series["mean_thickness_m"][-1] if series["time"] else None,
            "final_relative_area": series["relative_area"][-1] if series["time"] else None,
            "particles": series["active_particles"][0] if series["time"] else 0}, warnings
