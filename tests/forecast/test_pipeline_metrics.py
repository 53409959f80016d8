"""Verification metrics against hand counts."""
from __future__ import annotations

import numpy as np
import pytest

from forecast.metrics import (drift_error_km_per_day, great_circle_km, integrated_ice_edge_error,
                              spatial_probability_score)


def test_iiee_of_shifted_squares():
    # 10 x 10 cells of 1 km2; forecast ice in columns 2-5, truth in columns 4-7 (rows 0-9):
    # over = columns 2-3 = 20 cells, under = columns 6-7 = 20 cells
    forecast = np.zeros((10, 10))
    truth = np.zeros((10, 10))
    forecast[:, 2:6] = 0.8
    truth[:, 4:8] = 0.9
    err = integrated_ice_edge_error(forecast, truth, 1e6)
    assert (err.overestimate_km2, err.underestimate_km2, err.iiee_km2) == (20.0, 20.0, 40.0)
    assert err.absolute_extent_error_km2 == 0.0 and err.misplacement_error_km2 == 40.0
    truth[0, 0] = np.nan  # land or missing: skipped
    assert integrated_ice_edge_error(forecast, truth, 1e6).iiee_km2 == 40.0


def test_sps_of_one_member_is_the_iiee():
    rng = np.random.default_rng(0)
    forecast, truth = rng.uniform(0, 1, (20, 20)), rng.uniform(0, 1, (20, 20))
    # exact: with one member (P - O)^2 is 0 or 1, so both are whole numbers of 2e6 m2 cells / 1e6; rel 1e-12 is spare
    assert spatial_probability_score(forecast[None], truth, 2e6) == pytest.approx(
        integrated_ice_edge_error(forecast, truth, 2e6).iiee_km2, rel=1e-12)


def test_drift_error():
    # one degree of latitude on the 6371.0088 km sphere is 111.1951 km; over 2 days: 55.6 km/day
    assert great_circle_km(121.0, 40.0, 121.0, 41.0) == pytest.approx(111.1951, rel=1e-6)
    assert drift_error_km_per_day([121.0], [40.0], [121.0], [41.0], 48.0) == pytest.approx(55.59754, rel=1e-6)
