"""forecast.bench.bohai_peak: a replay from a captured state is the continuous run, and the
logging wrappers leave the product classes as they were (the seed scene, 49 particles)."""
from __future__ import annotations

import numpy as np
import pytest

from forecast import simulation as fsim
from forecast.bench import bohai_peak as bp
from forecast.bench.compare_runs import compare_runs
from solver.rheology import viscous_plastic as vp

SEED = bp.ROOT / "samples" / "liaodong_1999" / "scene.toml"
# fixed 300 s steps, so that the capture (no writers) and the replay (hourly writers) take the same steps
FIXED = ("numerics.dt_max_factor=1",)


def _originals():
    return vp.ViscousPlastic.__dict__["solve"], fsim.ForecastModel.__dict__["step"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bohai_peak")
    before = _originals()
    half = bp.capture_state(0.5, tmp / "half.pkl", FIXED, scene=SEED)
    whole = bp.capture_state(1.0, tmp / "whole.pkl", FIXED, scene=SEED)
    replayed = bp.replay(tmp / "half.pkl", 0.5, tmp / "replay", FIXED, scene=SEED)
    again = bp.replay(tmp / "half.pkl", 0.5, tmp / "again", FIXED, scene=SEED)
    return {"before": before, "half": half, "whole": whole, "replay": replayed, "again": again, "tmp": tmp}


def test_replay_is_the_continuous_run(runs):
    half, whole, rep = runs["half"], runs["whole"], runs["replay"]
    assert half["iteration"] == 6 and whole["iteration"] == 12
    assert rep["start_iteration"] == 6 and rep["end_iteration"] == 12 and rep["dynamics_steps"] == 6
    for name in bp.STATE_FIELDS:
        assert np.array_equal(rep["state"][name], whole["state"][name], equal_nan=True), name
    continuous = [s["iterations"] for s in whole["log"]["solves"]]
    assert continuous[:len(half["log"]["solves"])] == [s["iterations"] for s in half["log"]["solves"]]
    assert rep["solve_iterations"] == continuous[len(half["log"]["solves"]):]
    assert rep["mevp_iterations"] == whole["solver_iterations"] - half["solver_iterations"] > 0
    assert sum(h["iterations"] for h in rep["per_hour"].values()) == rep["mevp_iterations"]


def test_replays_are_deterministic(runs):
    rep, again = runs["replay"], runs["again"]
    assert rep["solve_iterations"] == again["solve_iterations"]
    assert compare_runs(runs["tmp"] / "replay", runs["tmp"] / "again").identical


def test_wrappers_are_removed(runs):
    assert _originals() == runs["before"]
    assert "bohai_peak" not in vp.ViscousPlastic.solve.__module__
    assert "bohai_peak" not in fsim.ForecastModel.step.__module__


def test_wrappers_are_removed_after_an_error():
    before = _originals()
    with pytest.raises(RuntimeError):
        with bp.instrumented() as log:
            assert _originals() != before
            assert log == {"solves": [], "steps": []}
            raise RuntimeError("inside")
    assert _originals() == before


def test_benchmark_is_registered():
    from forecast.bench import discover

    assert discover()["bohai-peak"] is bp.bohai_peak
