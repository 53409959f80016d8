"""Ice loads against hand calculations, and the risk-level rules."""
from __future__ import annotations

import math

import numpy as np
import pytest

from forecast.risk.assess import assess_platform, risk_level
from forecast.risk.loads import break_frequency, cone_bending, iso19906_vertical, korzhavin, slope_factor
from forecast.risk.site import SiteSeries
from forecast.scene import Platform


def test_iso19906_hand_calculation():
    # h = 0.35 m, w = 1.5 m, C_R = 1.8 MPa: n = -0.5 + 0.35/5 = -0.43, m = -0.16
    # p_G = 1.8 * 0.35^-0.43 * (1.5/0.35)^-0.16 = 1.8 * 1.570546 * 0.792276 = 2.239750 MPa
    # F = 2.239750 * 1.5 * 0.35 = 1.175869 MN (hand values to 6 figures; rel. 1e-5 covers their rounding)
    est = iso19906_vertical(0.35, 1.5, 1.8)
    assert est.parameters["n"] == pytest.approx(-0.43, abs=1e-12)
    assert est.parameters["p_G_mpa"] == pytest.approx(2.239750, rel=1e-5)
    assert est.force_mn == pytest.approx(1.175869, rel=1e-5)
    # thick ice uses n = -0.3: h = 1.2, w = 10: p = 2.8 * 1.2^-0.3 * (10/1.2)^-0.16
    thick = iso19906_vertical(1.2, 10.0, 2.8)
    assert thick.force_mn == pytest.approx(2.8 * 1.2 ** -0.3 * (10 / 1.2) ** -0.16 * 10 * 1.2, rel=1e-12)
    assert iso19906_vertical(0.0, 1.5).force_mn == 0.0


def test_korzhavin_hand_calculation():
    # F = 2.5 * 0.9 * 0.45 * 2.0 MPa * 1.5 m * 0.35 m = 1.063125 MN exactly
    assert korzhavin(0.35, 1.5, 2.0).force_mn == pytest.approx(1.063125, rel=1e-12)


def test_cone_bending_hand_calculation():
    # alpha = 60 deg, mu = 0.15: xi = (0.866025 + 0.075) / (0.5 - 0.129904) = 2.542651
    xi = slope_factor(60.0, 0.15)
    assert xi == pytest.approx(2.542651, rel=1e-6)
    # h = 0.3, D = 10, D_T = 5, sigma_f = 0.7 MPa, E = 5 GPa
    # (1026 * 9.81 * 0.3^5 / 5e9)^(1/4) = 8.363020e-3 m
    # H_B = 0.68 * 2.542651 * 0.7e6 * 8.363020e-3 = 10121.78 N/m
    # Z = 5 / (2 cos 60) = 5 m; H_R = 2.542651 * 900 * 9.81 * 0.3 * 5 = 33673.60 N/m
    # F = 10 * (10121.78 + 33673.60) = 0.437954 MN (hand values to 6-7 figures: rel. 1e-5)
    est = cone_bending(0.3, 10.0, 5.0, 60.0, 0.15, 0.7, 5.0)
    assert est.parameters["Z_m"] == pytest.approx(5.0, rel=1e-12)
    assert est.parameters["breaking_mn"] == pytest.approx(0.1012178, rel=1e-5)
    assert est.parameters["ride_up_mn"] == pytest.approx(0.3367360, rel=1e-5)
    # 1e-5: the hand values above are given to 6-7 figures
    assert est.force_mn == pytest.approx(0.437954, rel=1e-5)
    assert math.isinf(slope_factor(80.0, 0.3)), "a slope steeper than atan(1/mu) locks"


def test_break_frequency():
    # v = 0.5 m/s, h = 0.25 m, K = 5: f = 0.5 / 1.25 = 0.4 Hz
    assert break_frequency(0.5, 0.25, 5.0) == pytest.approx(0.4, rel=1e-12)


@pytest.mark.parametrize("ratio, arrives, vibration, level", [
    (0.0, False, False, "none"), (0.3, True, False, "low"), (0.5, True, False, "moderate"),
    (0.79, True, False, "moderate"), (0.8, True, False, "high"), (1.0, True, False, "severe"),
    (0.2, True, True, "high"), (1.5, True, True, "severe")])
def test_risk_levels(ratio, arrives, vibration, level):
    assert risk_level(ratio, arrives, vibration) == level


def _series(conc, thick, speed):
    n = len(conc)
    return SiteSeries([f"1999-02-08T{6 + k:02d}:00:00Z" for k in range(n)], np.array(conc, float),
                      np.array(thick, float), np.array(conc, float) * np.nan_to_num(thick), np.array(speed, float),
                      np.zeros(n))


def test_assessment_uses_design_ice_and_flags_vibration():
    vertical = Platform(name="JZ20-2", lon=121.8, lat=40.5, width_m=1.5, design_thickness_m=0.5)
    series = _series([0.0, 0.5, 0.9], [np.nan, 0.30, 0.35], [np.nan, 0.2, 0.4])
    entry = assess_platform(vertical, series, 900.0, 1026.0)
    assert entry["first_arrival"] == "1999-02-08T07:00:00Z"
    # the largest input values passed through float(): exact under approx's default rel 1e-6
    assert entry["max_thickness_m"] == pytest.approx(0.35)
    assert entry["max_drift_speed_m_s"] == pytest.approx(0.4)
    expected = iso19906_vertical(0.35, 1.5).force_mn / iso19906_vertical(0.5, 1.5).force_mn
    assert entry["load_ratio"] == pytest.approx(expected, rel=1e-12)
    # ratio = F(0.35 m) / F(0.5 m) = 1.175869 / 1.494192 = 0.787 -> moderate
    assert 0.5 <= expected < 0.8
    assert entry["risk_level"] == "moderate"
    cone = Platform(name="JZ9-3", lon=121.8, lat=40.6, structure="cone", width_m=10.0, natural_frequency_hz=0.3)
    # at v = 0.4 m/s, h = 0.35 m the band is 0.163 .. 0.286 Hz: f_n = 0.3 is within 20 %
    entry = assess_platform(cone, series, 900.0, 1026.0)
    assert entry["ice_induced_vibration"]["flagged"] is True
    assert entry["risk_level"] in ("high", "severe")
    no_ice = assess_platform(vertical, _series([0.0, 0.1], [np.nan, np.nan], [np.nan, np.nan]), 900.0, 1026.0)
    assert no_ice["risk_level"] == "none" and no_ice["first_arrival"] is None


def _timed_series(hours, conc):
    """A site series at the given hours after 1999-02-08T06:00Z, thickness 0.3 m and 0.2 m/s where A > 0."""
    times = [str(np.datetime64("1999-02-08T06:00:00") + np.timedelta64(int(h * 60), "m")) + "Z" for h in hours]
    conc = np.array(conc, float)
    thick = np.where(conc > 0, 0.3, np.nan)
    return SiteSeries(times, conc, thick, conc * np.nan_to_num(thick), np.where(conc > 0, 0.2, np.nan),
                      np.zeros(conc.size))


@pytest.mark.parametrize("hours, conc, expected", [
    # hourly output over 2 h with ice throughout: 2 h, not the 3 output times
    ([0, 1, 2], [0.9, 0.9, 0.9], 2.0),
    # 3-hourly output over 10 h (records at 0, 3, 6, 9 and the end): ice throughout is 10 h
    ([0, 3, 6, 9, 10], [0.5] * 5, 10.0),
    # the same schedule, ice at 3 h and 6 h only: shares 0-1.5-4.5-7.5-9.5-10 give 3 + 3 h
    ([0, 3, 6, 9, 10], [0.0, 0.5, 0.5, 0.1, 0.0], 6.0),
    # ice at the first and last records only: half an interval inwards each
    ([0, 3, 6], [0.5, 0.0, 0.5], 3.0),
    ([0, 1, 2], [0.0, 0.1, 0.0], 0.0),
])
def test_hours_with_ice_follow_the_output_spacing(hours, conc, expected):
    vertical = Platform(name="JZ20-2", lon=121.8, lat=40.5, width_m=1.5)
    entry = assess_platform(vertical, _timed_series(hours, conc), 900.0, 1026.0)
    # sums of half-hour multiples: exact in binary floating point
    assert entry["hours_with_ice"] == expected
