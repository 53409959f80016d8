"""Benchmark ``icedrift bench pipeline-skips``: speed gained and error added by each skip
and adaptation of forecast.skips, and the tidal currents at points against on the grid.

All runs are the seed case (samples/liaodong_1999) through ``forecast.pipeline.run_forecast``
(the helpers of forecast.bench.pareto: simulation-stage CPU time, products read back):

- **rheology active set**: the seed's ice made weak (``physics.ice_strength = 0.01``
  N/m2 per m, the stress bound about 5e-4 m/s): automatic (runs as free drift) against
  the stress solver forced on (``numerics.free_drift_below_m_s = 0``); error of the
  first against the second in the pareto measures;
- **mEVP step adaptation**: dt 600 s with the iteration cap lowered to 20 (at the default
  tolerance the seed's mEVP converges at every dt, at most 137 iterations at 600 s, so
  the cap is what makes a step end unconverged), with and without
  ``numerics.mevp_adapt_residual``, both against the dt 10 s converged reference of the
  pareto benchmark;
- **tides**: CPU time of one evaluation at the seed's 49 particles and at the Bohai
  scene's 54,701, by the point path and by the grid path (forecast.tides).
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from . import benchmark
from .pareto import REFERENCE_SETS, SCENES, errors, run_variant

WEAK = ("physics.ice_strength=0.01",)


def _pair(hours: float, first: tuple[str, ...], second: tuple[str, ...], reference: tuple[str, ...] | None):
    scene_path = SCENES["seed"][0]
    with tempfile.TemporaryDirectory(prefix="icedrift-skips-") as tmp:
        a = run_variant(scene_path, first, hours, Path(tmp) / "a")
        b = run_variant(scene_path, second, hours, Path(tmp) / "b")
        ref = run_variant(scene_path, reference, hours, Path(tmp) / "ref") if reference is not None else b
    return a, b, ref


def _row(run, ref) -> dict:
    e = errors(run, ref)
    skips = {k: {n: v for n, v in rec.items() if n not in ("reason",)} for k, rec in run.get("skips", {}).items()
             if k in ("rheology_active_set", "mevp_step_splitting")}
    return {"cost_s": round(run["cost_s"], 4), "max_relative_error": e["max_relative"],
            "endpoint_km": e["endpoint_km"], "rms_thickness_m": e["rms_thickness_m"],
            "solver_iterations": run.get("solver_iterations"), "skips": skips}


def tides_timing(calls: int = 2000) -> dict:
    from forecast.readers import open_reader

    out = {}
    root = SCENES["seed"][0].parents[1]
    for name, path, bbox, n in (("seed", root / "liaodong_1999" / "tides.nc", (120.9, 39.9, 122.5, 41.0), 49),
                                ("bohai", root / "bohai_storm" / "tides.nc", (117.5, 37.0, 122.5, 41.0), 54701)):
        if not path.exists():
            continue
        reader = open_reader(path, "tides", bbox=bbox)
        harmonics, geometry = reader.harmonics, reader.geometry
        rng = np.random.default_rng(0)
        lon, lat = rng.uniform(bbox[0], bbox[2], n), rng.uniform(bbox[1], bbox[3], n)
        t0 = np.datetime64("1999-02-08T06:00:00", "ns")
        count = calls if n < 1000 else max(20, calls // 20)
        for label, fn in (("points", harmonics.at_points), ("grid", harmonics.on_grid_at_points)):
            fn(t0, geometry, lon, lat)
            start = time.process_time()
            for k in range(count):
                fn(t0 + np.timedelta64(60 * k + 30, "s"), geometry, lon, lat)
            out[f"{name}_{label}_cpu_ms"] = round((time.process_time() - start) / count * 1e3, 4)
        out[f"{name}_grid_cells"] = int(harmonics.eastward[0].size)
        out[f"{name}_points"] = n
    return out


@benchmark("pipeline-skips")
def skips_benchmark(quick: bool) -> dict:
    hours = 3.0 if quick else 6.0
    result = {"hours": hours, "load_average_start": os.getloadavg()}
    auto, forced, _ = _pair(hours, WEAK, WEAK + ("numerics.free_drift_below_m_s=0",), None)
    result["rheology_active_set"] = {
        "free_drift_cpu_s": round(auto["cost_s"], 4), "stress_solver_cpu_s": round(forced["cost_s"], 4),
        "speedup": forced["cost_s"] / auto["cost_s"] if auto["cost_s"] > 0 else None,
        "error_of_skip": _row(auto, forced)}
    capped = ("numerics.dt_dynamics=600", "numerics.mevp_max_iterations=20")
    adapted, plain, ref = _pair(hours, capped, capped + ("numerics.mevp_adapt_residual=0",), REFERENCE_SETS)
    result["mevp_adaptation_dt600_cap20"] = {"adapted": _row(adapted, ref), "not_adapted": _row(plain, ref),
                                       "reference_cpu_s": round(ref["cost_s"], 4)}
    result["tides"] = tides_timing(500 if quick else 2000)
    result["load_average_end"] = os.getloadavg()
    return result


if __name__ == "__main__":
    import json

    print(json.dumps(skips_benchmark(len(os.sys.argv) > 1 and os.sys.argv[1] == "quick"), indent=1, default=str))
