"""forecast.bench.bohai_cap on the seed case (49 particles): the cap sweep from a saved state,
a checkpoint folder read as a state, and the error profile of one solve."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forecast.bench import bohai_cap as bc
from forecast.bench import bohai_peak as bp

SEED = Path(__file__).resolve().parents[3] / "samples" / "liaodong_1999" / "scene.toml"


@pytest.fixture(scope="module")
def seed_state(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cap") / "seed-1h.pkl"
    bp.capture_state(1.0, path, scene=SEED)
    return path


def test_cap_sweep_counts_and_errors(seed_state):
    # a cap of 3 is far below the seed's 20-40 iterations a step at its 1e-4 m/s bound, so every
    # solve ends at it and the products move against the tight run; at 500 the scene's
    # numerics meet their bound and stay closer (the tight run is the same scene at 1e-6 m/s)
    tight = ("numerics.mevp_error_tolerance=1e-6", "numerics.mevp_max_iterations=3000")
    r = bc.cap_sweep(seed_state, 1.0, caps=(500, 3), tight=tight, scene=SEED)
    assert set(r["runs"]) == {"cap 500", "cap 3", "tight"}
    capped = r["runs"]["cap 3"]
    assert capped["solves"]["solves"] > 0 and capped["solves"]["capped"] == capped["solves"]["solves"]
    # accepted iterations: the solves' own, less the attempts the step splitter threw away
    assert 0 < capped["mevp_iterations"] <= capped["solves"]["iterations"]
    assert r["runs"]["cap 500"]["solves"]["capped"] < r["runs"]["cap 500"]["solves"]["solves"]
    assert "against_tight" not in r["runs"]["tight"] and r["runs"]["tight"]["cpu_of_tight"] == 1.0
    scene_err = r["runs"]["cap 500"]["against_tight"]["max_relative"]
    cap_err = capped["against_tight"]["max_relative"]
    assert np.isfinite(scene_err) and cap_err > scene_err
    table = bc.table_markdown(r)
    assert table.count("\n") == 4 and "| cap 3 |" in table


def test_checkpoint_folder_is_read_as_a_state(tmp_path, seed_state):
    from forecast.pipeline import run_forecast
    from forecast.scene import load_scene

    # a checkpoint as an interrupted run leaves it: the run's .work/checkpoint folder
    scene = load_scene(SEED, ["duration_hours=2", "output.checkpoint_interval_hours=1"])
    out = tmp_path / "run"
    with pytest.raises(RuntimeError):
        def stop(fraction, message):   # past the +1 h checkpoint, as a killed run would be
            if message.startswith("simulate ") and float(message.split()[1]) >= 1.5:
                raise RuntimeError("stopped")
        run_forecast(scene, out, progress=stop)
    folder = out / ".work" / "checkpoint"
    assert (folder / "checkpoint.nc").is_file()
    path = bc.state_file(folder, tmp_path)
    import pickle
    with open(path, "rb") as fh:
        saved = pickle.load(fh)
    assert saved["iteration"] > 0 and "state.x" in saved["arrays"]
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        bc.state_file(tmp_path / "empty", tmp_path)


def test_error_profile_of_one_solve(seed_state):
    p = bc.error_profile(seed_state, scene=SEED, extra=("numerics.mevp_max_iterations=12",))
    assert p["solved"] and p["cap"] == 12
    shares = [p["top"][f]["share_of_E2"] for f in ("0.001", "0.01", "0.05", "0.1", "0.3")]
    assert all(0.0 <= a <= b <= 1.0 for a, b in zip(shares, shares[1:]))   # nested top sets
    # the profile's alpha_k |V^N - V^(N-1)|, from two re-solves and the recorded alpha_k, is the
    # kernel's own untrimmed E_N of its last iteration: the same terms summed in another order
    # (rounding, about 1e-15 relative; 1e-9 leaves room for the sum over a few thousand terms)
    assert p["untrimmed_m_s"] > 0
    assert p["untrimmed_m_s"] == pytest.approx(p["last_error_history_m_s"], rel=1e-9)
