"""Skips and adaptations around the solver (forecast.skips): each triggers where it
should, is recorded for run.json with its reason, and does what its criterion claims."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from forecast.pipeline import ingest, run_forecast, seed
from forecast.scene import load_scene
from forecast.simulation import Bookkeeping, build_model
from forecast.skips import stress_speed_bound

from .test_pipeline import write_scene_folder

STEPS = 30  # 30 min at dt 60 s: the spin-up is over (e-folding about 6 min)


@pytest.fixture(scope="module")
def inputs_dir(tmp_path_factory) -> Path:
    return write_scene_folder(tmp_path_factory.mktemp("skips"))


def _model(folder, *sets):
    scene = load_scene(folder / "scene.toml", ["physics.thermodynamics=false", "duration_hours=1", *sets])
    inputs = ingest(scene)
    state, _ = seed(scene, inputs)
    return build_model(scene, inputs, state), scene.numerics.dt_dynamics


def _run(folder, *sets, steps=STEPS):
    model, dt = _model(folder, *sets)
    velocities = []
    for k in range(steps):
        model.step(k, dt)
        velocities.append(np.stack([model.state.u, model.state.v]))
    return model, np.array(velocities)


def test_weak_ice_runs_as_free_drift_and_is_recorded(inputs_dir):
    weak = "physics.ice_strength=0.01"   # P = 0.01 N/m2 per m: the bound is 4e-4 m/s
    auto, _ = _run(inputs_dir, weak)
    free, _ = _run(inputs_dir, weak, "physics.rheology=free-drift")
    record = auto.book.as_dict()["skips"]["rheology_active_set"]
    assert record["status"] == "applied" and record["free_drift_steps"] == STEPS and record["rheology_steps"] == 0
    assert "numerics.free_drift_below_m_s = 0.001 m/s" in record["reason"]
    assert auto.book.solver_iterations == free.book.solver_iterations   # no mEVP pseudo-iterations
    # it ran the free-drift model itself: the same arithmetic, so bit-identical
    np.testing.assert_array_equal(auto.state.x, free.state.x)
    np.testing.assert_array_equal(auto.state.u, free.state.u)


def test_strong_ice_keeps_the_rheology(inputs_dir):
    model, _ = _run(inputs_dir, steps=3)
    record = model.book.as_dict()["skips"]["rheology_active_set"]
    assert record["status"] == "not applied" and record["rheology_steps"] == 3
    assert model.book.solver_iterations > 0
    # 35 cm of ice at concentration 0.9: P = 1e4 * 0.315 * exp(-2) = 426 N/m
    assert 0.1 < model.book.stress_bound_max_m_s < 1.0


@pytest.mark.parametrize("strength", ["1", "10"])
def test_the_stress_bound_bounds_the_effect_of_stress(inputs_dir, strength):
    """Viscous-plastic runs at strength P0 and at a negligible 1e-6 N/m2 differ, at every
    step, by less than sqrt(2 max(P/l) / (rho_w C_w)), the criterion's claim."""
    strong, u_strong = _run(inputs_dir, f"physics.ice_strength={strength}", "numerics.free_drift_below_m_s=0")
    _, u_none = _run(inputs_dir, "physics.ice_strength=1e-6", "numerics.free_drift_below_m_s=0")
    bound = stress_speed_bound(strong.state, strong.dynamics.params)
    effect = np.abs(u_strong - u_none).max()
    assert 0.0 < effect <= bound


def test_the_verdict_is_re_evaluated(inputs_dir):
    """Every check re-reads the state: lowering the threshold below the bound mid-run
    switches the stress solver back on at the next check."""
    model, dt = _model(inputs_dir, "physics.ice_strength=0.01")
    every = model.stress_bound.check_every
    for k in range(every):
        model.step(k, dt)
    model.stress_bound.threshold_m_s = 1e-9
    for k in range(every, 2 * every):
        model.step(k, dt)
    record = model.book.as_dict()["skips"]["rheology_active_set"]
    assert (record["free_drift_steps"], record["rheology_steps"], record["switches"]) == (every, every, 1)


def test_unconverged_mevp_steps_are_redone_and_closer_to_converged(inputs_dir):
    """A cap of 10 iterations leaves mEVP above 5e-5 m/s in this compact ice: the adapted
    run redoes those steps (recorded) and ends nearer the converged run than the capped one."""
    capped, _ = _run(inputs_dir, "numerics.mevp_max_iterations=10", "numerics.max_step_splits=0",
                     "numerics.mevp_adapt_residual=0")
    adapted, _ = _run(inputs_dir, "numerics.mevp_max_iterations=10")
    converged, _ = _run(inputs_dir, 'numerics.mevp_stopping="increment"', "numerics.mevp_tolerance=1e-9",
                        "numerics.mevp_max_iterations=5000")
    record = adapted.book.as_dict()["skips"]["mevp_step_splitting"]
    assert record["status"] == "applied" and record["adapted_steps"] > 0 and record["substeps_run"] > 0
    assert "mevp_step_splitting" not in capped.book.as_dict()["skips"]
    assert converged.book.split_steps == 0
    error = {name: np.abs(np.hypot(m.state.x - converged.state.x, m.state.y - converged.state.y)).max()
             for name, m in (("capped", capped), ("adapted", adapted))}
    # measured: 61 m capped against 5.4 m adapted after 30 min (docs/bench/pipeline.md); half is a wide margin
    assert error["adapted"] < 0.5 * error["capped"]


def test_after_an_unresolved_split_the_next_steps_are_kept_unsplit(inputs_dir):
    """A limit no split can meet (2 iterations, 1e-9 m/s): the first step is tried at every
    split and kept above the limit; the next SPLIT_HOLD_STEPS steps are kept as solved
    instead of paying 15 more capped solves each for the same outcome; then a step tries
    again. Steps where a split meets the limit are unaffected (the Bohai storm's 96 h have
    no unresolved split, docs/bench/bohai-96h.md; the seed case splits no step)."""
    from forecast.skips import SPLIT_HOLD_STEPS

    steps = SPLIT_HOLD_STEPS + 3
    model, _ = _run(inputs_dir, "numerics.mevp_max_iterations=2", 'numerics.mevp_stopping="increment"',
                    "numerics.mevp_tolerance=1e-9", "numerics.mevp_adapt_residual=1e-9",
                    "numerics.free_drift_below_m_s=0", steps=steps)
    book = model.book
    # step 1 and step SPLIT_HOLD_STEPS + 2 are split (unresolved, each starting a hold); the
    # SPLIT_HOLD_STEPS between them and the last one are kept unsplit
    assert (book.split_steps, book.split_unresolved) == (2, 2)
    assert book.split_skipped == steps - 2
    record = book.as_dict()["skips"]["mevp_step_splitting"]
    assert record["kept_unsplit_after_unresolved"] == steps - 2
    assert record["hold_steps_after_unresolved"] == SPLIT_HOLD_STEPS
    assert any("kept unsplit" in message for message in book.warnings)


def test_bookkeeping_round_trip_keeps_the_verdict():
    """Checkpoints carry the counts and the current verdict (bit-identical resume)."""
    book = Bookkeeping(free_drift_steps=5, free_drift_now=1, split_steps=2, largest_split=4,
                       skips={"rheology_active_set": {"threshold_m_s": 1e-3, "checked_every_steps": 10}})
    again = Bookkeeping.from_dict(json.loads(json.dumps(book.as_dict())))
    assert again.free_drift_now == 1 and again.as_dict() == book.as_dict()


def test_run_json_records_the_skips(inputs_dir, tmp_path):
    scene = load_scene(inputs_dir / "scene.toml", [
        "physics.thermodynamics=false", "duration_hours=0.25", "output.checkpoint_interval_hours=0",
        "physics.ice_strength=0.01", 'output.products=["report.json"]'])
    run_forecast(scene, tmp_path / "out")
    skips = json.loads((tmp_path / "out" / "run.json").read_text())["bookkeeping"]["skips"]
    assert skips["rheology_active_set"]["status"] == "applied"
    assert skips["mevp_step_splitting"]["status"] == "not applied"
    assert skips["neighbour_skin"]["status"] == "not applied"      # VP scene: lists rebuilt every step
    assert skips["products"]["status"] == "applied" and "report.html" not in skips["products"]["asked"]
    assert skips["retired_particles"]["status"] == "not applied"
    assert skips["tidal_constituents"]["status"] == "not applied"  # every test constituent is above 1 mm/s


def test_mevp_active_set_is_counted_for_run_json(inputs_dir):
    """The per-particle active set inside mEVP (solver.rheology.viscous_plastic) is
    counted per particle-step: all of it left at free drift when the ice has almost no
    strength (with the scene-level switch off, so mEVP runs), none of it when strong."""
    weak, _ = _run(inputs_dir, "physics.ice_strength=1e-6", "numerics.free_drift_below_m_s=0", steps=3)
    record = weak.book.as_dict()["skips"]["mevp_active_set"]
    assert record["status"] == "applied" and record["bound_m_s"] == 1e-6   # the mEVP tolerance
    assert record["free_drift_particle_steps"] > 0 and record["free_drift_fraction"] == 1.0
    strong, _ = _run(inputs_dir, steps=3)
    record = strong.book.as_dict()["skips"]["mevp_active_set"]
    assert record["status"] == "not applied" and record["iterated_particle_steps"] == 3 * strong.state.n_alive


def test_mevp_stopping_keys_reach_the_solver(inputs_dir):
    """numerics.mevp_stopping / mevp_error_tolerance / mevp_alpha_scale select the
    error-estimate stopping rule of docs/bench/mevp-relaxation.md; a bad value names its key."""
    model, _ = _model(inputs_dir, 'numerics.mevp_stopping="error"', "numerics.mevp_error_tolerance=1e-4",
                      "numerics.mevp_alpha_scale=0.3")
    rheology = model.dynamics.rheology
    assert (rheology.stopping, rheology.error_tolerance, rheology.alpha_scale) == ("error", 1e-4, 0.3)
    # the defaults: the error rule at 50 x mevp_tolerance with c~ 0.2; the increment rule with c~ 0.5
    default = _model(inputs_dir, "numerics.mevp_tolerance=1e-7")[0].dynamics.rheology
    # 50 x 1e-7 is an ulp off the literal 5e-6: approx's default rel 1e-6 absorbs it
    assert (default.stopping, default.error_tolerance, default.alpha_scale) == ("error", pytest.approx(5e-6), 0.2)
    increment = _model(inputs_dir, 'numerics.mevp_stopping="increment"')[0].dynamics.rheology
    assert (increment.stopping, increment.tolerance, increment.alpha_scale) == ("increment", 1e-6, 0.5)
    with pytest.raises(Exception, match="mevp_stopping"):
        load_scene(inputs_dir / "scene.toml", ['numerics.mevp_stopping="residual"'])
