"""The scene summary series (forecast.report.summary) and the platform site series
(forecast.risk.site) from a particles.nc with masked (inactive) records."""
from __future__ import annotations

import netCDF4
import numpy as np
import pytest

from forecast.projection import LocalProjection
from forecast.report.summary import UNITS, drift_statistics, summary_series
from forecast.risk.site import site_series
from forecast.writers.sph_interpolation import sample_particles

RHO_I = 900.0
LON = np.array([[121.50, 121.52, 121.55], [121.51, np.nan, 121.56], [121.49, 121.50, 121.51]])
LAT = np.array([[40.50, 40.51, 40.52], [40.49, np.nan, 40.50], [40.51, 40.52, 40.53]])
MASS = np.array([[2.0e6, 2.0e6, 1.9e6], [1.0e6, np.nan, 1.0e6], [3.0e6, 3.0e6, 3.0e6]])
H = np.array([[0.2, 0.21, 0.22], [0.3, np.nan, 0.3], [0.4, 0.4, 0.41]])
A = np.array([[0.9, 0.8, 0.7], [0.5, np.nan, 0.6], [1.0, 0.95, 0.9]])
U = np.array([[0.1, 0.2, -0.1], [0.0, np.nan, 0.3], [0.2, 0.1, 0.0]])
V = np.array([[0.0, -0.1, 0.1], [0.1, np.nan, 0.2], [0.3, 0.0, -0.2]])
L = np.full((3, 3), 1500.0)


@pytest.fixture
def particles_nc(tmp_path):
    path = tmp_path / "particles.nc"
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("trajectory", 3)
        nc.createDimension("time", 3)
        time = nc.createVariable("time", "f8", ("time",))
        time.units, time.calendar = "hours since 1999-02-08 06:00:00", "standard"
        time[:] = [0.0, 1.0, 2.0]
        for name, values in (("lon", LON), ("lat", LAT), ("mass", MASS), ("thickness", H), ("concentration", A),
                             ("u", U), ("v", V), ("smoothing_length", L)):
            var = nc.createVariable(name, "f8", ("trajectory", "time"), fill_value=-9999.0)
            var[:] = np.ma.masked_invalid(values)
    return path


def test_summary_series_over_the_active_particles(particles_nc):
    series = summary_series(particles_nc, [10.0, 12.0, 11.0], RHO_I)
    assert series["time"] == ["1999-02-08T06:00:00Z", "1999-02-08T07:00:00Z", "1999-02-08T08:00:00Z"]
    assert series["active_particles"] == [3, 2, 3]
    for k in range(3):
        active = np.isfinite(LON[:, k])
        m = MASS[active, k]
        # the same sums in the same order as the series: rounding only (a few ulp)
        np.testing.assert_allclose(series["mean_thickness_m"][k], H[active, k].mean(), rtol=1e-15)
        np.testing.assert_allclose(series["centroid_lon"][k], np.sum(m * LON[active, k]) / m.sum(), rtol=1e-15)
        np.testing.assert_allclose(series["mean_v_north"][k], np.sum(m * V[active, k]) / m.sum(), rtol=1e-15)
        np.testing.assert_allclose(series["ice_volume_m3"][k], m.sum() / RHO_I, rtol=1e-15)
    assert series["relative_area"] == [1.0, 1.2, 1.1]


def test_site_series_is_the_sph_sum_at_each_time(particles_nc):
    projection = LocalProjection(121.5, 40.5)
    sites = [(121.51, 40.51), (122.4, 40.9)]
    got = site_series(particles_nc, projection, sites, RHO_I, "gaussian")
    assert got[0].times[-1] == "1999-02-08T08:00:00Z"
    sx, sy = projection.forward(np.array([s[0] for s in sites]), np.array([s[1] for s in sites]))
    for k in range(3):
        active = np.isfinite(LON[:, k])
        x, y = projection.forward(np.where(active, LON[:, k], 0.0), np.where(active, LAT[:, k], 0.0))
        fill = {name: np.where(active, a[:, k], 0.0) for name, a in (("m", MASS), ("h", H), ("u", U), ("v", V))}
        expected = sample_particles(sx, sy, x, y, np.where(active, L[:, k], 1.0), fill["m"], fill["h"],
                                    fill["u"], fill["v"], active, RHO_I, "gaussian")
        for i in range(2):
            np.testing.assert_array_equal(got[i].concentration[k], expected["concentration"][i])
            np.testing.assert_array_equal(got[i].u_east[k], expected["u_east"][i])
    assert got[0].concentration.min() > 0.0      # the site sits among the particles
    assert np.all(got[1].concentration == 0.0)   # 70 km away: no ice (kernel support 3 l = 4.5 km)


@pytest.mark.parametrize("lon, lat", [([121.5, 121.6], [40.5, 40.4]), ([121.5], [40.5]), ([None, None], [None, None])])
def test_drift_statistics_have_every_key_and_its_unit(lon, lat):
    """Fewer than two centroids (one output time, or no ice left) give the same keys,
    each with its unit in report.json's units table."""
    series = {"centroid_lon": lon, "centroid_lat": lat, "mean_along_axis": [0.1] * len(lon)}
    assert set(drift_statistics(series)) == set(UNITS["drift"])
