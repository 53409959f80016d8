"""Ice at a platform: the SPH-interpolated time series at its site (from particles.nc).

At each output time the particles' mass, floe thickness and velocity are summed with
the SPH kernel at the site (forecast.writers.sph_interpolation.sample_particles):
M(x) = sum_j m_j W(x - x_j, l_j), h = sum m_j W h_j / M, A = min(1, M / (rho_i h)).
"""
from __future__ import annotations

from dataclasses import dataclass

import netCDF4
import numpy as np

from forecast.writers.geojson import iso_times
from forecast.writers.sph_interpolation import sample_particles


@dataclass
class SiteSeries:
    times: list[str]                # ISO 8601 UTC
    concentration: np.ndarray       # 1
    floe_thickness: np.ndarray      # m (NaN without ice)
    mean_thickness: np.ndarray      # m
    u_east: np.ndarray              # m/s (NaN without ice)
    v_north: np.ndarray             # m/s (NaN without ice)

    @property
    def speed(self) -> np.ndarray:
        return np.hypot(self.u_east, self.v_north)


def site_series(particles_nc, projection, sites: list[tuple[float, float]], ice_density: float,
                kernel: str) -> list[SiteSeries]:
    """One series per (lon, lat) site, over every time in particles.nc (each variable read
    once, whole)."""
    sx, sy = projection.forward(np.array([s[0] for s in sites], float), np.array([s[1] for s in sites], float))
    sx, sy = np.atleast_1d(sx), np.atleast_1d(sy)
    n_sites = len(sites)
    with netCDF4.Dataset(particles_nc) as nc:
        times = iso_times(nc["time"])
        lon = np.ma.filled(nc["lon"][:].astype(float), np.nan)
        lat = np.ma.filled(nc["lat"][:].astype(float), np.nan)
        values = {name: np.ma.filled(nc[var][:].astype(float), 0.0) for name, var in
                  (("mass", "mass"), ("h", "thickness"), ("u", "u"), ("v", "v"), ("l", "smoothing_length"))}
    n_times = len(times)
    out = {name: np.full((n_sites, n_times), np.nan) for name in
           ("concentration", "floe_thickness", "mean_thickness", "u_east", "v_north")}
    active = np.isfinite(lon) & np.isfinite(lat)
    # one projection call for every particle and time (PROJ maps each point on its own,
    # so the positions are those of one call per time)
    x, y = projection.forward(np.where(active, lon, 0.0), np.where(active, lat, 0.0))
    for k in range(n_times):
        if not np.any(active[:, k]):
            for name in out:
                out[name][:, k] = 0.0 if name in ("concentration", "mean_thickness") else np.nan
            continue
        sample = sample_particles(sx, sy, x[:, k], y[:, k], np.where(active[:, k], values["l"][:, k], 1.0),
                                  values["mass"][:, k], values["h"][:, k], values["u"][:, k], values["v"][:, k],
                                  active[:, k], ice_density, kernel)
        for name in out:
            out[name][:, k] = sample[name]
    return [SiteSeries(times, *(out[name][i] for name in
                                ("concentration", "floe_thickness", "mean_thickness", "u_east", "v_north")))
            for i in range(n_sites)]
