"""forecast.bench.bohai_bound: the per-solve counts and the final-state difference (no solver run)."""
from __future__ import annotations

import math

import numpy as np

from forecast.bench import bohai_bound as bb


def _solve(iterations, fallback=0, estimate=1e-4, cap=500):
    return {"iterations": iterations, "fallback": fallback, "estimate": estimate, "cap": cap}


def test_solve_summary_counts_redone_capped_and_above_bound():
    solves = [_solve(160, estimate=1.9e-4),                  # clean, under the bound
              _solve(720, fallback=220, estimate=3.6e-4),    # stalled at 220, redo ran to the 500 cap
              _solve(500, estimate=4.0e-4),                  # a held solve at the cap
              _solve(610, fallback=220, estimate=1.9e-4)]    # redone, met the bound at 390
    s = bb.solve_summary(solves, 2e-4)
    assert s["solves"] == 4 and s["iterations"] == 160 + 720 + 500 + 610
    assert s["redone"] == 2 and s["discarded_iterations"] == 440
    assert s["capped"] == 2 and s["above_bound"] == 2
    assert s["median_estimate"] == np.median([1.9e-4, 3.6e-4, 4.0e-4, 1.9e-4])
    # the same solves judged against a looser bound: none above it
    assert bb.solve_summary(solves, 5e-4)["above_bound"] == 0


def test_solve_summary_of_no_solves():
    s = bb.solve_summary([], 2e-4)
    assert s["solves"] == s["iterations"] == s["capped"] == 0 and math.isnan(s["median_estimate"])


def test_state_difference_over_particles_alive_in_both():
    b = {"u": np.array([0.3, 0.4, 9.0]), "v": np.zeros(3), "x": np.zeros(3), "y": np.zeros(3),
         "alive": np.array([True, True, True])}
    a = {"u": np.array([0.3, 0.4 + 3e-4, 0.0]), "v": np.array([4e-4, 0.0, 0.0]), "x": np.array([0.0, 2.0, 50.0]),
         "y": np.zeros(3), "alive": np.array([True, True, False])}
    d = bb.state_difference(a, b)
    assert d["particles"] == 2
    assert math.isclose(d["velocity_rms_m_s"], math.sqrt((4e-4 ** 2 + 3e-4 ** 2) / 2))
    assert math.isclose(d["velocity_max_m_s"], 4e-4)
    assert math.isclose(d["position_rms_m"], math.sqrt(2.0)) and d["position_max_m"] == 2.0
    assert d["moved_over_1_m"] == 1
    assert math.isclose(d["rms_speed_m_s"], math.sqrt((0.09 + 0.16) / 2))


def test_bound_sets_and_registration():
    from forecast.bench import discover

    assert bb.bound_sets(5e-4) == ("numerics.mevp_error_tolerance=0.0005",)
    assert bb.BOUNDS[0] == 2e-4 and "numerics.mevp_error_tolerance=5e-5" in bb.TIGHT
    assert discover()["bohai-bound"] is bb.bohai_bound
