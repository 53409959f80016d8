"""``icedrift bench scaling``: the two configurations it measures and the keys it reports
(behaviour only: no timing is asserted)."""
from __future__ import annotations

import math

import pytest

from forecast.bench import scaling
from forecast.scene import Numerics


def test_forecast_configuration_is_the_scene_default():
    rheology, kernel, corrected = scaling.forecast_dynamics()
    num = Numerics()
    assert rheology.stopping == num.mevp_stopping == "error"
    # stress_solver passes these floats to ViscousPlastic unchanged: compared exactly
    assert rheology.error_tolerance == num.mevp_error_bound()
    assert rheology.alpha_scale == num.mevp_relaxation()
    assert rheology.tolerance == num.mevp_tolerance
    assert rheology.max_iterations == num.mevp_max_iterations
    assert rheology.method == num.rheology_method
    assert kernel == num.kernel and corrected == num.gradient_correction
    # the fallback c~ and the stall test are in force under the error rule
    assert rheology.fallback_alpha_scale > rheology.alpha_scale and rheology.stall_window > 0


def test_pinned_forecast_model_runs_exactly_the_pinned_count():
    rheology, _, _ = scaling.forecast_dynamics()
    pinned = scaling._forecast_model(10).rheology
    assert pinned.min_iterations == pinned.max_iterations == 10
    assert pinned.fallback_alpha_scale is None and pinned.stall_window == 0
    # the same active set as the unpinned forecast solve
    # _forecast_model copies rheology.tolerance into active_set_bound: compared exactly
    assert pinned.active_set_bound == rheology.tolerance
    assert pinned.stopping == "error" and pinned.alpha_scale == rheology.alpha_scale


def test_steps_per_size():
    assert all(scaling.steps_for(n) >= 3 for n in scaling.SIZES if n <= 160_000)
    assert scaling.steps_for(1_000_000) >= 1
    assert set(scaling.QUICK_SIZES) <= set(scaling.SIZES)


def test_measure_reports_both_configurations():
    out = scaling.measure(49, 1)
    assert out["particles"] == 49
    # the keys of every earlier run, kept
    for key in ("neighbours_per_particle", "iteration_cpu_ns_per_particle", "iteration_ns_per_particle",
                "fixed_us_per_particle", "default_iterations", "default_cpu_us_per_particle_step",
                "default_us_per_particle_step", "default_step_s", "default_step_cpu_s"):
        assert math.isfinite(out[key]), key
    assert out["pinned_low_iterations"] == 10 and out["pinned_high_iterations"] == 60
    assert out["forecast_pinned_low_iterations"] == 10 and out["forecast_pinned_high_iterations"] == 60
    # the forecast's numerics
    for key in ("forecast_iterations", "forecast_iteration_cpu_ns_per_particle", "forecast_cpu_us_per_particle_step",
                "forecast_us_per_particle_step", "forecast_fixed_cpu_us_per_particle", "forecast_step_cpu_s",
                "forecast_neighbours_per_particle", "forecast_peak_rss_mb_so_far"):
        assert math.isfinite(out[key]), key
    assert out["forecast_steps"] == 1 and out["forecast_solves"] == 1
    assert out["forecast_iterations_per_step"] == [out["forecast_iterations"]]
    assert 0 < out["forecast_iterations"] <= 2 * out["forecast_max_iterations"]
    for key in ("forecast_fallbacks", "forecast_stalls", "forecast_first_capped", "forecast_unmet",
                "forecast_splitter_would_redo"):
        assert 0 <= out[key] <= 1, key
    assert out["forecast_stalls"] <= out["forecast_fallbacks"]
    # measure reports float(model.rheology.<field>) of the same default Numerics: exact under approx's default rel 1e-6
    assert out["forecast_error_tolerance"] == pytest.approx(Numerics().mevp_error_bound())
    assert out["forecast_alpha_scale"] == pytest.approx(Numerics().mevp_relaxation())
    assert 0.0 <= out["forecast_active_fraction"] <= 1.0
    # met the bound: the estimate ended below it
    if not out["forecast_unmet"]:
        assert out["forecast_error_estimate_max"] < out["forecast_error_tolerance"]


def test_summary_of_rows(monkeypatch):
    def fake(n, steps, timeout):
        return {"particles": n, "iteration_ns_per_particle": 100.0 + n, "forecast_iterations": 10.0 + n,
                "forecast_cpu_us_per_particle_step": 1.0, "forecast_fallbacks": 1, "forecast_stalls": 0}

    monkeypatch.setattr(scaling, "run_in_process", fake)
    result = scaling.scaling_benchmark(True)
    sizes = scaling.QUICK_SIZES
    assert [r["particles"] for r in result["rows"]] == list(sizes)
    assert result["largest"] == sizes[-1]
    assert result["forecast_iterations_at_smallest"] == 10.0 + sizes[0]
    assert result["forecast_iterations_at_largest"] == 10.0 + sizes[-1]
    assert result["forecast_fallbacks"] == len(sizes) and result["forecast_stalls"] == 0
