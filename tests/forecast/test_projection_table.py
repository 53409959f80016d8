"""LocalProjection.geographic: the tabulated inverse projection against pyproj."""
from __future__ import annotations

import numpy as np
import pytest

from forecast.projection import (TABLE_CHECK_M, TABLE_MIN_POINTS, InverseTable, LocalProjection, _table_inverse,
                                 box_ring)

BOHAI = (117.5, 37.0, 122.5, 41.0)
EARTH_RADIUS_M = 6_371_000.0
# The table's cubic interpolation error is about 0.02 h^4 |d4 lat/dx4| ~ 1e-7 m at
# h = 4 km (measured 7.5e-8 m over Bohai); 1 micrometre leaves a factor 10 and is a
# million times finer than the forcing grids the positions are sampled on.
POSITION_TOLERANCE_M = 1e-6
# The reference, pyproj's finite difference over a 1e-4 degree (8.6 m) chord, rounds to
# about 4e-10 rad over Bohai (its floor, measured with a 1 km table); the 4 km table
# differs from it by 5e-10 rad at most there.
ANGLE_TOLERANCE_RAD = 1e-9


def _distance_m(lon_a, lat_a, lon_b, lat_b):
    d_lon = (np.asarray(lon_a) - lon_b + 180.0) % 360.0 - 180.0
    return EARTH_RADIUS_M * np.hypot(np.deg2rad(lat_a - lat_b), np.deg2rad(d_lon) * np.cos(np.deg2rad(lat_b)))


def _bohai_points(n=20_000, seed=0):
    """Random points over the Bohai box's projected extent and the box's edges."""
    projection = LocalProjection.for_bbox(BOHAI)
    x_min, y_min, x_max, y_max = projection.box_extent(BOHAI)
    rng = np.random.default_rng(seed)
    edge_x, edge_y = projection.forward(*box_ring(BOHAI, 1000))
    x = np.concatenate([rng.uniform(x_min, x_max, n), edge_x])
    y = np.concatenate([rng.uniform(y_min, y_max, n), edge_y])
    return projection, x, y


def test_table_matches_pyproj_over_bohai_and_its_edges():
    projection, x, y = _bohai_points()
    assert x.size >= TABLE_MIN_POINTS
    lon, lat, angle = projection.geographic(x, y, rotation=True)
    assert projection._table, "a Bohai-sized set is inverted by the table"
    lon_p, lat_p = projection.inverse(x, y)
    assert np.max(_distance_m(lon, lat, lon_p, lat_p)) < POSITION_TOLERANCE_M
    assert np.max(np.abs(angle - projection.vector_rotation(lon_p, lat_p))) < ANGLE_TOLERANCE_RAD
    lon2, lat2 = projection.geographic(x, y)            # without the angle: the same positions
    np.testing.assert_array_equal(lon2, lon)
    np.testing.assert_array_equal(lat2, lat)


def test_points_beyond_the_table_and_small_sets_are_pyproj_exactly():
    projection, x, y = _bohai_points()
    projection.geographic(x, y)                         # builds the table around these points
    table = projection._table
    far = np.array([table.x0 - 1.0, 5e5 + table.x0 + table.spacing * table.nodes_lat.shape[1], np.nan, 0.0])
    xs = np.concatenate([x, far])
    ys = np.concatenate([y, [0.0, 0.0, 0.0, np.inf]])
    with np.errstate(invalid="ignore"):                 # the non-finite points' differences
        lon, lat, angle = projection.geographic(xs, ys, rotation=True)
        lon_p, lat_p = projection.inverse(far, ys[-4:])
        angle_p = projection.vector_rotation(lon_p, lat_p)
    np.testing.assert_array_equal(lon[-4:], lon_p)
    np.testing.assert_array_equal(lat[-4:], lat_p)
    np.testing.assert_array_equal(angle[-4:], angle_p)
    small_lon, small_lat, small_angle = projection.geographic(x[:TABLE_MIN_POINTS - 1], y[:TABLE_MIN_POINTS - 1],
                                                              rotation=True)
    lon_p, lat_p = projection.inverse(x[:TABLE_MIN_POINTS - 1], y[:TABLE_MIN_POINTS - 1])
    np.testing.assert_array_equal(small_lon, lon_p)
    np.testing.assert_array_equal(small_lat, lat_p)
    np.testing.assert_array_equal(small_angle, projection.vector_rotation(lon_p, lat_p))


def test_table_wraps_longitude_across_the_antimeridian():
    projection = LocalProjection(179.5, 62.0)
    rng = np.random.default_rng(1)
    x = rng.uniform(-150e3, 150e3, TABLE_MIN_POINTS)
    y = rng.uniform(-150e3, 150e3, TABLE_MIN_POINTS)
    lon, lat, angle = projection.geographic(x, y, rotation=True)
    assert projection._table
    lon_p, lat_p = projection.inverse(x, y)
    assert np.any(lon_p < 0) and np.any(lon_p > 0)
    assert np.all((lon >= -180.0) & (lon < 180.0))
    assert np.max(_distance_m(lon, lat, lon_p, lat_p)) < POSITION_TOLERANCE_M
    # at 62 N the reference chord is 5.2 m and its rounding alone reaches 9e-10 rad
    # (measured with a 1 km table); twice the Bohai tolerance
    assert np.max(np.abs(angle - projection.vector_rotation(lon_p, lat_p))) < 2 * ANGLE_TOLERANCE_RAD


def test_no_table_near_a_pole():
    projection = LocalProjection(0.0, 84.0)
    rng = np.random.default_rng(2)
    x = rng.uniform(-300e3, 300e3, TABLE_MIN_POINTS)
    y = rng.uniform(-300e3, 300e3, TABLE_MIN_POINTS)
    lon, lat = projection.geographic(x, y)
    assert projection._table is False
    lon_p, lat_p = projection.inverse(x, y)
    np.testing.assert_array_equal(lon, lon_p)
    np.testing.assert_array_equal(lat, lat_p)


def test_the_build_check_catches_a_wrong_table():
    projection = LocalProjection.for_bbox(BOHAI)
    table = InverseTable.build(projection, projection.box_extent(BOHAI))
    assert table is not None and table.misses(projection) < POSITION_TOLERANCE_M
    ny, nx = table.nodes_lat.shape
    table.nodes_lat[1:-1, 1:-1] += 1e-8                  # 1 mm of latitude at every inner node
    assert table.misses(projection) > TABLE_CHECK_M


@pytest.mark.parametrize("spacing", [2000.0, 8000.0])
def test_table_spacing_keeps_the_stated_accuracy(spacing):
    projection, x, y = _bohai_points(5000, seed=3)
    table = InverseTable.build(projection, projection.box_extent(BOHAI), spacing=spacing)
    assert table is not None
    projection._table = table
    lon, lat = projection.geographic(x, y)
    lon_p, lat_p = projection.inverse(x, y)
    # the error scales as h^4: 8 km is 16 times the 4 km default's 1e-7 m, still
    # within the 1e-4 m the build check accepts
    assert np.max(_distance_m(lon, lat, lon_p, lat_p)) < (POSITION_TOLERANCE_M if spacing <= 4000 else TABLE_CHECK_M)


def test_an_expected_extent_fixes_the_table():
    projection, x, y = _bohai_points()
    corner = (x < x.min() + 20e3) & (y < y.min() + 20e3)        # particles in one corner only
    rng = np.random.default_rng(4)
    xs = np.concatenate([x[corner], rng.uniform(x.min(), x.min() + 20e3, TABLE_MIN_POINTS)])
    ys = np.concatenate([y[corner], rng.uniform(y.min(), y.min() + 20e3, TABLE_MIN_POINTS)])
    plain = LocalProjection.for_bbox(BOHAI)
    plain.geographic(xs, ys)
    plain_end = plain._table.x0 + plain._table.spacing * plain._table.nodes_lat.shape[1]
    assert plain_end + 50e3 < x.max()      # the corner's table ends well short of the box's far side
    box = (x.min(), y.min(), x.max(), y.max())
    projection.expect_extent(box)
    projection.geographic(xs, ys)
    t = projection._table
    outside = np.empty(x.shape, np.bool_)
    missed = _table_inverse(t.nodes_lon, t.nodes_lat, t.x0, t.y0, t.spacing, projection.lon0, x, y,
                            np.empty(x.shape), np.empty(x.shape), np.empty(0), False, 1e-4, outside)
    assert missed == 0                     # the expected extent's table covers the whole box
    lon, lat = projection.geographic(x, y)
    lon_p, lat_p = projection.inverse(x, y)
    assert np.max(_distance_m(lon, lat, lon_p, lat_p)) < POSITION_TOLERANCE_M
    # first built for other points (a run resumed with drifted and retired particles),
    # the same extent gives the same table, so the same positions to the bit
    resumed = LocalProjection.for_bbox(BOHAI)
    resumed.expect_extent(box)
    resumed.geographic(np.concatenate([x[::2], [1e7]]), np.concatenate([y[::2], [0.0]]))
    np.testing.assert_array_equal(resumed._table.nodes_lat, t.nodes_lat)
    np.testing.assert_array_equal(resumed._table.nodes_lon, t.nodes_lon)
    lon_r, lat_r = resumed.geographic(x, y)
    np.testing.assert_array_equal(lon_r, lon)
    np.testing.assert_array_equal(lat_r, lat)
