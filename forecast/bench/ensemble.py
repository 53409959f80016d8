"""Benchmarks of the ensemble layer (docs/bench/ensemble.md).

- ``ensemble``: wall time of the members' phase against member count (1, 2, 4, 8 on
  2 workers) and worker count (8 members on 1, 2, 4 workers), the seed case shortened
  (quick: 1 h free drift; full: 3 h viscous-plastic with thermodynamics). Every worker
  runs one member before the clock starts (imports and numba cache loading are a
  per-process cost, not a per-member one). Speed-up is against one worker.
- ``ensemble-service``: three small ensembles in a row over HTTP on the service's
  long-lived cluster against the same three each through ``icedrift ensemble`` with a
  LocalCluster of its own.
- ``ensemble-reproducibility``: a 20-member ensemble of the seed case run twice with
  the same seed and once with another, each on an embedded LocalCluster of 2 process
  workers (quick: 1 h; full: the whole 96 h): whether every product is identical with
  the same seed (apart from run facts: times, hosts, pids) and different with another.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from forecast.bench import benchmark

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999" / "scene.toml"


def _warm_up(scene) -> int:
    """Run one short control member on this worker (imports, numba caches); returns the pid."""
    from forecast.ensemble.member import run_member
    from forecast.ensemble.perturbations import MemberPerturbation
    from forecast.ensemble.shared import preload
    from forecast.pipeline import ingest

    run_member(preload(ingest(scene)), scene, "warm-up", MemberPerturbation(0))
    return os.getpid()


def _cluster(workers: int):
    from distributed import Client, LocalCluster

    from forecast.ensemble.runner import STATUS_ADDRESS, WORKER_ENV

    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=STATUS_ADDRESS,
                           silence_logs=40, env=dict(WORKER_ENV))
    return cluster, Client(cluster)


def _members_wall(scene, settings, address: str) -> tuple[float, float]:
    from forecast.ensemble import run_ensemble

    with tempfile.TemporaryDirectory() as folder:
        result = run_ensemble(scene, settings, Path(folder), scheduler=address)
    return result.timings["members_s"], result.timings["total_s"]


@benchmark("ensemble")
def ensemble_scaling(quick: bool) -> dict:
    from forecast.ensemble import load_ensemble_scene

    sets = ["duration_hours=1", "physics.rheology=free-drift"] if quick else ["duration_hours=3"]
    scene, base = load_ensemble_scene(SAMPLE, sets)
    warm_scene, _ = load_ensemble_scene(SAMPLE, sets[:1] + ["duration_hours=1"])
    out: dict = {"members_run": "seed case, " + ", ".join(sets), "load_average_start": os.getloadavg()[0]}
    timings: dict[tuple[int, int], float] = {}
    plan = [(2, m) for m in (1, 2, 4, 8)] + [(1, 8)] + ([] if quick else [(4, 8)])
    for workers in sorted({w for w, _ in plan}):
        cluster, client = _cluster(workers)
        try:
            client.run(_warm_up, warm_scene)
            for w, members in plan:
                if w != workers:
                    continue
                settings = base.model_copy(update={"members": members})
                members_s, total_s = _members_wall(scene, settings, cluster.scheduler_address)
                timings[(workers, members)] = members_s
                out[f"w{workers}_m{members}_members_s"] = round(members_s, 2)
                out[f"w{workers}_m{members}_total_s"] = round(total_s, 2)
                out[f"w{workers}_m{members}_load_average"] = round(os.getloadavg()[0], 1)
        finally:
            client.close()
            cluster.close()
    for w, m in plan:
        if (1, m) in timings and w != 1:
            out[f"speedup_w{w}_m{m}_vs_w1"] = round(timings[(1, m)] / timings[(w, m)], 2)
    out["seconds_per_member_w2"] = {m: round(timings[(2, m)] / m, 2) for m in (1, 2, 4, 8)}
    out["load_average_end"] = os.getloadavg()[0]
    return out


def _fields(path: Path) -> dict[str, np.ndarray]:
    import netCDF4

    with netCDF4.Dataset(path) as nc:
        return {name: np.ma.filled(var[:], np.nan) for name, var in nc.variables.items()
                if var.dimensions == ("time", "lat", "lon")}


#: keys of ensemble.json that record when, where and how fast a run went, not what it computed
RUN_FACTS = {"wall_s", "host", "pid", "timings", "cluster", "software"}


def _record(path: Path) -> dict:
    """ensemble.json without the run facts (RUN_FACTS), for comparison."""
    def strip(value):
        if isinstance(value, dict):
            return {k: strip(v) for k, v in value.items() if k not in RUN_FACTS}
        if isinstance(value, list):
            return [strip(v) for v in value]
        return value

    return strip(json.loads(path.read_text()))


def _source_fingerprint() -> str:
    """sha256 over the Python sources of forecast/ and solver/ as this process sees them:
    equal before and after both runs means the members ran the same code."""
    import hashlib

    import forecast
    import solver

    digest = hashlib.sha256()
    for package in (forecast, solver):
        root = Path(package.__file__).resolve().parent
        for file in sorted(root.rglob("*.py")):
            digest.update(str(file.relative_to(root.parent)).encode() + b"\0" + file.read_bytes())
    return digest.hexdigest()[:16]


def compare_products(first: Path, second: Path) -> dict:
    """Whether two ensemble runs' products are identical: every ensemble_fields.nc
    variable on (time, lat, lon) value for value (NaN equal to NaN), its global
    attributes apart from history, ensemble_report.json as a whole and ensemble.json
    apart from the run facts; plus the largest absolute field difference."""
    import netCDF4

    a, b = _fields(first / "ensemble_fields.nc"), _fields(second / "ensemble_fields.nc")
    largest = {n: float(np.nanmax(np.abs(a[n].astype(float) - b[n].astype(float)), initial=0.0)) for n in a}
    attrs = []
    for run in (first, second):
        with netCDF4.Dataset(run / "ensemble_fields.nc") as nc:
            attrs.append({k: str(nc.getncattr(k)) for k in nc.ncattrs() if k not in ("history", "date_created")})
    return {
        "fields_identical": a.keys() == b.keys() and all(np.array_equal(a[n], b[n], equal_nan=True) for n in a),
        "fields_largest_difference": max(largest.values(), default=0.0),
        "attributes_identical": attrs[0] == attrs[1],
        "report_identical": (json.loads((first / "ensemble_report.json").read_text())
                             == json.loads((second / "ensemble_report.json").read_text())),
        "record_identical": _record(first / "ensemble.json") == _record(second / "ensemble.json"),
    }


@benchmark("ensemble-reproducibility")
def ensemble_reproducibility(quick: bool) -> dict:
    """The 20-member seed-case ensemble (quick: 1 h; full: the whole 96 h) run twice with
    seed 2026 and once with seed 2027, each on its own embedded LocalCluster of 2 process
    workers: the first two must give identical products, the third different ones."""
    from forecast.ensemble import load_ensemble_scene, run_ensemble

    common = ["ensemble.members=20"] + (["duration_hours=1"] if quick else [])
    scene, settings = load_ensemble_scene(SAMPLE, common + ["ensemble.seed=2026"])
    _, other = load_ensemble_scene(SAMPLE, common + ["ensemble.seed=2027"])
    out: dict = {"members": settings.members, "duration_hours": scene.duration_hours, "workers": 2,
                 "load_average_start": os.getloadavg()[0], "source_before": _source_fingerprint()}
    cpu_start = os.times()
    with tempfile.TemporaryDirectory() as folder:
        runs = {}
        for label, run_settings in (("first", settings), ("second", settings), ("other_seed", other)):
            target = Path(folder) / label
            result = run_ensemble(scene, run_settings, target, workers=2)
            runs[label] = target
            out[f"{label}_total_s"] = round(result.timings["total_s"], 1)
            out[f"{label}_members_s"] = round(result.timings["members_s"], 1)
            walls = [m["wall_s"] for m in result.record["members"]]
            out[f"{label}_member_wall_s_median_max"] = [round(float(np.median(walls)), 1), round(max(walls), 1)]
            out[f"{label}_particles_min_max"] = [min(m["particles"] for m in result.record["members"]),
                                                 max(m["particles"] for m in result.record["members"])]
            out[f"{label}_load_average_end"] = os.getloadavg()[0]
        out["same_seed"] = compare_products(runs["first"], runs["second"])
        out["other_seed"] = compare_products(runs["first"], runs["other_seed"])
        report = json.loads((runs["first"] / "ensemble_report.json").read_text())
        for platform in report["platforms"]:
            out[f"{platform['name']}_probability_of_arrival"] = platform["probability_of_arrival"]
            out[f"{platform['name']}_max_thickness_m_q05_q50_q95"] = [round(platform["max_thickness_m"][k], 3)
                                                                     for k in ("q0.05", "q0.5", "q0.95")]
            out[f"{platform['name']}_load_mn_q05_q50_q95"] = [round(platform["load_mn"][k], 3)
                                                             for k in ("q0.05", "q0.5", "q0.95")]
        first = _fields(runs["first"] / "ensemble_fields.nc")
        out["final_cells_probability_above_0.5"] = int(np.count_nonzero(first["ice_probability"][-1] > 0.5))
        out["final_max_siconc_spread"] = round(float(np.nanmax(first["siconc_spread"][-1])), 3)
    cpu = os.times()
    out["client_cpu_s"] = round(cpu.user + cpu.system - cpu_start.user - cpu_start.system, 1)
    out["workers_cpu_s"] = round(cpu.children_user + cpu.children_system
                                 - cpu_start.children_user - cpu_start.children_system, 1)
    out["source_after"] = _source_fingerprint()
    out["same_code_throughout"] = out["source_before"] == out["source_after"]
    out["load_average_end"] = os.getloadavg()[0]
    return out


def _http_scene(seed: int, sets: dict) -> dict:
    """The seed sample's scene as JSON with its files under ``liaodong_1999/`` and a
    3-member ``ensemble`` table."""
    from .service_server import sample_scene_json

    body = sample_scene_json()
    for dotted, value in sets.items():
        section, _, key = dotted.rpartition(".")
        (body[section] if section else body)[key] = value
    body["ensemble"] = {"members": 3, "seed": seed}
    return body


@benchmark("ensemble-service")
def ensemble_service(quick: bool) -> dict:
    """Three 3-member ensembles of the seed case in a row (seeds 1, 2, 3; quick: 1 h free
    drift, full: 3 h viscous-plastic) submitted over HTTP to ``icedrift serve`` with its
    long-lived cluster of 2 workers, submit to succeeded; then the same three each through
    ``icedrift ensemble --workers 2`` in a fresh process with a LocalCluster of its own
    (what one cluster per job would cost: the service's job process is fresh too). Times
    are wall seconds; the CPU time of this process and its children."""
    import shutil
    import subprocess
    import sys
    import time

    import httpx

    from forecast.bench.service_server import Server, wait_for

    sets = ({"duration_hours": 1, "physics.rheology": "free-drift"} if quick else {"duration_hours": 3})
    out: dict = {"scene": f"seed case, 3 members, {sets}", "load_average_start": os.getloadavg()[0]}
    cpu_start = os.times()
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        shutil.copytree(SAMPLE.parent, root / "data" / "liaodong_1999")
        server = Server(root / "state", root / "data", ICEDRIFT_ENSEMBLE_WORKERS="2").start()
        try:
            with httpx.Client(base_url=server.url, timeout=30.0) as client:
                for seed in (1, 2, 3):
                    t = time.perf_counter()
                    created = client.post("/v1/forecasts", json=_http_scene(seed, sets)).json()
                    wait_for(client, f"/v1/forecasts/{created['id']}", lambda b: b["status"] == "succeeded",
                             timeout_s=900.0, interval_s=0.1)
                    out[f"service_seed{seed}_s"] = round(time.perf_counter() - t, 2)
                    record = client.get(f"/v1/forecasts/{created['id']}/ensemble.json").json()
                    out[f"service_seed{seed}_members_s"] = round(record["timings"]["members_s"], 2)
        finally:
            server.stop()
        out["load_average_after_service"] = os.getloadavg()[0]
        overrides = [f"{k}={json.dumps(v)}" for k, v in sets.items()] + ["ensemble.members=3"]
        for seed in (1, 2, 3):
            # like a service job's worker process: a fresh process, but with a LocalCluster of its own
            target = root / f"per-job-{seed}"
            command = [sys.executable, "-m", "service.cli", "ensemble", str(SAMPLE), "--out", str(target),
                       "--workers", "2", "--quiet"] + [f"--set={o}" for o in overrides + [f"ensemble.seed={seed}"]]
            t = time.perf_counter()
            subprocess.run(command, check=True, capture_output=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
            out[f"per_job_cluster_seed{seed}_s"] = round(time.perf_counter() - t, 2)
            record = json.loads((target / "ensemble.json").read_text())
            out[f"per_job_cluster_seed{seed}_members_s"] = round(record["timings"]["members_s"], 2)
    cpu = os.times()
    out["cpu_s_self"] = round(cpu.user + cpu.system - cpu_start.user - cpu_start.system, 1)
    out["cpu_s_children"] = round(cpu.children_user + cpu.children_system
                                  - cpu_start.children_user - cpu_start.children_system, 1)
    out["load_average_end"] = os.getloadavg()[0]
    return out
