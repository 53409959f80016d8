"""Ensemble forecasts over the HTTP API: ``icedrift serve`` in a subprocess on loopback,
a real SQLite file, the seed sample's NetCDF inputs and a real dask LocalCluster of
process workers (the service's own, started for the first ensemble).

One module-scoped server; the ensemble is the seed case shortened to 1 h of free drift
with 3 members, so that the module stays within some tens of seconds on two cores.
"""
from __future__ import annotations

import copy
import shutil
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import xarray as xr

from forecast.bench.service_server import Server, sample_scene_json, wait_for

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999"
PRODUCTS = ("ensemble_fields.nc", "ensemble_report.json", "ensemble.json")


def ensemble_scene(members: int = 3, seed: int = 7, duration_hours: float = 1.0, **ensemble) -> dict:
    """The seed sample's scene as JSON (its files under ``liaodong_1999/`` in the data
    directory), shortened to free drift, with an ``ensemble`` table."""
    body = sample_scene_json()
    body["duration_hours"] = duration_hours
    body["physics"]["rheology"] = "free-drift"
    body["output"]["interval_hours"] = 0.5
    body["ensemble"] = {"members": members, "seed": seed, **ensemble}
    return body


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("ensemble-api")
    shutil.copytree(SAMPLE, root / "data" / "liaodong_1999")
    (root / "outside.nc").write_bytes(b"not for you")
    srv = Server(root / "state", root / "data", ICEDRIFT_ENSEMBLE_WORKERS="2", ICEDRIFT_MAX_ENSEMBLE_MEMBERS="10",
                 ICEDRIFT_MAX_WORKERS="1").start()
    with httpx.Client(base_url=srv.url, timeout=10.0) as client:
        srv.client = client
        yield srv
    srv.stop()


@pytest.fixture(scope="module")
def finished(server):
    """A 3-member ensemble submitted over HTTP and followed to the end: (id, the status
    answers seen while it ran, the final status)."""
    client = server.client
    answer = client.post("/v1/forecasts", json=ensemble_scene())
    assert answer.status_code == 202, answer.text
    created = answer.json()
    assert sorted(created["links"]) == sorted(("self",) + PRODUCTS)
    seen = []
    deadline = time.monotonic() + 180.0   # cluster start-up and first members on two busy cores
    while time.monotonic() < deadline:
        body = client.get(f"/v1/forecasts/{created['id']}").json()
        seen.append(body)
        if body["status"] in ("succeeded", "failed", "cancelled"):
            break
        time.sleep(0.2)
    assert seen[-1]["status"] == "succeeded", (seen[-1], server.log()[-3000:])
    return created["id"], seen, seen[-1]


def test_ensemble_runs_and_reports_each_member(finished):
    forecast_id, seen, final = finished
    progress = final["ensemble"]
    assert progress["members"] == 3 and progress["done"] == 3 and progress["failed"] == 0
    assert [m["member"] for m in progress["states"]] == [0, 1, 2]
    assert all(m["status"] == "done" and m["wall_s"] > 0 and m["host"] for m in progress["states"])
    assert final["progress"] == 1.0 and "3 members" in final["message"]
    # while it ran, the store showed members part-way: not all done, and at least one done before the end
    running = [b for b in seen if b["status"] == "running" and b["ensemble"]["states"]]
    assert running, "the status was never seen with member states while running"
    assert any(b["ensemble"]["done"] < 3 for b in running)
    statuses = {m["status"] for b in running for m in b["ensemble"]["states"]}
    assert "running" in statuses, statuses   # a member seen computing on a worker


def test_list_shows_member_progress(server, finished):
    forecast_id, _, final = finished
    data = server.client.get("/v1/forecasts").json()["data"]
    entry = next(b for b in data if b["id"] == forecast_id)
    assert entry["ensemble"] == final["ensemble"]


def test_products_are_served_and_read_back(server, finished, tmp_path):
    forecast_id = finished[0]
    client = server.client
    answer = client.get(f"/v1/forecasts/{forecast_id}/ensemble_fields.nc")
    assert answer.status_code == 200 and answer.headers["content-type"] == "application/x-netcdf"
    (tmp_path / "ensemble_fields.nc").write_bytes(answer.content)
    with xr.open_dataset(tmp_path / "ensemble_fields.nc") as ds:
        assert ds.attrs["realization_count"] == 3
        probability = ds["ice_probability"].values
        assert ds["siconc_mean"].dims == ("time", "lat", "lon") and ds.sizes["time"] == 3
    valid = probability[np.isfinite(probability)]
    # a probability over 3 members is a multiple of 1/3 (1e-5: float32 storage of k/3)
    assert valid.size and np.all(np.abs(valid * 3 - np.round(valid * 3)) < 1e-5)
    assert valid.max() == pytest.approx(1.0, abs=1e-6)   # the seeded patch has ice in every member
    report = client.get(f"/v1/forecasts/{forecast_id}/ensemble_report.json")
    assert report.headers["content-type"] == "application/json"
    names = [p["name"] for p in report.json()["platforms"]]
    assert names == ["JZ9-3", "JZ20-2"] and report.json()["members"] == 3
    record = client.get(f"/v1/forecasts/{forecast_id}/ensemble.json").json()
    assert [m["member"] for m in record["members"]] == [0, 1, 2]
    assert record["cluster"]["embedded"] is False   # the service's cluster, not one per run
    platform = client.get(f"/v1/forecasts/{forecast_id}/platforms/JZ9-3")
    assert platform.status_code == 200 and 0.0 <= platform.json()["probability_of_arrival"] <= 1.0
    # a deterministic product is not one of an ensemble's
    missing = client.get(f"/v1/forecasts/{forecast_id}/fields.nc")
    assert missing.status_code == 404 and "ensemble_fields.nc" in missing.json()["detail"]


def test_deduplication_includes_the_ensemble_table(server, finished):
    forecast_id = finished[0]
    client = server.client
    again = client.post("/v1/forecasts", json=ensemble_scene())
    assert again.status_code == 200 and again.json()["id"] == forecast_id
    # written differently but resolving to the same settings: still the same forecast
    explicit = ensemble_scene(control=True, truncation=3.0)
    assert client.post("/v1/forecasts", json=explicit).json()["id"] == forecast_id
    other_seed = client.post("/v1/forecasts", json=ensemble_scene(seed=8))
    assert other_seed.status_code == 202 and other_seed.json()["id"] != forecast_id
    deterministic = copy.deepcopy(ensemble_scene())
    del deterministic["ensemble"]
    single = client.post("/v1/forecasts", json=deterministic)
    assert single.status_code == 202 and single.json()["id"] not in (forecast_id, other_seed.json()["id"])
    assert "fields.nc" in single.json()["links"] and "ensemble.json" not in single.json()["links"]
    for created in (other_seed.json(), single.json()):   # not needed further: free the worker
        assert client.delete(f"/v1/forecasts/{created['id']}").status_code in (200, 409)


@pytest.mark.parametrize("ensemble, status, named", [
    ({"members": 3, "perturbations": {"wnd_speed": 0.1}}, 422, "ensemble.perturbations.wnd_speed"),
    ({"members": 0}, 422, "ensemble.members"),
    ({"members": 50}, 422, "ICEDRIFT_MAX_ENSEMBLE_MEMBERS"),
    ({"members": 3, "perturbations": {"concentration": 2.0}}, 422, "ensemble.perturbations.concentration"),
    ({"members": 3, "reference": "../outside.nc"}, 403, "ensemble.reference"),
    ({"members": 3, "reference_time": "2001-01-01T00:00:00Z"}, 422, "ensemble.reference_time"),
])
def test_bad_ensemble_table_refused_naming_the_key(server, ensemble, status, named):
    body = ensemble_scene()
    body["ensemble"] = ensemble
    answer = server.client.post("/v1/forecasts", json=body)
    assert answer.status_code == status, answer.text
    assert named in answer.json()["detail"]


def test_ensemble_not_a_table_refused(server):
    body = ensemble_scene()
    body["ensemble"] = 20
    answer = server.client.post("/v1/forecasts", json=body)
    assert answer.status_code == 422 and "ensemble" in answer.json()["detail"]


def test_cancel_a_running_ensemble(server, finished):
    client = server.client
    # 96-h members (a few seconds each), so that the members still run when the cancel arrives
    answer = client.post("/v1/forecasts", json=ensemble_scene(members=4, seed=99, duration_hours=96.0))
    assert answer.status_code == 202, answer.text
    forecast_id = answer.json()["id"]
    path = f"/v1/forecasts/{forecast_id}"
    wait_for(client, path, lambda b: b["status"] == "running" and b["ensemble"]["states"]
             and any(m["status"] in ("submitted", "running") for m in b["ensemble"]["states"]), timeout_s=120.0)
    cancelled = client.delete(path)
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert cancelled.json()["ensemble"]["members"] == 4
    # the worker process notices, cancels the members on the cluster and exits; the run folder goes
    run_dir = server.state_dir / "runs" / forecast_id
    deadline = time.monotonic() + 30.0
    while run_dir.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not run_dir.exists()
    body = client.get(path).json()
    assert body["status"] == "cancelled" and body["ensemble"]["done"] < 4
    # the worker process stopped by itself (members cancelled on the cluster), not killed after the grace period
    # the worker logs before it exits and the pool removes the folder after; the wait only
    # covers a loaded machine's scheduling of the two processes' writes to the one log
    deadline = time.monotonic() + 10.0
    while True:
        lines = [line for line in server.log().splitlines() if forecast_id in line]
        if any("run cancelled" in line for line in lines) or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    worker_lines = [line for line in lines if '"path"' not in line]   # not the access log
    assert any("run cancelled" in line for line in lines), worker_lines[-8:]
    assert not any("run succeeded" in line for line in lines)
    assert not any("did not stop in time" in line for line in lines)
    assert client.get(f"{path}/ensemble.json").status_code == 404


def _worker_processes(server):
    """The dask worker processes of the service's ensemble cluster (psutil.Process)."""
    import psutil

    service = psutil.Process(server.process.pid)
    clusters = [p for p in service.children() if "service.cluster" in " ".join(p.cmdline())]
    assert len(clusters) == 1, [p.cmdline() for p in service.children()]
    return [p for p in clusters[0].children() if "spawn_main" in " ".join(p.cmdline())]


def test_cancel_is_honoured_while_a_cluster_worker_does_not_answer(server, finished):
    """A dask worker that does not answer (stopped here; on a loaded machine, its event
    loop held up behind a long kernel) must not hold up the cancel: the job's worker
    process still stops by itself, before the pool kills it after CANCEL_GRACE_S."""
    import signal

    client = server.client
    # 48 h members (some seconds each): still computing when the cancel comes
    answer = client.post("/v1/forecasts", json=ensemble_scene(members=4, seed=101, duration_hours=48.0))
    assert answer.status_code == 202, answer.text
    forecast_id = answer.json()["id"]
    path = f"/v1/forecasts/{forecast_id}"
    wait_for(client, path, lambda b: b["status"] == "running" and b["ensemble"]["states"]
             and any(m["status"] == "running" for m in b["ensemble"]["states"]),
             timeout_s=120.0)   # the queue, the worker process's start and a first member on two busy cores
    workers = _worker_processes(server)
    assert len(workers) == 2, [p.cmdline() for p in workers]
    stopped = workers[0]
    stopped.send_signal(signal.SIGSTOP)
    try:
        # two of the member loop's one-second polls: by now the job's worker process has
        # asked the stopped worker which members it runs, and waits for the answer
        time.sleep(2.0)
        asked = time.monotonic()
        assert client.delete(path).status_code == 200
        # the worker logs before it exits; the pool kills it 10 s (CANCEL_GRACE_S) after the
        # cancel: look until then and a little after, so that a kill would be in the log
        lines = []
        while time.monotonic() - asked < 15.0:
            lines = [line for line in server.log().splitlines() if forecast_id in line and '"path"' not in line]
            if any("worker finished" in line for line in lines):
                break
            time.sleep(0.2)
    finally:
        stopped.send_signal(signal.SIGCONT)
    assert any("run cancelled" in line for line in lines), lines[-8:]
    assert not any("did not stop in time" in line for line in lines), lines[-8:]
    assert client.get(path).json()["status"] == "cancelled"


def test_schedules_take_ensemble_scenes(server):
    client = server.client
    body = ensemble_scene(members=50)
    answer = client.post("/v1/schedules", json={"name": "ens-too-big", "cron": "0 0 1 1 *", "scene": body,
                                                "start_rule": "scene"})
    assert answer.status_code == 422 and "ICEDRIFT_MAX_ENSEMBLE_MEMBERS" in answer.json()["detail"]
    answer = client.post("/v1/schedules", json={"name": "ens-yearly", "cron": "0 0 1 1 *", "scene": ensemble_scene(),
                                                "start_rule": "scene"})
    assert answer.status_code == 201, answer.text
    assert answer.json()["scene"]["ensemble"]["members"] == 3
    assert client.delete("/v1/schedules/ens-yearly").status_code in (200, 204)


def test_the_cluster_dies_with_the_service(server, finished):
    """Last in the module: SIGKILL the service; its cluster process (parent-death signal)
    closes its worker processes and exits."""
    import psutil

    service = psutil.Process(server.process.pid)
    clusters = [p for p in service.children() if "service.cluster" in " ".join(p.cmdline())]
    assert len(clusters) == 1, [p.cmdline() for p in service.children()]
    family = [clusters[0]] + clusters[0].children(recursive=True)
    assert len(family) >= 3   # the cluster process and its 2 worker processes
    server.kill()
    gone, alive = psutil.wait_procs(family, timeout=40.0)   # close(timeout=20) and the nannies' own grace
    assert not alive, [p.cmdline() for p in alive]
