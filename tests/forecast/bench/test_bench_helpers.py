"""Helpers of the benchmarks: /usr/bin/time parsing, the Pareto front, the error table."""
from __future__ import annotations

import math

import numpy as np
import pytest

from forecast.bench.pareto import errors, mehlmann_errors, pareto_front
from forecast.bench.scaling import cpu_seconds, peak_rss_mb

TIME_V = ("\tCommand being timed: \"python x.py\"\n\tUser time (seconds): 12.50\n"
          "\tSystem time (seconds): 0.75\n\tMaximum resident set size (kbytes): 1048576\n")


def test_time_v_parsing():
    assert peak_rss_mb(TIME_V) == 1024.0
    # 12.50 + 0.75 are exact binary fractions and so is their sum: abs 1e-12 only guards the parse
    assert cpu_seconds(TIME_V) == pytest.approx(13.25, abs=1e-12)
    assert peak_rss_mb("no report") is None and cpu_seconds("") is None


def test_pareto_front_keeps_only_undominated_rows():
    rows = [{"name": "a", "cost_s": 1.0, "max_relative": 0.5}, {"name": "b", "cost_s": 2.0, "max_relative": 0.1},
            {"name": "c", "cost_s": 3.0, "max_relative": 0.2}, {"name": "d", "cost_s": 1.0, "max_relative": 0.6}]
    # c costs more than b and is worse; d costs as much as a and is worse
    assert pareto_front(rows) == ["a", "b"]


def _products(shift_deg: float = 0.0):
    lat = np.array([40.0, 40.02, 40.04])
    lon = np.array([121.0, 121.02, 121.04])
    conc = np.zeros((2, 3, 3))
    conc[:, 1, 1] = 0.9
    thick = np.where(conc > 0, 0.3, np.nan)
    vol = conc * 0.3
    start = (np.array([121.02]), np.array([40.02]))
    end = (np.array([121.02 + shift_deg]), np.array([40.0]))
    sites = {"P": (conc[:, 1, 1], thick[:, 1, 1])}
    return {"lat": lat, "lon": lon, "conc": conc, "thick": thick, "vol": vol, "start": start, "end": end, "sites": sites}


def test_errors_vanish_against_itself_and_see_a_shift():
    ref = _products()
    same = errors(_products(), ref)
    assert same["max_relative"] == 0.0
    moved = errors(_products(0.02), ref)
    # 0.02 degrees of longitude at 40 N: 1.70 km; the reference moved 2.22 km (0.02 deg of latitude)
    assert moved["endpoint_km"] == pytest.approx(1.703, rel=1e-3)
    assert moved["relative"]["endpoint_km"] == pytest.approx(1.703 / 2.224, rel=2e-3)


def test_a_fringe_cell_across_the_ice_present_threshold_is_not_a_thickness_error():
    # the products write sithick as NaN below concentration 0.001 (ICE_PRESENT): a fringe cell
    # at 0.00099 in one run and 0.00101 in the other differs by 2e-5 of concentration and
    # 6e-6 m of mean thickness, and by nothing in the floe thickness where both define it
    ref = _products()
    run = _products()
    for p, c in ((ref, 0.00101), (run, 0.00099)):
        p["conc"][:, 0, 0] = c
        p["vol"][:, 0, 0] = 0.3 * c
        p["thick"][:, 0, 0] = 0.3 if c >= 0.001 else np.nan
    err = errors(run, ref)
    assert err["rms_thickness_m"] == 0.0
    # 2 of the 4 (time, cell) pairs with ice differ by 2e-5 in A and 6e-6 m in A h
    assert err["rms_concentration"] == pytest.approx(2e-5 / math.sqrt(2), rel=1e-6)
    assert err["rms_mean_thickness_m"] == pytest.approx(6e-6 / math.sqrt(2), rel=1e-6)
    assert err["max_relative"] < 1e-4


def test_mehlmann_errors_vanish_against_itself():
    x = np.array([1000.0, 30000.0])
    run = {"x0": x, "y0": x, "x": x + 5000.0, "y": x, "thick": np.array([0.3, 0.3]),
           "conc": np.array([1.0, 1.0]), "box": 64000.0}
    assert mehlmann_errors(run, run, 16000.0)["max_relative"] == 0.0
