"""The hold of the mEVP fallback c~ (forecast.skips.RelaxationHold): after a solve at the
small c~ is redone at the fallback c~, the next steps solve at the fallback directly, then
one step tries the small c~ again; recorded in run.json; numerics.mevp_fallback_hold = 0
keeps the redo of every step."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from forecast.pipeline import run_forecast
from forecast.scene import load_scene
from forecast.simulation import Bookkeeping
from forecast.skips import RelaxationHold
from solver.rheology import make_rheology

from .test_pipeline import write_scene_folder
from .test_pipeline_skips import _model

# an error bound no solve of 20 iterations reaches: every solve at c~ 0.2 is redone at 0.5
UNREACHABLE = ("numerics.mevp_error_tolerance=1e-12", "numerics.mevp_max_iterations=20",
               "numerics.mevp_adapt_residual=0", "numerics.free_drift_below_m_s=0")


@pytest.fixture(scope="module")
def inputs_dir(tmp_path_factory):
    return write_scene_folder(tmp_path_factory.mktemp("hold"))


def _diag(redone: int, iterations: int = 500, first: int = 30):
    return SimpleNamespace(mevp_fallbacks=redone, mevp_fallback_iterations=first * redone,
                           iterations=iterations + first * redone, substeps=1)


def _hold(steps=3):
    return RelaxationHold(steps, held=SimpleNamespace(alpha_scale=0.5, max_iterations=500), base_alpha_scale=0.2)


def _advance(hold, book, redone: bool, held_iterations: int = 500) -> bool:
    """One viscous-plastic step: True when it ran held. ``redone``: a solve at the small c~
    would be redone; ``held_iterations``: what a held solve takes (500: the cap)."""
    held = hold.holding(book)
    hold.after(book, [_diag(0, held_iterations) if held else _diag(int(redone), 200)], held)
    return held


def test_a_redo_holds_the_fallback_then_tries_the_small_relaxation():
    hold, book = _hold(3), Bookkeeping()
    assert not _advance(hold, book, redone=False) and book.relaxation_hold_left == 0
    assert not _advance(hold, book, redone=True)            # redone: the next 3 steps are held
    assert [_advance(hold, book, redone=True) for _ in range(3)] == [True] * 3
    assert book.relaxation_probe == 1 and not hold.holding(book)
    assert not _advance(hold, book, redone=True)            # the try is redone: held again
    assert book.relaxation_hold_left == 3 and book.hold_probes_redone == 1
    assert [_advance(hold, book, redone=False) for _ in range(3)] == [True] * 3
    assert not _advance(hold, book, redone=False)           # the try converges: no hold
    assert book.relaxation_hold_left == 0 and book.relaxation_probe == 0
    assert not _advance(hold, book, redone=False)
    assert not _advance(hold, book, redone=True) and book.relaxation_hold_left == 3
    assert (book.held_steps, book.hold_starts, book.hold_probes, book.hold_probes_redone) == (6, 3, 2, 1)
    assert book.holds_ended_early == 0


def test_a_held_solve_under_the_cap_ends_the_hold():
    hold, book = _hold(5), Bookkeeping()
    _advance(hold, book, redone=True)
    assert _advance(hold, book, redone=True, held_iterations=500)   # at the cap: still stalling
    assert book.relaxation_hold_left == 4
    assert _advance(hold, book, redone=True, held_iterations=320)   # met the bound before the cap
    assert book.relaxation_hold_left == 0 and book.holds_ended_early == 1 and book.relaxation_probe == 1
    assert not _advance(hold, book, redone=False)                   # the next step tries c~ 0.2
    assert book.hold_probes == 1 and book.hold_probes_redone == 0
    # a CFL-split step: two solves, each under the cap
    assert hold.converged([SimpleNamespace(iterations=900, substeps=2)])
    assert not hold.converged([SimpleNamespace(iterations=1000, substeps=2)])


def test_only_the_error_rule_with_a_larger_fallback_holds():
    error = make_rheology("viscous-plastic", stopping="error", error_tolerance=1e-4, alpha_scale=0.2)
    hold = RelaxationHold.for_rheology(error, 20)
    assert hold is not None and hold.held.alpha_scale == 0.5 and hold.held.fallback_alpha_scale == 0.5
    assert error.alpha_scale == 0.2                      # the scene's rheology itself is unchanged
    assert RelaxationHold.for_rheology(error, 0) is None
    assert RelaxationHold.for_rheology(make_rheology("viscous-plastic", stopping="increment"), 20) is None
    assert RelaxationHold.for_rheology(make_rheology("viscous-plastic", stopping="error", alpha_scale=0.5), 20) is None
    assert RelaxationHold.for_rheology(make_rheology("free-drift"), 20) is None


def test_held_steps_are_the_redo_without_the_stalled_attempt(inputs_dir):
    """On the small scene every solve is redone: with the hold the step after the first redo
    solves at c~ 0.5 directly, the same solve the redo runs, so the same state to the bit
    with the first attempt's iterations saved."""
    held, dt = _model(inputs_dir, *UNREACHABLE, "numerics.mevp_fallback_hold=3")
    plain, _ = _model(inputs_dir, *UNREACHABLE, "numerics.mevp_fallback_hold=0")
    assert plain.relaxation_hold is None and "mevp_fallback_hold" not in plain.book.as_dict()["skips"]
    for k in range(2):
        held.step(k, dt)
        plain.step(k, dt)
    np.testing.assert_array_equal(held.state.u, plain.state.u)
    np.testing.assert_array_equal(held.state.x, plain.state.x)
    assert plain.book.solver_iterations == 2 * 40 and held.book.solver_iterations == 40 + 20
    assert held.dynamics.rheology.alpha_scale == 0.2     # restored after the held step
    for k in range(2, 6):
        held.step(k, dt)
        plain.step(k, dt)
    # steps 1-3 held (at the cap: the hold goes on), step 4 tries c~ 0.2 (redone), step 5 held again
    assert (held.book.held_steps, held.book.fallback_solves, held.book.hold_probes_redone) == (4, 2, 1)
    assert plain.book.fallback_solves == 6 and plain.book.held_steps == 0
    assert plain.book.fallback_discarded_iterations == 6 * 20
    assert held.book.relaxation_hold_left == 2 and held.book.holds_ended_early == 0


def test_run_json_records_the_hold(inputs_dir, tmp_path):
    sets = ["physics.thermodynamics=false", "duration_hours=0.25", "output.checkpoint_interval_hours=0",
            'output.products=["report.json"]', *UNREACHABLE]
    run_forecast(load_scene(inputs_dir / "scene.toml", sets + ["numerics.mevp_fallback_hold=4"]), tmp_path / "on")
    run_forecast(load_scene(inputs_dir / "scene.toml", sets + ["numerics.mevp_fallback_hold=0"]), tmp_path / "off")
    record = json.loads((tmp_path / "on" / "run.json").read_text())["bookkeeping"]["skips"]["mevp_fallback_hold"]
    assert record["status"] == "applied" and record["hold_steps"] == 4 and record["held_steps"] > 0
    assert (record["alpha_scale"], record["fallback_alpha_scale"]) == (0.2, 0.5)
    assert record["redone_solves"] > 0 and record["redone_solves_discarded_iterations"] == 20 * record["redone_solves"]
    assert "numerics.mevp_fallback_hold = 4" in record["reason"]
    off = json.loads((tmp_path / "off" / "run.json").read_text())["bookkeeping"]
    assert "mevp_fallback_hold" not in off["skips"]
    assert off["fallback_solves"] == off["dynamics_steps"] and off["held_steps"] == 0


def test_bookkeeping_round_trip_keeps_the_hold():
    """Checkpoints carry the hold's state (a resumed run holds where the first left off)."""
    book = Bookkeeping(relaxation_hold_left=5, relaxation_probe=0, held_steps=3, holds_ended_early=1,
                       skips={"mevp_fallback_hold": _hold(4).describe()})
    again = Bookkeeping.from_dict(json.loads(json.dumps(book.as_dict())))
    assert again.relaxation_hold_left == 5 and again.as_dict() == book.as_dict()
