"""The Bohai storm's second half: the mEVP iteration cap against product error (docs/bench/bohai-cap.md).

From +30 h on, nearly every viscous-plastic solve of the storm runs to the iteration cap
(``numerics.mevp_max_iterations``, 500) with its error estimate above the bound
(docs/bench/bohai-96h.md), so there the cap, not the bound, sets the cost. This module
replays one stretch of the run from a saved state once per cap and once with a tight solve,
and gives per run the iterations, the solves that ended at the cap, the CPU time and the
products' errors against the tight run (the Pareto bench's measures), and, for one step,
where the estimate of the distance to the fixed point sits (:func:`error_profile`).

    python -m forecast.bench.bohai_cap STATE [HOURS [CAP ...]]
    python -m forecast.bench.bohai_cap compare RUN REF

STATE is either a checkpoint folder of an interrupted run (``<out>/.work/checkpoint`` of
``icedrift run samples/bohai_storm/scene.toml --set duration_hours=96 --set
output.checkpoint_interval_hours=6``) or a state pickled by
:func:`forecast.bench.bohai_peak.capture_state`. The replays run with
``duration_hours=96`` (the sample's forcing) and hourly products.
"""
from __future__ import annotations

import dataclasses
import json
import pickle
import sys
import tempfile
from pathlib import Path

import numpy as np

#: the caps compared (500 was the sample's until this bench; 300 is since)
CAPS = (500, 300, 200, 100)
#: the tight run every cap is compared with (the reference of docs/bench/bohai-bound.md)
TIGHT = ("numerics.mevp_error_tolerance=5e-5", "numerics.mevp_max_iterations=3000")
#: the replays' window: the sample's forcing covers 96 h
REPLAY_SETS = ("duration_hours=96",)


def state_file(state: Path, work: Path) -> Path:
    """A pickle in :func:`forecast.bench.bohai_peak.capture_state`'s form: ``state`` itself,
    or, for a checkpoint folder, the checkpoint written as one into ``work``."""
    from forecast.writers.checkpoint import load_checkpoint

    state = Path(state)
    if state.is_file():
        return state
    checkpoint = load_checkpoint(state)
    if checkpoint is None:
        raise FileNotFoundError(f"{state}: no checkpoint.nc and not a pickled state")
    path = Path(work) / "state.pkl"
    with open(path, "wb") as fh:
        pickle.dump({"arrays": checkpoint.arrays, "book": checkpoint.bookkeeping,
                     "iteration": checkpoint.iteration}, fh)
    return path


def cap_sets(cap: int) -> tuple[str, ...]:
    return (f"numerics.mevp_max_iterations={int(cap)}",)


def cap_sweep(state: Path, hours: float = 1.0, caps=CAPS, tight=TIGHT, scene: Path | None = None,
              extra=()) -> dict:
    """Replay ``hours`` from ``state`` with the scene's numerics and each of ``caps``
    (``numerics.mevp_max_iterations``), and with ``tight``; the counts, CPU, load and errors
    against the tight run of each."""
    from forecast.scene import load_scene

    from . import bohai_peak as bp
    from .bohai_bound import product_errors, solve_summary

    scene = Path(scene or bp.SCENE)
    runs = {**{f"cap {c}": cap_sets(c) for c in caps}, "tight": tuple(tight)}
    out: dict = {"state": str(state), "hours": hours, "tight": list(tight), "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        path = state_file(state, Path(tmp))
        for name, sets in runs.items():
            folder = Path(tmp) / name.replace(" ", "_")
            r = bp.replay(path, hours, folder, (*REPLAY_SETS, *extra, *sets), scene)
            bound = next((float(s.split("=", 1)[1]) for s in (*extra, *sets)
                          if s.startswith("numerics.mevp_error_tolerance=")), None)
            if bound is None:
                bound = load_scene(scene, [*REPLAY_SETS, *extra]).numerics.mevp_error_tolerance
            row = {k: r[k] for k in ("model_hours", "mevp_iterations", "dynamics_steps", "redone_solves",
                                     "held_steps", "split_steps", "simulate_cpu_s", "simulate_wall_s",
                                     "load_start", "load_end", "utc_start", "utc_end", "peak_rss_mb")}
            row["sets"] = list(sets)
            row["solves"] = solve_summary(r["log"]["solves"], bound)
            out["runs"][name] = row
        ref = Path(tmp) / "tight"
        for name in runs:
            if name != "tight":
                out["runs"][name]["against_tight"] = product_errors(
                    Path(tmp) / name.replace(" ", "_"), ref, scene, [*bp.REPLAY_BASE, *REPLAY_SETS])
    tight_cpu = out["runs"]["tight"]["simulate_cpu_s"]
    for row in out["runs"].values():
        row["cpu_of_tight"] = row["simulate_cpu_s"] / tight_cpu if tight_cpu else float("nan")
    return out


def error_profile(state: Path, scene: Path | None = None, extra=()) -> dict:
    """The first solve after ``state``, run to its cap N and to N - 1: the error history E_p, and
    how the per-particle estimate alpha_k |V_k^N - V_k^(N-1)| is spread over the particles
    (the share of sum E^2 in the top fractions, the rms left when they are taken out, the
    alpha_k percentiles, and the coastal share: particles with a mirror ghost)."""
    from solver.rheology import viscous_plastic as vp

    from . import bohai_peak as bp

    scene = Path(scene or bp.SCENE)
    orig_solve = vp.ViscousPlastic.__dict__["solve"]
    kernels = {name: getattr(vp, name) for name in ("pseudo_iterations_half", "pseudo_iterations", "solve_serial")}
    box: dict = {}

    def recording(kernel):
        at = list(kernel.py_func.__code__.co_varnames).index("relaxation")

        def run(*args, **kwargs):
            result = kernel(*args, **kwargs)
            box["relaxation"] = np.array(args[at], copy=True)   # alpha_k of the last iteration
            return result
        return run

    def solve(self, work, dt, params, history=None, stats=None):
        if "dv" not in box:
            import copy
            runs = {}
            for cap in (int(self.max_iterations) - 1, int(self.max_iterations)):
                w = copy.deepcopy(work)
                s: dict = {}
                orig_solve(dataclasses.replace(self, max_iterations=cap), w, dt, params, None, s)
                runs[cap] = (w.u[:w.n_real].copy(), w.v[:w.n_real].copy(), s)
            (u0, v0, _), (u1, v1, s) = runs.values()
            box.update(dv=np.hypot(u1 - u0, v1 - v0), alpha=box["relaxation"], stats=s, cap=int(self.max_iterations),
                       alpha_scale=float(self.alpha_scale), ghost_parent=np.array(work.ghost_parent),
                       concentration=np.array(work.concentration), thickness=np.array(work.floe_thickness))
        return orig_solve(self, work, dt, params, history, stats)

    from forecast.scene import load_scene

    step_hours = load_scene(scene, [*REPLAY_SETS, *extra]).numerics.dt_dynamics / 3600.0
    vp.ViscousPlastic.solve = solve
    for name, kernel in kernels.items():
        setattr(vp, name, recording(kernel))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = state_file(state, Path(tmp))
            with open(path, "rb") as fh:
                iteration = int(pickle.load(fh)["iteration"])
            bp.replay(path, step_hours, Path(tmp) / "profile", (*REPLAY_SETS, *extra), scene)
    finally:
        vp.ViscousPlastic.solve = orig_solve
        for name, kernel in kernels.items():
            setattr(vp, name, kernel)
    if "dv" not in box:
        return {"solved": False}
    scaled = box["alpha"] * box["dv"]
    n = scaled.size
    order = np.argsort(scaled)[::-1]
    total = float(np.sum(scaled ** 2))
    coastal = np.zeros(n, bool)
    coastal[box["ghost_parent"]] = True
    history = np.asarray(box["stats"].get("error_history", []))
    active = int(box["stats"].get("active", n))
    shares = {}
    for fraction in (0.001, 0.01, 0.05, 0.1, 0.3):
        top = order[:max(1, int(fraction * n))]
        rest = order[max(1, int(fraction * n)):]
        shares[str(fraction)] = {"share_of_E2": float(np.sum(scaled[top] ** 2) / total) if total else 0.0,
                                 "rms_without_m_s": float(np.sqrt(np.sum(scaled[rest] ** 2) / active)),
                                 "coastal": float(coastal[top].mean()),
                                 "median_alpha": float(np.median(box["alpha"][top])),
                                 "median_concentration": float(np.median(box["concentration"][top])),
                                 "median_thickness_m": float(np.median(box["thickness"][top]))}
    return {"solved": True, "iteration": iteration, "cap": box["cap"], "alpha_scale": box["alpha_scale"],
            "estimate_m_s": float(box["stats"].get("error_estimate", float("nan"))),
            # over the iterated particles, as the kernel's E_p (the others have dV = 0)
            "untrimmed_m_s": float(np.sqrt(total / active)) if active else 0.0,
            "last_error_history_m_s": float(history[-1]) if history.size else float("nan"),
            "error_history_every_50": [float(x) for x in history[::50]],
            "alpha_percentiles": dict(zip(("1", "10", "50", "90", "99", "99.9"),
                                          (float(x) for x in np.percentile(box["alpha"], [1, 10, 50, 90, 99, 99.9])))),
            "coastal_fraction_all": float(coastal.mean()), "top": shares}


def table_markdown(result: dict) -> str:
    keys = ("rms_thickness_m", "rms_mean_thickness_m", "rms_concentration", "iiee_km2", "endpoint_km",
            "site_series_rms")
    lines = ["| run | mEVP it. | solves at cap / all | median estimate m/s | CPU s | of tight | max rel. error % "
             "| sithick % | sivol % | siconc % | IIEE % | end point % | site % |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in result["runs"].items():
        s, err = row["solves"], row.get("against_tight")
        errors = ([f"{100 * err['max_relative']:.2f}"] + [f"{100 * err['relative'][k]:.2f}" for k in keys]
                  if err else ["-"] * 7)
        cells = [name, f"{row['mevp_iterations']:,}", f"{s['capped']} / {s['solves']}", f"{s['median_estimate']:.2e}",
                 f"{row['simulate_cpu_s']:.1f}", f"{100 * row['cpu_of_tight']:.1f} %", *errors]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> dict:
    if not argv:
        raise SystemExit(__doc__)
    if argv[0] == "compare":        # compare RUN REF: two finished runs' products (the 96-h runs)
        from .bohai_bound import products_difference
        err = products_difference(Path(argv[1]), Path(argv[2]), sets=REPLAY_SETS)
        print(json.dumps({"relative": err["relative"], "max_relative": err["max_relative"],
                          "endpoint_km": err["endpoint_km"]}, indent=1, default=float))
        return err
    state = Path(argv[0])
    hours = float(argv[1]) if len(argv) > 1 else 1.0
    caps = tuple(int(c) for c in argv[2:]) or CAPS
    result = cap_sweep(state, hours, caps)
    print(json.dumps(result, indent=1, default=float))
    print(table_markdown(result))
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
