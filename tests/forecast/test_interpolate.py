"""The numba sampling kernels (forecast.interpolate) against analytic answers."""
from __future__ import annotations

import numpy as np
import xarray as xr

from forecast.interpolate import fill_nearest, sample_mapped, sample_regular
from forecast.readers.geometry import grid_geometry

LON0, DLON, LAT0, DLAT = 118.0, 0.25, 37.0, 0.2


def _grid(nx=25, ny=21):
    lon = LON0 + DLON * np.arange(nx)
    lat = LAT0 + DLAT * np.arange(ny)
    return np.meshgrid(lon, lat)


def bilinear_function(lon, lat, t=0.0):
    """a + b x + c y + d x y (+ time): reproduced exactly by bilinear interpolation."""
    x, y = lon - 120.0, lat - 39.0
    return 1.0 + 0.7 * x - 0.4 * y + 0.3 * x * y + 0.1 * t


def _sample(fields0, fields1, weight, lon, lat, inv_dt=0.0, want_rates=False):
    values = np.empty((fields0.shape[0], lon.size))
    rates = np.empty_like(values) if want_rates else np.empty((fields0.shape[0], 0))
    sample_regular(fields0, fields1, weight, inv_dt, lon, lat, LON0, 1 / DLON, LAT0, 1 / DLAT,
                   values, rates, want_rates)
    return values, rates


def test_bilinear_and_linear_in_time_are_exact():
    lon2d, lat2d = _grid()
    field0 = bilinear_function(lon2d, lat2d, 0.0)[None]
    field1 = bilinear_function(lon2d, lat2d, 1.0)[None]
    rng = np.random.default_rng(0)
    lon = rng.uniform(118.0, 124.0, 5000)
    lat = rng.uniform(37.0, 41.0, 5000)
    values, rates = _sample(field0, field1, 0.3, lon, lat, inv_dt=1 / 3600, want_rates=True)
    # exact in exact arithmetic; double rounding of O(1) values: 1e-12
    np.testing.assert_allclose(values[0], bilinear_function(lon, lat, 0.3), atol=1e-12)
    np.testing.assert_allclose(rates[0], 0.1 / 3600, atol=1e-15)


def test_second_order_convergence_for_a_smooth_field():
    """Bilinear interpolation error of sin(x) cos(y) falls as h^2: halving h divides it by ~4."""
    errors = []
    rng = np.random.default_rng(1)
    lon = rng.uniform(118.5, 121.5, 2000)
    lat = rng.uniform(37.5, 40.5, 2000)
    for refine in (1, 2, 4):
        dlon, dlat = DLON / refine, DLAT / refine
        lon1d = LON0 + dlon * np.arange(int(6 / dlon) + 1)
        lat1d = LAT0 + dlat * np.arange(int(4 / dlat) + 1)
        lon2d, lat2d = np.meshgrid(lon1d, lat1d)
        field = (np.sin(2 * lon2d) * np.cos(3 * lat2d))[None]
        values = np.empty((1, lon.size))
        sample_regular(field, field, 0.0, 0.0, lon, lat, LON0, 1 / dlon, LAT0, 1 / dlat,
                       values, np.empty((1, 0)), False)
        errors.append(np.abs(values[0] - np.sin(2 * lon) * np.cos(3 * lat)).max())
    ratios = np.array(errors[:-1]) / np.array(errors[1:])
    # second order: 4 per halving; random points and the max norm scatter it by ~15%
    assert np.all((ratios > 3.4) & (ratios < 4.6)), ratios


def test_points_beyond_the_grid_take_the_edge_value():
    lon2d, lat2d = _grid()
    field = bilinear_function(lon2d, lat2d)[None]
    lon = np.array([117.0, 130.0, 121.0, 121.0])
    lat = np.array([39.0, 39.0, 30.0, 50.0])
    values, _ = _sample(field, field, 0.0, lon, lat)
    edge_lon = np.clip(lon, lon2d.min(), lon2d.max())
    edge_lat = np.clip(lat, lat2d.min(), lat2d.max())
    # clamped to the edge nodes, bilinear weights reproduce a bilinear field exactly: rounding of values < 10, ~1e-15
    np.testing.assert_allclose(values[0], bilinear_function(edge_lon, edge_lat), atol=1e-12)


def test_non_finite_positions_give_nan():
    lon2d, lat2d = _grid()
    field = bilinear_function(lon2d, lat2d)[None]
    values, _ = _sample(field, field, 0.0, np.array([np.nan, 120.0]), np.array([39.0, np.inf]))
    assert np.isnan(values).all()


def test_several_variables_share_the_weights():
    lon2d, lat2d = _grid()
    fields = np.stack([bilinear_function(lon2d, lat2d), 2 * bilinear_function(lon2d, lat2d) - 1])
    lon, lat = np.array([119.13, 122.71]), np.array([38.4, 40.9])
    values, _ = _sample(fields, fields, 0.0, lon, lat)
    # both fields use the same weights, and sampling is linear in the field: rounding of values < 20, ~1e-15
    np.testing.assert_allclose(values[1], 2 * values[0] - 1, atol=1e-12)


def test_mapped_grid_rotated_30_degrees():
    """A curvilinear grid (a lon/lat lattice rotated by 30 degrees): sampled through the
    lookup table, a field linear in lon/lat is linear in the grid indices too, so the
    only error is the table's interpolation of the indices, which are linear as well."""
    angle = np.radians(30.0)
    jj, ii = np.mgrid[0:40, 0:50]
    lon2d = 119.0 + 0.1 * (ii * np.cos(angle) - jj * np.sin(angle))
    lat2d = 37.0 + 0.1 * (ii * np.sin(angle) + jj * np.cos(angle))
    ds = xr.Dataset(coords={"lon": (("y", "x"), lon2d, {"units": "degrees_east"}),
                            "lat": (("y", "x"), lat2d, {"units": "degrees_north"})})
    geometry = grid_geometry(ds, "rotated.nc")
    assert geometry.regular is None and geometry.index_map is not None
    field = (2.0 + 0.5 * lon2d - 0.3 * lat2d)[None]
    rng = np.random.default_rng(2)
    # points well inside the rotated grid
    fi, fj = rng.uniform(2, 46, 3000), rng.uniform(2, 36, 3000)
    lon = 119.0 + 0.1 * (fi * np.cos(angle) - fj * np.sin(angle))
    lat = 37.0 + 0.1 * (fi * np.sin(angle) + fj * np.cos(angle))
    values, _ = geometry.sample(field, field, 0.0, 0.0, lon, lat)
    # linear everywhere: exact up to the Newton tolerance (1e-6 cell) and rounding
    np.testing.assert_allclose(values[0], 2.0 + 0.5 * lon - 0.3 * lat, atol=1e-9)
    direct = np.empty((1, lon.size))
    sample_mapped(field, field, 0.0, 0.0, lon, lat, geometry.index_map, *_origin(geometry),
                  direct, np.empty((1, 0)), False)
    # geometry.sample wraps longitudes about the grid centre first: rounding only
    np.testing.assert_allclose(direct, values, atol=1e-12)


def _origin(geometry):
    lon0, dlon, lat0, dlat = geometry.map_origin
    return lon0, 1 / dlon, lat0, 1 / dlat


def test_fill_nearest_takes_the_nearest_valid_cell():
    field = np.arange(30.0).reshape(5, 6)
    invalid = np.zeros_like(field, bool)
    invalid[:, 4:] = True                       # two land columns on the east side
    filled, indices = fill_nearest(np.where(invalid, np.nan, field), invalid)
    np.testing.assert_array_equal(filled[:, 4], field[:, 3])
    np.testing.assert_array_equal(filled[:, 5], field[:, 3])
    np.testing.assert_array_equal(filled[:, :4], field[:, :4])
    again, _ = fill_nearest(np.where(invalid, np.nan, field * 2), invalid, indices)
    np.testing.assert_array_equal(again, filled * 2)


def test_kernel_choice_measures_and_keeps_the_faster_variant():
    import time

    from forecast.interpolate import PARALLEL_MIN_POINTS, RETUNE_EVERY, TRIALS, KernelChoice

    used = []

    def slow(tag):
        time.sleep(0.003)
        used.append(("slow", tag))

    def fast(tag):
        used.append(("fast", tag))

    choice = KernelChoice(serial=fast, parallel=slow)
    choice(10, "small")
    assert used == [("fast", "small")]                # below the threshold: always serial
    used.clear()
    for k in range(2 * TRIALS + 5):
        choice(PARALLEL_MIN_POINTS, k)
    assert [u[0] for u in used[:2 * TRIALS]] == ["slow", "fast"] * TRIALS
    assert all(u[0] == "fast" for u in used[2 * TRIALS:]) and not choice.use_parallel
    choice.serial, choice.parallel = slow, fast        # the machine's state changes
    choice.calls = RETUNE_EVERY                        # the next call starts a re-measurement
    used.clear()
    for k in range(2 * TRIALS + 2):
        choice(PARALLEL_MIN_POINTS, k)
    assert choice.use_parallel and used[-1][0] == "fast"
