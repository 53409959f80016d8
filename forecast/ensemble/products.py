"""Ensemble products from the members' results.

- ``ensemble_fields.nc`` (CF-1.8, grid (time, lat, lon) of the members' fields.nc):
  ``siconc_mean``/``siconc_spread``, ``sivol_mean``/``sivol_spread`` (no ice counts as 0),
  ``sithick_mean``/``sithick_spread`` (over the members with ice in the cell, NaN where
  none has), and ``ice_probability`` P = (1/M) sum_m [A_m > 0.15]. Spread is the sample
  standard deviation over members (ddof = 1; 0 for one member). Land cells are masked.
- ``ensemble_report.json``: per platform, by output time, the probability that ice has
  arrived (concentration >= 0.15 at the site at or before that time) and that ice is
  there, the quantiles of floe thickness at the site (no ice counts as 0 m), and over
  members the quantiles of the largest thickness and of the governing load
  (forecast.risk), and the probability of each risk level; and the SPS against the
  reference field when the scene gives one (forecast.ensemble.sps), with each member's IIEE.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

import netCDF4
import numpy as np

from forecast.ensemble.sps import ICE_EDGE_CONCENTRATION, ice_probability, spatial_probability_score
from forecast.errors import SceneError
from forecast.risk import LEVELS
from forecast.risk.assess import ICE_PRESENT   # 1, site concentration that counts as ice
from forecast.writers.attributes import FILL_FLOAT32


@dataclass
class EnsembleFields:
    times_hours: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    cell_area: np.ndarray       # m2
    water: np.ndarray           # bool
    members: int
    values: dict[str, np.ndarray]   # name -> (time, lat, lon)


def ensemble_fields(results) -> EnsembleFields:
    """Mean, spread and probability of ice from the members' gridded fields."""
    first = results[0]
    land = ~first.water
    values = {}
    stacks = {name: np.stack([r.fields[name] for r in results]).astype(np.float64) for name in first.fields}
    members = len(results)
    for name in ("siconc", "sivol"):
        stack = np.where(np.isfinite(stacks[name]), stacks[name], 0.0)
        values[f"{name}_mean"] = stack.mean(axis=0)
        values[f"{name}_spread"] = stack.std(axis=0, ddof=1) if members > 1 else np.zeros(stack.shape[1:])
    thick = stacks["sithick"]
    known = np.isfinite(thick)
    count = known.sum(axis=0)
    filled = np.where(known, thick, 0.0)
    mean = filled.sum(axis=0) / np.maximum(count, 1)
    squares = np.where(known, (filled - mean) ** 2, 0.0).sum(axis=0)
    values["sithick_mean"] = np.where(count > 0, mean, np.nan)
    values["sithick_spread"] = np.where(count >= 2, np.sqrt(squares / np.maximum(count - 1, 1)),
                                        np.where(count == 1, 0.0, np.nan))
    values["ice_probability"] = ice_probability(stacks["siconc"], ICE_EDGE_CONCENTRATION)
    for name in values:
        values[name] = np.where(land[None], np.nan, values[name])
    return EnsembleFields(first.times_hours, first.lat, first.lon, first.cell_area, first.water, members, values)


_ATTRIBUTES = {
    "siconc_mean": ("sea_ice_area_fraction", "ensemble mean sea-ice concentration", "1", "realization: mean"),
    "siconc_spread": ("sea_ice_area_fraction", "ensemble spread of sea-ice concentration", "1",
                      "realization: standard_deviation"),
    "sithick_mean": ("sea_ice_thickness", "ensemble mean floe thickness over members with ice", "m",
                     "area: mean where sea_ice realization: mean"),
    "sithick_spread": ("sea_ice_thickness", "ensemble spread of floe thickness over members with ice", "m",
                       "area: mean where sea_ice realization: standard_deviation"),
    "sivol_mean": ("sea_ice_thickness", "ensemble mean of mean ice thickness A*h", "m", "area: mean realization: mean"),
    "sivol_spread": ("sea_ice_thickness", "ensemble spread of mean ice thickness A*h", "m",
                     "area: mean realization: standard_deviation"),
    "ice_probability": (None, "probability of sea-ice concentration above 0.15 (fraction of members)", "1",
                        "realization: mean"),
}


def write_ensemble_fields(path: Path, fields: EnsembleFields, start_text: str, attributes: dict) -> Path:
    """Write ensemble_fields.nc (to a temporary name, renamed when complete)."""
    path = Path(path)
    partial = path.with_name(path.name + ".part")
    with netCDF4.Dataset(partial, "w", format="NETCDF4") as nc:
        nc.setncatts({**attributes, "cdm_data_type": "Grid", "realization_count": fields.members})
        nc.createDimension("time", fields.times_hours.size)
        nc.createDimension("lat", fields.lat.size)
        nc.createDimension("lon", fields.lon.size)
        coordinates = (("time", fields.times_hours, {"standard_name": "time", "units": f"hours since {start_text}",
                                                     "calendar": "standard", "axis": "T"}),
                       ("lat", fields.lat, {"standard_name": "latitude", "units": "degrees_north", "axis": "Y"}),
                       ("lon", fields.lon, {"standard_name": "longitude", "units": "degrees_east", "axis": "X"}))
        for name, data, attrs in coordinates:
            var = nc.createVariable(name, "f8", (name,))
            var.setncatts(attrs)
            var[:] = data
        crs = nc.createVariable("crs", "i4")
        crs.setncatts({"grid_mapping_name": "latitude_longitude", "semi_major_axis": 6378137.0,
                       "inverse_flattening": 298.257223563})
        area = nc.createVariable("cell_area", "f8", ("lat", "lon"), zlib=True)
        area.setncatts({"standard_name": "cell_area", "units": "m2"})
        area[:] = fields.cell_area
        chunks = (1, fields.lat.size, fields.lon.size)
        for name, (standard, long_name, units, methods) in _ATTRIBUTES.items():
            var = nc.createVariable(name, "f4", ("time", "lat", "lon"), zlib=True, complevel=4, shuffle=True,
                                    chunksizes=chunks, fill_value=FILL_FLOAT32)
            attrs = {"long_name": long_name, "units": units, "cell_methods": methods, "grid_mapping": "crs",
                     "coordinates": "lat lon", "cell_measures": "area: cell_area",
                     "valid_min": np.float32(0.0)}   # of the variable's type (CF 2.5.1)
            if standard is not None:
                attrs["standard_name"] = standard
            if name == "ice_probability":
                attrs["valid_max"] = np.float32(1.0)
                attrs["threshold_concentration"] = ICE_EDGE_CONCENTRATION
            var.setncatts(attrs)
            var[:] = np.ma.masked_invalid(fields.values[name])
    os.replace(partial, path)
    return path


def _quantiles(values, levels) -> dict[str, float]:
    values = np.asarray(values, float)
    return {f"q{level:g}": float(np.quantile(values, level)) for level in levels}


def platform_products(results, scene, levels) -> list[dict]:
    """Per platform: arrival and presence probability by time, thickness and load quantiles."""
    members = len(results)
    times = [_iso(scene.start + timedelta(hours=float(h))) for h in results[0].times_hours]
    out = []
    for index, platform in enumerate(scene.platforms):
        series = [r.platforms[index] for r in results]
        concentration = np.stack([s.concentration for s in series])
        thickness = np.stack([np.where(np.isfinite(s.floe_thickness) & (s.concentration >= ICE_PRESENT),
                                       s.floe_thickness, 0.0) for s in series])
        arrival = np.array([len(times) if s.first_arrival is None else s.first_arrival for s in series])
        steps = np.arange(len(times))
        arrived = np.mean(arrival[:, None] <= steps[None, :], axis=0)
        present = np.mean(concentration >= ICE_PRESENT, axis=0)
        per_time = {f"q{q:g}": [round(float(v), 6) for v in np.quantile(thickness, q, axis=0)] for q in levels}
        risk = {level: sum(s.risk_level == level for s in series) / members for level in LEVELS}
        out.append({
            "name": platform.name, "lon": platform.lon, "lat": platform.lat, "structure": platform.structure,
            "members": members, "ice_threshold_concentration": ICE_PRESENT,
            "probability_of_arrival": float(arrived[-1]) if len(times) else 0.0,
            "max_thickness_m": _quantiles([s.max_thickness_m for s in series], levels),
            "load_mn": _quantiles([s.load_mn for s in series], levels),
            "risk_level_probability": risk,
            "series": {"time": times, "probability_arrived": [round(float(v), 6) for v in arrived],
                       "probability_ice": [round(float(v), 6) for v in present],
                       "thickness_m_quantiles": per_time},
        })
    return out


def _iso(value) -> str:
    return value.strftime("%Y-%m-%dT%H:%M:%SZ")


def _reference_index(fields_hours, scene, when) -> int:
    hours = (when - scene.start).total_seconds() / 3600.0
    steps = hours / scene.output.interval_hours
    if fields_hours is None:
        # tolerance: a float division of whole hours; 1e-6 of an output interval is far below a step
        return int(round(steps)) if abs(steps - round(steps)) < 1e-6 else -1
    matches = np.flatnonzero(np.abs(np.asarray(fields_hours) - hours) < 1e-6)
    return int(matches[0]) if matches.size else -1


def open_reference(scene, settings):
    """The reference reader and time, checked before any member runs (None without a
    reference): InputError names a bad file, SceneError a time that is not an output time."""
    from forecast.readers import open_reader

    if settings.reference is None:
        return None
    when = settings.reference_time or scene.end
    if _reference_index(None, scene, when) < 0:
        raise SceneError("ensemble.reference_time", f"{_iso(when)} is not an output time (every "
                         f"{scene.output.interval_hours:g} h from {_iso(scene.start)})")
    t = np.datetime64(when.replace(tzinfo=None), "s")
    reader = open_reader(settings.reference, "ice", tuple(scene.domain.bbox), (t, t),
                         variables=["sea_ice_area_fraction"], required=["sea_ice_area_fraction"])
    return reader, when


def reference_scores(results, fields: EnsembleFields, scene, settings, opened) -> dict | None:
    """SPS of the ensemble and IIEE of each member against ``ensemble.reference`` (km2),
    at ``ensemble.reference_time`` (default the run's end); ``opened``: what
    :func:`open_reference` returned before the members ran."""
    from forecast.metrics import integrated_ice_edge_error

    if opened is None:
        return None
    reader, when = opened
    k = _reference_index(fields.times_hours, scene, when)
    if k < 0:   # open_reference checked the time against the schedule; the fields must hold it
        raise RuntimeError(f"ensemble fields have no output at the reference time {_iso(when)} "
                           f"(hours {list(fields.times_hours)})")
    t = np.datetime64(when.replace(tzinfo=None), "s")
    lon2d, lat2d = np.meshgrid(fields.lon, fields.lat)
    reference = reader.get(["sea_ice_area_fraction"], t, lon2d, lat2d)["sea_ice_area_fraction"]
    areas_km2 = fields.cell_area / 1e6
    probability = ice_probability(np.stack([r.fields["siconc"][k] for r in results]))
    water = fields.water
    sps = spatial_probability_score(probability, reference, areas_km2, mask=water)
    masked_reference = np.where(water, reference, 0.0)
    member_iiee = [integrated_ice_edge_error(np.where(water, r.fields["siconc"][k], 0.0), masked_reference,
                                             fields.cell_area).iiee_km2 for r in results]
    return {"reference": settings.reference, "time": _iso(when), "sps_km2": sps,
            "member_iiee_km2": member_iiee, "threshold_concentration": ICE_EDGE_CONCENTRATION,
            "formula": "SPS = sum over water cells of (P_f - O)^2 dA; O = [reference > 0.15]"}
