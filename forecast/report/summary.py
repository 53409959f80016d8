"""Scene summary time series (the seed's Fig. 5), from particles.nc and fields.nc.

Per output time, over the active particles:
- mean_thickness_m: arithmetic mean of the floe thickness h_k (seed Fig. 5a);
- mean_concentration: arithmetic mean of the SPH concentration A_k (Fig. 5b);
- ice_extent_km2: area inside the 0.15 ice edge (the ice_edge.geojson polygons, which
  interpolate the grid's concentration between cells), and relative_area, its ratio to
  the first time (Fig. 5c, "area");
- particle_area_km2: sum of the particles' footprints m_k / (rho_i A_k h_k), and its ratio;
- mean_u_east / mean_v_north: mass-weighted mean velocity (m/s), mean_speed its magnitude,
  mean_along_axis its component along the bay axis (towards ``axis_deg`` clockwise from north,
  positive north-eastward for Liaodong Bay's 45 degrees) (Fig. 5d);
- centroid_lon / centroid_lat: mass-weighted centroid (degrees).
"""
from __future__ import annotations

import netCDF4
import numpy as np

from forecast.writers.geojson import iso_times

SERIES = ("mean_thickness_m", "mean_concentration", "ice_extent_km2", "relative_area", "particle_area_km2",
          "relative_particle_area", "mean_u_east", "mean_v_north", "mean_speed", "mean_along_axis",
          "centroid_lon", "centroid_lat", "active_particles", "ice_volume_m3")


#: the unit of each summary series and drift statistic, written into report.json as
#: ``units`` (UDUNITS spelling, as in the NetCDF products)
UNITS = {
    "summary": {"time": "ISO 8601 UTC", "mean_thickness_m": "m", "mean_concentration": "1",
                "ice_extent_km2": "km2", "relative_area": "1", "particle_area_km2": "km2",
                "relative_particle_area": "1", "mean_u_east": "m s-1", "mean_v_north": "m s-1",
                "mean_speed": "m s-1", "mean_along_axis": "m s-1", "centroid_lon": "degrees_east",
                "centroid_lat": "degrees_north", "active_particles": "1", "ice_volume_m3": "m3"},
    "drift": {"net_drift_km": "km", "drift_east_km": "km", "drift_north_km": "km",
              "drift_bearing_deg": "degree clockwise from north", "along_axis_reversals": "1"},
}


def _masked(var):
    """A (trajectory, time) variable as float64 with NaN where it is masked, read at once."""
    return np.ma.filled(var[:].astype(float), np.nan)


def summary_series(particles_nc, extents_km2: list[float], ice_density: float, axis_deg: float = 45.0
                   ) -> dict[str, list]:
    """The summary time series as lists (one value per output time).

    Each variable is read from particles.nc once, whole (a read per variable and time
    cost 0.2 s for the seed case's 97 times); the sums per time are those of one time's
    column, as before, so the values are the same to the last bit."""
    out: dict[str, list] = {name: [] for name in SERIES}
    axis = np.deg2rad(axis_deg)
    with netCDF4.Dataset(particles_nc) as nc:
        out["time"] = iso_times(nc["time"])
        columns = {name: _masked(nc[name]) for name in ("lon", "lat", "mass", "thickness", "concentration", "u", "v")}
    for k in range(len(out["time"])):
        lon, lat = columns["lon"][:, k], columns["lat"][:, k]
        active = np.isfinite(lon) & np.isfinite(lat)
        mass = columns["mass"][:, k][active]
        h = columns["thickness"][:, k][active]
        conc = columns["concentration"][:, k][active]
        u, v = columns["u"][:, k][active], columns["v"][:, k][active]
        total = float(np.sum(mass))
        n = int(active.sum())
        out["active_particles"].append(n)
        out["ice_volume_m3"].append(total / ice_density)
        if n == 0 or total <= 0:
            for name in ("mean_thickness_m", "mean_concentration", "particle_area_km2", "mean_u_east",
                         "mean_v_north", "mean_speed", "mean_along_axis", "centroid_lon", "centroid_lat"):
                out[name].append(None)
            continue
        mean_u = float(np.sum(mass * u) / total)
        mean_v = float(np.sum(mass * v) / total)
        out["mean_thickness_m"].append(float(np.mean(h)))
        out["mean_concentration"].append(float(np.mean(conc)))
        with np.errstate(divide="ignore", invalid="ignore"):
            footprint = np.where(conc * h > 0, mass / (ice_density * conc * h), 0.0)
        out["particle_area_km2"].append(float(np.sum(footprint)) / 1e6)
        out["mean_u_east"].append(mean_u)
        out["mean_v_north"].append(mean_v)
        out["mean_speed"].append(float(np.hypot(mean_u, mean_v)))
        out["mean_along_axis"].append(float(mean_u * np.sin(axis) + mean_v * np.cos(axis)))
        out["centroid_lon"].append(float(np.sum(mass * lon[active]) / total))
        out["centroid_lat"].append(float(np.sum(mass * lat[active]) / total))
    out["ice_extent_km2"] = [float(a) for a in extents_km2]
    out["relative_area"] = _relative(out["ice_extent_km2"])
    out["relative_particle_area"] = _relative(out["particle_area_km2"])
    return out


def _relative(values: list) -> list:
    first = next((v for v in values if v), None)
    return [None if (v is None or not first) else v / first for v in values]


def drift_statistics(series: dict) -> dict:
    """Net drift of the centroid (km, bearing clockwise from north) and the velocity reversals."""
    lon = [v for v in series["centroid_lon"] if v is not None]
    lat = [v for v in series["centroid_lat"] if v is not None]
    if len(lon) < 2:
        return {"net_drift_km": 0.0, "drift_east_km": 0.0, "drift_north_km": 0.0, "drift_bearing_deg": None,
                "along_axis_reversals": 0}
    dx = (lon[-1] - lon[0]) * 111.195 * np.cos(np.deg2rad(0.5 * (lat[0] + lat[-1])))
    dy = (lat[-1] - lat[0]) * 111.195
    along = np.array([v for v in series["mean_along_axis"] if v is not None])
    signs = np.sign(along[np.abs(along) > 1e-4])
    reversals = int(np.count_nonzero(np.diff(signs) != 0)) if signs.size > 1 else 0
    return {"net_drift_km": float(np.hypot(dx, dy)), "drift_east_km": float(dx), "drift_north_km": float(dy),
            "drift_bearing_deg": float(np.degrees(np.arctan2(dx, dy)) % 360.0),
            "along_axis_reversals": reversals}
