"""The Bohai storm's costly hours replayed from a captured model state (docs/bench/bohai-peak-replay.md).

``icedrift bench bohai-peak`` builds samples/bohai_storm/scene.toml as the pipeline does
(ingest, seed, build_model, build_simulation without writers), steps it to +5 h and
pickles ``Simulation.checkpoint_state()``; then it rebuilds the run, restores that state
and replays +5 to +8 h with the fields and trajectory writers, once with the product
defaults (``numerics.mevp_fallback_hold`` 20) and once with ``numerics.mevp_fallback_hold=0``
(every stalled solve redone, the behaviour before the hold), and compares the two runs'
products with :func:`forecast.bench.compare_runs.compare_runs`. Quick mode: capture +1 h,
replay 15 model minutes.

Capture and replays pin the mEVP error bound at 2e-4 m/s (``PEAK_BOUND``), the sample's
bound when these counts were measured (it is 3e-4 since docs/bench/bohai-bound.md), and the
iteration cap at 500 (``PEAK_CAP``; the sample's is 300 since docs/bench/bohai-cap.md). The
capture runs with ``numerics.mevp_fallback_hold=0`` so that the +5 h state is the one
docs/bench/bohai-peak.md captured (with the tree before the hold); the replays then give
its iteration counts (31,680 with hold 0, 25,050 with the default hold on +5 to +8 h).

A pickled state is cached (``ICEDRIFT_BENCH_DIR`` or the temporary directory, file
``bohai-peak-<key>.pkl``) and reused when its key matches: the capture scene's digest
(scene, overrides and input files), the captured hours, and a sha256 over the source
files of solver/ and forecast/ (outside forecast/bench). Any other state is recaptured.

Per solve and per step the replay logs iterations and the stats the solver fills
through class-level wrappers of ``ViscousPlastic.solve`` and ``ForecastModel.step`` that
:func:`instrumented` installs for the duration of a call only.
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from . import benchmark

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "samples" / "bohai_storm" / "scene.toml"
#: overrides of every capture and replay (those of the measuring scripts)
CAPTURE_BASE = ("duration_hours=24",)
REPLAY_BASE = ("duration_hours=24", "output.interval_hours=1")
#: the mEVP error bound the documented counts were measured at (the sample's bound until
#: docs/bench/bohai-bound.md set it to 3e-4 m/s); pinned so that the counts stay reproducible
PEAK_BOUND = ("numerics.mevp_error_tolerance=2e-4",)
#: the mEVP iteration cap of those counts (the sample's until docs/bench/bohai-cap.md set 300),
#: pinned for the same reason; every capture and replay starts from it
PEAK_CAP = ("numerics.mevp_max_iterations=500",)
#: the capture's numerics: the +5 h state of docs/bench/bohai-peak.md (no hold before it)
HOLD_OFF = ("numerics.mevp_fallback_hold=0",)
CAPTURE_OVERRIDES = (*PEAK_CAP, *PEAK_BOUND, *HOLD_OFF)
STATE_FIELDS = ("x", "y", "u", "v", "floe_thickness", "concentration", "mass", "alive")
_BOOK_DELTAS = ("solver_iterations", "dynamics_steps", "fallback_solves", "fallback_discarded_iterations",
                "held_steps", "hold_starts", "holds_ended_early", "hold_probes", "hold_probes_redone",
                "split_steps", "substeps_run", "discarded_iterations")


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _utc() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


@contextlib.contextmanager
def instrumented():
    """Log every ``ViscousPlastic.solve`` and ``ForecastModel.step`` while inside; yields the
    log ``{"solves": [...], "steps": [...]}``. The original class attributes are put back on exit."""
    from forecast import simulation as fsim
    from solver.rheology import viscous_plastic as vp

    log: dict[str, list] = {"solves": [], "steps": []}
    orig_solve = vp.ViscousPlastic.__dict__["solve"]
    orig_step = fsim.ForecastModel.__dict__["step"]

    def solve(self, work, dt, params, history=None, stats=None):
        s = {} if stats is None else stats
        t0, c0 = time.perf_counter(), _cpu()
        out = orig_solve(self, work, dt, params, history, s)
        log["solves"].append({
            "iterations": int(out[0]), "residual": float(out[1]), "dt": float(dt),
            "alpha": float(self.alpha_scale), "cap": int(self.max_iterations),
            "stalled": bool(s.get("stalled", False)), "fallback": int(s.get("fallback_iterations", 0) or 0),
            "estimate": float(s.get("error_estimate", float("nan"))),
            "active": int(s.get("active", 0) or 0), "inactive": int(s.get("inactive", 0) or 0),
            "wall": time.perf_counter() - t0, "cpu": _cpu() - c0})
        return out

    def step(self, iteration, dt, steps=1, output_due=True):
        b = self.book
        before = (b.solver_iterations, b.split_steps, b.discarded_iterations)
        n0 = len(log["solves"])
        t0, c0 = time.perf_counter(), _cpu()
        orig_step(self, iteration, dt, steps, output_due)
        log["steps"].append({
            "iteration": int(iteration), "steps": int(steps), "solves": (n0, len(log["solves"])),
            "accepted": b.solver_iterations - before[0], "split": b.split_steps - before[1],
            "discarded": b.discarded_iterations - before[2],
            "wall": time.perf_counter() - t0, "cpu": _cpu() - c0})

    vp.ViscousPlastic.solve = solve
    fsim.ForecastModel.step = step
    try:
        yield log
    finally:
        vp.ViscousPlastic.solve = orig_solve
        fsim.ForecastModel.step = orig_step


def _build(scene_path: Path, overrides, work: Path, writers: bool):
    from forecast.pipeline import build_simulation, ingest, seed
    from forecast.scene import load_scene, scene_digest
    from forecast.simulation import build_model

    scene = load_scene(Path(scene_path), list(overrides))
    inputs = ingest(scene)
    state, _ = seed(scene, inputs)
    model = build_model(scene, inputs, state)
    work.mkdir(parents=True, exist_ok=True)
    digest = scene_digest(scene)
    sim, fields, particles, _ = build_simulation(scene, inputs, model, work, digest)
    sim.writers = [fields, particles] if writers else []
    return inputs, model, sim, digest


def final_state(model) -> dict[str, np.ndarray]:
    st = model.state
    return {k: np.array(getattr(st, k), copy=True) for k in STATE_FIELDS}


def code_digest() -> str:
    """sha256 over the product source (solver/ and forecast/ without forecast/bench)."""
    h = hashlib.sha256()
    for path in sorted([*(ROOT / "solver").rglob("*.py"), *(ROOT / "forecast").rglob("*.py")]):
        if "bench" in path.relative_to(ROOT).parts:
            continue
        h.update(str(path.relative_to(ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _per_hour(log, dt: float, held_alpha: float | None) -> dict[str, dict]:
    hours: dict[int, dict] = {}
    for s in log["steps"]:
        h = int(s["iteration"] * dt // 3600)
        row = hours.setdefault(h, {"steps": 0, "solves": 0, "iterations": 0, "redone_solves": 0,
                                   "held_solves": 0, "cpu_s": 0.0})
        solves = log["solves"][s["solves"][0]:s["solves"][1]]
        row["steps"] += s["steps"]
        row["solves"] += len(solves)
        row["iterations"] += s["accepted"]
        row["redone_solves"] += sum(v["fallback"] > 0 for v in solves)
        row["held_solves"] += sum(v["alpha"] == held_alpha for v in solves)
        row["cpu_s"] += s["cpu"]
    return {str(h): {**r, "cpu_s": round(r["cpu_s"], 2)} for h, r in sorted(hours.items())}


def capture_state(hours: float, path: Path, overrides=(), scene: Path = SCENE) -> dict:
    """Build ``scene`` as the pipeline does (no writers), step to +``hours`` and pickle
    ``Simulation.checkpoint_state()`` to ``path``; returns the iteration, the final particle
    state, the per-solve log, digests and timings (the log and state are not pickled)."""
    path = Path(path)
    overrides = (*CAPTURE_BASE, *overrides)
    with tempfile.TemporaryDirectory() as work:
        inputs, model, sim, digest = _build(scene, overrides, Path(work), writers=False)
        sim.stop_iteration = int(round(hours * 3600 / sim.dt))
        t0, c0 = time.perf_counter(), _cpu()
        try:
            with instrumented() as log:
                sim.run(None, fresh=False)
            wall, cpu = time.perf_counter() - t0, _cpu() - c0
        finally:
            inputs.environment.close()
        arrays, book = sim.checkpoint_state()
        saved = {"arrays": {k: np.array(v, copy=True) for k, v in arrays.items()}, "book": book,
                 "iteration": sim.iteration, "hours": hours, "scene": str(scene), "overrides": list(overrides),
                 "scene_digest": digest, "code_digest": code_digest(), "utc": _utc()}
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as fh:
            pickle.dump(saved, fh)
        return {"iteration": sim.iteration, "state": final_state(model), "log": log,
                "solver_iterations": model.book.solver_iterations, "scene_digest": digest,
                "code_digest": saved["code_digest"], "wall_s": round(wall, 2), "cpu_s": round(cpu, 2)}


def replay(state_path: Path, hours: float, out_dir: Path, overrides=(), scene: Path = SCENE) -> dict:
    """Restore the pickled state of :func:`capture_state` into a rebuilt run of ``scene``
    (with ``overrides``) and run ``hours`` model hours with the fields and trajectory writers
    into ``out_dir``; returns the counts, CPU and wall s of the simulate part, peak RSS, the
    load at start and end, the per-hour and per-solve log and the final particle state."""
    out_dir = Path(out_dir)
    with open(state_path, "rb") as fh:
        saved = pickle.load(fh)
    inputs, model, sim, _ = _build(scene, (*REPLAY_BASE, *overrides), out_dir, writers=True)
    sim.restore(saved["iteration"], saved["arrays"], saved["book"])
    # the run.json entry of the hold describes the replay's numerics, not the capture's
    if model.relaxation_hold is not None:
        model.book.skips["mevp_fallback_hold"] = model.relaxation_hold.describe()
    else:
        model.book.skips.pop("mevp_fallback_hold", None)
    sim.stop_iteration = saved["iteration"] + int(round(hours * 3600 / sim.dt))
    book0 = model.book.as_dict()
    load0, utc0 = _load(), _utc()
    t0, c0 = time.perf_counter(), _cpu()
    try:
        with instrumented() as log:
            sim.run(None, fresh=True)
        wall, cpu = time.perf_counter() - t0, _cpu() - c0
        load1, utc1 = _load(), _utc()
    finally:
        sim.close()
        inputs.environment.close()
    book = model.book.as_dict()
    delta = {k: int(book[k] - book0.get(k, 0)) for k in _BOOK_DELTAS}
    state = final_state(model)
    np.savez(out_dir / "final.npz", **state)
    return {
        "overrides": list(overrides), "start_iteration": int(saved["iteration"]), "end_iteration": sim.iteration,
        "model_hours": [round(saved["iteration"] * sim.dt / 3600, 3), round(sim.iteration * sim.dt / 3600, 3)],
        "mevp_iterations": delta["solver_iterations"], "dynamics_steps": delta["dynamics_steps"],
        "redone_solves": delta["fallback_solves"], "redone_discarded_iterations": delta["fallback_discarded_iterations"],
        "held_steps": delta["held_steps"], "holds": delta["hold_starts"], "hold_probes": delta["hold_probes"],
        "hold_probes_redone": delta["hold_probes_redone"], "holds_ended_early": delta["holds_ended_early"],
        "split_steps": delta["split_steps"], "splitter_discarded_iterations": delta["discarded_iterations"],
        "hold": book["skips"].get("mevp_fallback_hold"),
        "per_hour": _per_hour(log, sim.dt, model.relaxation_hold.held.alpha_scale if model.relaxation_hold else None),
        "solve_iterations": [v["iterations"] for v in log["solves"]],
        "simulate_cpu_s": round(cpu, 2), "simulate_wall_s": round(wall, 2),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "load_start": load0, "load_end": load1, "utc_start": utc0, "utc_end": utc1,
        "state": state, "log": log,
    }


def cached_state(hours: float, directory: Path | None = None, overrides=CAPTURE_OVERRIDES,
                 scene: Path = SCENE) -> tuple[Path, dict]:
    """The pickled +``hours`` state, reused when its key (scene digest, hours, code digest)
    matches, else captured; returns (path, what was done)."""
    from forecast.scene import load_scene, scene_digest

    directory = Path(directory or os.environ.get("ICEDRIFT_BENCH_DIR") or tempfile.gettempdir())
    digest = scene_digest(load_scene(Path(scene), [*CAPTURE_BASE, *overrides]))
    code = code_digest()
    key = hashlib.sha256(f"{digest}|{hours!r}|{code}".encode()).hexdigest()[:16]
    path = directory / f"bohai-peak-{key}.pkl"
    if path.is_file():
        try:
            with open(path, "rb") as fh:
                saved = pickle.load(fh)
            if saved.get("scene_digest") == digest and saved.get("code_digest") == code and saved.get("hours") == hours:
                return path, {"state": str(path), "reused": True, "captured_utc": saved.get("utc")}
        except Exception:  # an unreadable cache is recaptured
            pass
    load0 = _load()
    info = capture_state(hours, path, overrides, scene)
    return path, {"state": str(path), "reused": False, "captured_utc": _utc(), "capture_wall_s": info["wall_s"],
                  "capture_cpu_s": info["cpu_s"], "capture_iterations": info["solver_iterations"],
                  "load_start": load0, "load_end": _load()}


def _public(r: dict) -> dict:
    return {k: v for k, v in r.items() if k not in ("state", "log", "solve_iterations")}


@benchmark("bohai-peak")
def bohai_peak(quick: bool) -> dict:
    """The storm's costly hours (+5 to +8 h; quick: +1 h for 15 minutes) replayed from a
    captured state with the default fallback hold and with none; counts, CPU, load and the
    products compared."""
    from .compare_runs import compare_runs

    capture_h, replay_h = (1.0, 0.25) if quick else (5.0, 3.0)
    path, capture = cached_state(capture_h)
    configs = {"default": (*PEAK_CAP, *PEAK_BOUND), "hold_0": (*PEAK_CAP, *PEAK_BOUND, *HOLD_OFF)}
    out: dict = {"capture": capture, "capture_hours": capture_h, "replay_hours": replay_h, "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        order = list(configs)[::-1]    # hold 0 first, then the default
        out["order"] = order
        for name in order:
            out["runs"][name] = _public(replay(path, replay_h, Path(tmp) / name, configs[name]))
        cmp = compare_runs(Path(tmp) / "default", Path(tmp) / "hold_0")
    out["products"] = {"compared": cmp.compared, "identical": cmp.identical, "differing": cmp.differing,
                       "missing": cmp.missing}
    d, h0 = out["runs"]["default"], out["runs"]["hold_0"]
    out["iterations_default"], out["iterations_hold_0"] = d["mevp_iterations"], h0["mevp_iterations"]
    if h0["mevp_iterations"]:
        out["iterations_change_pct"] = round(100 * (d["mevp_iterations"] / h0["mevp_iterations"] - 1), 1)
    if not quick:
        out["documented"] = {"hold_0": 31680, "default": 25050,
                             "match": h0["mevp_iterations"] == 31680 and d["mevp_iterations"] == 25050}
    return out
