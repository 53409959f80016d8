"""The Bohai storm's mEVP error bound: iterations and product error per bound (docs/bench/bohai-bound.md).

``icedrift bench bohai-bound`` replays the storm's costly hours (+5 to +8 h) from the
captured +5 h state of :mod:`forecast.bench.bohai_peak` once with a tight solve
(``numerics.mevp_error_tolerance`` 5e-5 m/s, up to 3,000 iterations) and once per bound of
:data:`BOUNDS` (the sample's other numerics unchanged), and gives per run the mEVP
iterations, the solves redone, capped and ended above their bound, and the products'
errors against the tight run in the measures of the Pareto bench
(:func:`forecast.bench.pareto.errors`: RMS thickness, mean thickness, concentration,
IIEE, mean end-point error, platform series, relative to the tight run's scales) plus
the final particle velocities' and positions' rms difference. Quick mode: capture +1 h,
replay 15 model minutes at the tight bound and at 2e-4 and 5e-4 m/s.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from . import benchmark

#: the bounds compared (m/s); 2e-4 was the sample's bound before docs/bench/bohai-bound.md
BOUNDS = (2e-4, 3e-4, 5e-4, 1e-3)
QUICK_BOUNDS = (2e-4, 5e-4)
#: the tight run every bound is compared with
TIGHT = ("numerics.mevp_error_tolerance=5e-5", "numerics.mevp_max_iterations=3000")


def bound_sets(bound: float) -> tuple[str, ...]:
    """The overrides of a replay at ``bound`` m/s."""
    return (f"numerics.mevp_error_tolerance={bound:g}",)


def solve_summary(solves: list[dict], bound: float) -> dict:
    """Counts over a replay's per-solve log (:func:`forecast.bench.bohai_peak.instrumented`):
    solves, iterations (discarded attempts included), solves redone at the fallback c~,
    solves whose last attempt ran to the cap, solves ending with the estimate at or above
    ``bound``, and the median final estimate and iterations."""
    n = len(solves)
    its = [int(s["iterations"]) for s in solves]
    last = [int(s["iterations"]) - int(s["fallback"]) for s in solves]
    est = np.array([float(s["estimate"]) for s in solves], float)
    finite = est[np.isfinite(est)]
    return {
        "solves": n,
        "iterations": int(sum(its)),
        "redone": int(sum(int(s["fallback"]) > 0 for s in solves)),
        "discarded_iterations": int(sum(int(s["fallback"]) for s in solves)),
        "capped": int(sum(k >= int(s["cap"]) for k, s in zip(last, solves))),
        "above_bound": int(np.sum(finite >= bound)),
        "median_estimate": float(np.median(finite)) if finite.size else float("nan"),
        "median_iterations": float(np.median(its)) if n else float("nan"),
    }


def state_difference(a: dict, b: dict) -> dict:
    """rms and largest difference of the particles' velocity (m/s) and position (m) between
    two final states (``final.npz`` of a replay), over the particles alive in both, and the
    rms speed of ``b`` for scale."""
    ok = np.asarray(a["alive"], bool) & np.asarray(b["alive"], bool)
    dv = np.hypot(np.asarray(a["u"])[ok] - np.asarray(b["u"])[ok], np.asarray(a["v"])[ok] - np.asarray(b["v"])[ok])
    dx = np.hypot(np.asarray(a["x"])[ok] - np.asarray(b["x"])[ok], np.asarray(a["y"])[ok] - np.asarray(b["y"])[ok])
    if not ok.any():
        return {"particles": 0}
    return {"particles": int(ok.sum()),
            "velocity_rms_m_s": float(np.sqrt(np.mean(dv ** 2))), "velocity_max_m_s": float(dv.max()),
            "position_rms_m": float(np.sqrt(np.mean(dx ** 2))), "position_max_m": float(dx.max()),
            "moved_over_1_m": int(np.sum(dx > 1.0)),
            "rms_speed_m_s": float(np.sqrt(np.mean(np.asarray(b["u"])[ok] ** 2 + np.asarray(b["v"])[ok] ** 2)))}


def products_difference(run_dir: Path, ref_dir: Path, scene_path: Path | None = None, sets=None) -> dict:
    """The Pareto bench's errors of one run folder's products against another's (the scene,
    for its platforms, loaded from ``scene_path`` with ``sets``; defaults: the Bohai storm
    with the replays' overrides)."""
    from forecast.scene import load_scene

    from . import bohai_peak as bp
    from .pareto import errors, read_products

    scene = load_scene(Path(scene_path or bp.SCENE), list(bp.REPLAY_BASE if sets is None else sets))
    return errors(read_products(Path(run_dir), scene), read_products(Path(ref_dir), scene))


def product_errors(run_dir: Path, ref_dir: Path, scene_path: Path | None = None, sets=None) -> dict:
    """:func:`products_difference` of a replay against the tight replay, and the final states'
    difference (``final.npz`` of each)."""
    err = products_difference(run_dir, ref_dir, scene_path, sets)
    with np.load(Path(run_dir) / "final.npz") as fa, np.load(Path(ref_dir) / "final.npz") as fb:
        diff = state_difference(dict(fa), dict(fb))
    return {"relative": err["relative"], "max_relative": err["max_relative"], "final_state": diff}


@benchmark("bohai-bound")
def bohai_bound(quick: bool) -> dict:
    """The storm's costly hours (+5 to +8 h; quick: +1 h for 15 minutes) replayed from a
    captured state at a tight mEVP bound and at each of :data:`BOUNDS`; counts, CPU, load and
    the products' errors against the tight run."""
    from . import bohai_peak as bp

    capture_h, replay_h = (1.0, 0.25) if quick else (5.0, 3.0)
    bounds = QUICK_BOUNDS if quick else BOUNDS
    path, capture = bp.cached_state(capture_h)
    out: dict = {"capture": capture, "capture_hours": capture_h, "replay_hours": replay_h,
                 "tight": list(TIGHT), "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        configs = {"tight": (TIGHT, 5e-5), **{f"{b:g}": (bound_sets(b), b) for b in bounds}}
        for name, (sets, bound) in configs.items():
            # the cap of the documented counts first (TIGHT's own cap comes after it and wins)
            r = bp.replay(path, replay_h, Path(tmp) / name, (*bp.PEAK_CAP, *sets))
            row = {k: r[k] for k in ("mevp_iterations", "dynamics_steps", "redone_solves", "held_steps",
                                     "simulate_cpu_s", "simulate_wall_s", "load_start", "load_end",
                                     "utc_start", "utc_end", "per_hour")}
            row["solves"] = solve_summary(r["log"]["solves"], bound)
            if name != "tight":
                row["against_tight"] = product_errors(Path(tmp) / name, Path(tmp) / "tight")
            out["runs"][name] = row
    return out
