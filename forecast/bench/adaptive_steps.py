"""Benchmark ``icedrift bench adaptive-steps``: speed gained and error added by the
adaptive dynamics step and the coarsened thermodynamics of forecast.timestep.

- **seed case** (samples/liaodong_1999): each variant through ``run_forecast`` against
  the converged dt 10 s reference of forecast.bench.pareto (its measures: RMS h and A,
  IIEE at 0.15, end points, platform series; the largest relative one is the error),
  cost the simulation stage's CPU time;
- **Bohai storm** (samples/bohai_storm, 54,701 particles at 1 km): the adaptive run
  against the fixed dt 60 s run over a short window (a Bohai hour at dt 60 s costs about
  two CPU minutes), error of the first against the second.

``--quick``: the seed over 6 h, no Bohai run. The reference of a long sweep may be kept
between invocations (``ICEDRIFT_ADAPTIVE_REFERENCE=<file.pkl>``; recomputed when missing).
"""
from __future__ import annotations

import os
import pickle
import tempfile
from pathlib import Path

from . import benchmark
from .pareto import FIXED_STEPS as FIXED, REFERENCE_SETS, SCENES, errors, run_variant


def _adaptive(forcing: float, deformation: float, coarsening: int = 1, factor: int = 10) -> tuple[str, ...]:
    return (f"numerics.dt_max_factor={factor}", f"numerics.dt_forcing_change={forcing:g}",
            f"numerics.dt_deformation_change={deformation:g}", f"numerics.thermo_max_coarsening={coarsening}")


#: the final sweep of docs/bench/adaptive-steps.md (the default is eps_F 0.04, eps_D 0.001)
SEED_VARIANTS = (
    ("fixed dt 60 s", FIXED),
    ("eps_F 0.03, eps_D 0.001", _adaptive(0.03, 0.001)),
    ("default (eps_F 0.04, eps_D 0.001)", ()),
    ("eps_F 0.05, eps_D 0.001", _adaptive(0.05, 0.001)),
    ("eps_F 0.05, eps_D 0.002", _adaptive(0.05, 0.002)),
    ("eps_F 0.1, eps_D 0.001", _adaptive(0.1, 0.001)),
    ("default, drag response tau 1", ("numerics.dt_response=1",)),
    ("default + thermo coarsening x6", ("numerics.thermo_max_coarsening=6",)),
    ("fixed dt + thermo coarsening x6", ("numerics.dt_max_factor=1", "numerics.thermo_max_coarsening=6")),
)


def _summary(run: dict) -> dict:
    skips = run["skips"]
    out = {"cost_s": run["cost_s"], "simulate_wall_s": run["simulate_wall_s"]}
    for name in ("adaptive_time_step", "thermodynamics_coarsening"):
        rec = skips.get(name)
        if rec is not None:
            out[name] = {k: rec[k] for k in ("status", "steps", "base_steps", "largest_factor", "limited_by",
                                            "column_steps", "deferred", "longest_step_s") if k in rec}
    return out


def _reference(hours: float, folder: Path) -> dict:
    cache = os.environ.get("ICEDRIFT_ADAPTIVE_REFERENCE")
    if cache and Path(cache).exists():
        with open(cache, "rb") as fh:
            kept = pickle.load(fh)
        if kept.get("hours") == hours:
            return kept["run"]
    run = run_variant(SCENES["seed"][0], REFERENCE_SETS, hours, folder)   # fixed steps included
    if cache:
        with open(cache, "wb") as fh:
            pickle.dump({"hours": hours, "run": run}, fh)
    return run


def seed_sweep(hours: float, variants=SEED_VARIANTS) -> dict:
    """Every variant of the seed case against the converged reference over ``hours``."""
    with tempfile.TemporaryDirectory(prefix="icedrift-adaptive-") as tmp:
        reference = _reference(hours, Path(tmp) / "reference")
        rows = []
        for name, sets in variants:
            run = run_variant(SCENES["seed"][0], sets, hours, Path(tmp) / f"v{len(rows)}")
            err = errors(run, reference)
            rows.append({"name": name, "sets": list(sets), **_summary(run),
                         "max_relative": err["max_relative"], "relative": err["relative"]})
    return {"hours": hours, "reference_cost_s": reference["cost_s"], "load_average": os.getloadavg(), "rows": rows}


def bohai_pair(hours: float, adaptive: tuple[str, ...]) -> dict:
    """The Bohai storm with ``adaptive`` overrides (none: the defaults) against fixed dt 60 s over ``hours``."""
    scene = SCENES["bohai"][0]
    with tempfile.TemporaryDirectory(prefix="icedrift-adaptive-bohai-") as tmp:
        fixed = run_variant(scene, FIXED, hours, Path(tmp) / "fixed")
        run = run_variant(scene, adaptive, hours, Path(tmp) / "adaptive")
        err = errors(run, fixed)
    return {"hours": hours, "load_average": os.getloadavg(), "fixed": _summary(fixed), "adaptive": _summary(run),
            "adaptive_sets": list(adaptive), "max_relative": err["max_relative"], "relative": err["relative"]}


@benchmark("adaptive-steps")
def adaptive_steps_benchmark(quick: bool) -> dict:
    if quick:
        return {"seed": seed_sweep(6.0)}
    return {"seed": seed_sweep(96.0), "bohai": bohai_pair(1.0, ())}
