"""Error measures of forecast.metrics against hand-computed answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from forecast.metrics import (EARTH_RADIUS_KM, cell_areas, endpoint_error_km, great_circle_km, iiee,
                              rms_error, rms_error_defined, series_rms)


def test_cell_areas_sum_to_the_spherical_band():
    lat = np.arange(-89.5, 90.0, 1.0)
    lon = np.arange(0.5, 360.0, 1.0)
    total = cell_areas(lat, lon).sum()
    # the whole sphere, 4 pi R^2; exact up to float64 rounding of 64,800 terms
    assert total == pytest.approx(4 * math.pi * EARTH_RADIUS_KM ** 2, rel=1e-12)


def test_iiee_of_shifted_squares():
    areas = np.ones((10, 10))
    forecast = np.zeros((10, 10))
    truth = np.zeros((10, 10))
    forecast[2:6, 2:6] = 0.8   # 16 cells
    truth[3:7, 2:6] = 0.5      # shifted one row: 4 cells each way
    err = iiee(forecast, truth, areas)
    assert (err.overestimate, err.underestimate, err.total) == (4.0, 4.0, 8.0)
    # cells at or below 0.15 are open water in both, NaN is open water
    truth[0, 0] = 0.15
    forecast[0, 0] = np.nan
    assert iiee(forecast, truth, areas).total == 8.0


def test_rms_error_counts_only_ice_cells():
    a = np.array([[0.0, 1.0], [np.nan, 0.5]])
    b = np.array([[0.0, 0.0], [np.nan, 0.5]])
    # two ice cells, differences 1 and 0
    # the same sqrt of mean(1, 0): exact; rel 1e-15 is ~5 ulp
    assert rms_error(a, b) == pytest.approx(math.sqrt(0.5), rel=1e-15)
    assert rms_error(b * 0, b * 0) == 0.0
    with pytest.raises(ValueError, match="shape"):
        rms_error(a, b[:1])


def test_rms_error_defined_skips_cells_undefined_in_either_field():
    # floe thickness: NaN where a run has no ice; the cells defined in both differ by 0.1 and 0
    a = np.array([[0.3, np.nan], [0.4, 0.2]])
    b = np.array([[0.2, 0.3], [0.4, np.nan]])
    assert rms_error_defined(a, b) == pytest.approx(math.sqrt(0.01 / 2), rel=1e-14)
    # read as 0, the two half-defined cells would count their whole 0.3 and 0.2 m
    assert rms_error(a, b) == pytest.approx(math.sqrt((0.01 + 0.09 + 0.04) / 4), rel=1e-14)
    assert rms_error_defined(a * np.nan, b) == 0.0
    with pytest.raises(ValueError, match="shape"):
        rms_error_defined(a, b[:1])


def test_great_circle_quarter_meridian_and_endpoint_mean():
    # pole to equator is a quarter of the circumference
    # haversine: arcsin(sqrt(sin^2(pi/4))) = pi/4 to a few ulp; rel 1e-12 is spare
    assert great_circle_km(0.0, 0.0, 0.0, 90.0) == pytest.approx(math.pi / 2 * EARTH_RADIUS_KM, rel=1e-12)
    one_degree = math.pi / 180 * EARTH_RADIUS_KM
    lon = np.array([0.0, 10.0, np.nan])
    lat = np.array([1.0, 0.0, 0.0])
    err = endpoint_error_km(lon, lat, np.zeros(3) + [0.0, 10.0, 5.0], np.zeros(3))
    # particle 3 is retired in one run and left out: mean of 1 degree and 0
    # a one-degree haversine and a mean of two: a few ulp, rel 1e-12
    assert err == pytest.approx(one_degree / 2, rel=1e-12)


def test_series_rms():
    # mean of [0, 4, 0] is 4.0/3 then one sqrt, the same two roundings as the reference: rel 1e-15 is ~5 ulp
    assert series_rms([1.0, 2.0, np.nan], [1.0, 0.0, 0.0]) == pytest.approx(math.sqrt(4 / 3), rel=1e-15)
