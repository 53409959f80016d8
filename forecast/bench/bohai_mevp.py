"""mEVP solve of the Bohai storm scene, captured and timed again (docs/bench/bohai-mevp.md).

``icedrift bench bohai-mevp`` runs samples/bohai_storm/scene.toml in-process until its
``CAPTURE_CALL``-th viscous-plastic solve (dt 180 s, first storm hour), keeps a copy of
that solve's workspace, and solves copies of it again: the particle, ghost and active-set
counts, the half lists' entries per range, iterations, wall and CPU seconds per solve
and the 1-minute load beside each.
"""
from __future__ import annotations

import copy
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from . import benchmark

CAPTURE_CALL = 10
SCENE = Path(__file__).resolve().parents[2] / "samples" / "bohai_storm" / "scene.toml"


class _Captured(Exception):
    pass


def capture_solve(call: int = CAPTURE_CALL):
    """(rheology, workspace copy, dt, params) of the ``call``-th solve of the storm's first hour."""
    from forecast.pipeline import run_forecast
    from forecast.scene import load_scene
    from solver.rheology import viscous_plastic as vp

    original = vp.ViscousPlastic.solve
    seen = []

    def solve(self, work, dt, params, history=None, stats=None):
        seen.append(None)
        if len(seen) == call:
            seen.append((self, copy.deepcopy(work), dt, params))
            raise _Captured()
        return original(self, work, dt, params, history, stats)

    vp.ViscousPlastic.solve = solve
    try:
        scene = load_scene(SCENE, ["duration_hours=1", "output.interval_hours=1"])
        with tempfile.TemporaryDirectory() as out:
            try:
                run_forecast(scene, Path(out))
            except _Captured:
                pass
    finally:
        vp.ViscousPlastic.solve = original
    captured = [s for s in seen if s is not None]
    if not captured:
        raise RuntimeError(f"the storm hour made fewer than {call} viscous-plastic solves")
    return captured[0]


def list_counts(rheology, work, dt, params) -> dict:
    """Particles, ghosts, active set and the half lists' entries per range of one solve."""
    import numba

    n = work.n_real
    _, inactive, _ = rheology.active_set(work, dt, params)
    out = {"particles": n, "ghosts": int(work.ghost_parent.shape[0]), "inactive": int(inactive.size),
           "neighbours_per_particle": round(work.neighbours.size / n, 2), "corrected": bool(work.corrected)}
    lists = rheology._half_lists(work, inactive, numba.get_num_threads())
    out["half_lists"] = lists is not None
    if lists is not None:
        bounds, start, split, nb, _, _ = lists
        for c in range(bounds.size - 1):
            lo, hi = bounds[c], bounds[c + 1]
            entries = nb[start[lo]:start[hi]]
            out[f"range_{c}"] = {"particles": int(hi - lo),
                                 "two_sided": int((split[lo:hi] - start[lo:hi]).sum()),
                                 "one_sided": int((start[lo + 1:hi + 1] - split[lo:hi]).sum()),
                                 "ghost_entries": int((entries >= n).sum())}
    return out


@benchmark("bohai-mevp")
def bohai_mevp(quick: bool) -> dict:
    """The storm's 10th mEVP solve (54,701 particles, coast ghosts, gradient correction,
    error rule), solved again on copies: counts and wall/CPU per solve."""
    rheology, work, dt, params = capture_solve()
    out = list_counts(rheology, work, dt, params)
    reps = 3 if quick else 8
    rheology.solve(copy.deepcopy(work), dt, params)    # compile / load the caches
    runs = []
    for _ in range(reps):
        trial = copy.deepcopy(work)
        load = round(os.getloadavg()[0], 2)
        t0 = time.perf_counter()
        c0 = time.process_time()
        done, _, _ = rheology.solve(trial, dt, params)
        wall = time.perf_counter() - t0
        cpu = time.process_time() - c0
        runs.append({"iterations": done, "seconds": round(wall, 4), "cpu_seconds": round(cpu, 4),
                     "load_average": load,
                     "particle_iterations_per_s": round(work.n_real * done / wall)})
    walls = np.array([r["seconds"] for r in runs])
    out["solves"] = runs
    out["median_seconds"] = round(float(np.median(walls)), 4)
    out["median_particle_iterations_per_s"] = round(work.n_real * runs[0]["iterations"] / float(np.median(walls)))
    return out
