"""The service's ensemble cluster (service/cluster.py) across its start and its death:
``icedrift serve`` in a subprocess on loopback with the default ICEDRIFT_MAX_WORKERS = 1,
a real SQLite file, the seed sample's inputs and the service's own LocalCluster (one
process worker). The cluster process is held (SIGSTOP) while it starts and killed
(SIGKILL) on its own, the service left running.

Tests in order, sharing the server: the cluster's first start, then its death between
jobs, then its death during a run. Around them, without the server: the store's claim
filter, and an in-process pool whose cluster start times out.
"""
from __future__ import annotations

import re
import shutil
import time
from pathlib import Path

import httpx
import psutil
import pytest

from forecast.bench.service_server import Server, sample_scene_json, wait_for
from service import jobs
from service.db import init_db, make_engine

SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999"
WAITING_S = 180.0   # cluster start-up and members on two busy cores


def seed_scene(duration_hours: float = 1.0, **ensemble) -> dict:
    """The seed sample's scene as JSON (files under ``liaodong_1999/``), free drift, with
    an ``ensemble`` table when members are given."""
    body = sample_scene_json()
    body["duration_hours"] = duration_hours
    body["physics"]["rheology"] = "free-drift"
    body["output"]["interval_hours"] = 0.5
    if ensemble:
        body["ensemble"] = ensemble
    return body


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("cluster")
    shutil.copytree(SAMPLE, root / "data" / "liaodong_1999")
    srv = Server(root / "state", root / "data", ICEDRIFT_ENSEMBLE_WORKERS="1", ICEDRIFT_MAX_WORKERS="1",
                 ICEDRIFT_MAX_ATTEMPTS="2").start()
    with httpx.Client(base_url=srv.url, timeout=10.0) as client:
        srv.client = client
        yield srv
    srv.stop()


def cluster_process(server, timeout_s: float = 30.0) -> psutil.Process:
    """The service's one cluster process (``python -m service.cluster``), waited for."""
    service = psutil.Process(server.process.pid)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = [p for p in service.children() if "service.cluster" in " ".join(p.cmdline())]
        if found:
            assert len(found) == 1, [p.cmdline() for p in found]
            return found[0]
        time.sleep(0.01)
    raise AssertionError(f"no cluster process after {timeout_s} s:\n{server.log()[-3000:]}")


def kill_cluster(server) -> None:
    """SIGKILL the cluster process alone; its worker processes follow it (dask's parent watch)."""
    cluster = cluster_process(server)
    family = [cluster] + cluster.children(recursive=True)
    assert len(family) >= 2, "the cluster process has no worker process"
    cluster.kill()
    gone, alive = psutil.wait_procs(family, timeout=30.0)
    assert not alive, [p.cmdline() for p in alive]
    assert server.process.poll() is None   # the service itself runs on


def metric(server, name: str) -> float:
    text = server.client.get("/metrics").text
    found = re.search(rf"^{re.escape(name)} (\S+)$", text, re.MULTILINE)
    return float(found.group(1)) if found else 0.0


def submit(server, body: dict) -> str:
    answer = server.client.post("/v1/forecasts", json=body)
    assert answer.status_code == 202, answer.text
    return answer.json()["id"]


def test_claim_passes_over_refused_jobs(tmp_path):
    """The store side of the pool's filter: refused jobs stay queued, in their order."""
    sf = init_db(make_engine(f"sqlite:///{tmp_path / 'icedrift.db'}"))
    first, _ = jobs.submit(sf, {"name": "e", "ensemble": {"members": 2}}, "digest-e", "e")
    second, _ = jobs.submit(sf, {"name": "d"}, "digest-d", "d")
    claim = jobs.claim_next(sf, "host", accept=lambda scene: "ensemble" not in scene)
    assert claim.job_id == second.id
    assert jobs.get(sf, first.id).status == "queued"
    assert jobs.claim_next(sf, "host", accept=lambda scene: "ensemble" not in scene) is None
    assert jobs.claim_next(sf, "host").job_id == first.id


def test_deterministic_forecast_runs_while_the_cluster_starts(server):
    """The first ensemble starts the cluster; a deterministic forecast submitted after it
    runs to the end while the cluster process is held mid-start, with the one worker slot."""
    client = server.client
    ensemble_id = submit(server, seed_scene(members=2, seed=11))
    cluster = cluster_process(server)
    cluster.suspend()   # hold the start, however long the forecast below takes
    try:
        assert "ensemble cluster started" not in server.log(), "the cluster was up before it could be held"
        single_id = submit(server, seed_scene())
        done = wait_for(client, f"/v1/forecasts/{single_id}", lambda b: b["status"] == "succeeded",
                        timeout_s=WAITING_S)
        assert done["progress"] == 1.0
        waiting = client.get(f"/v1/forecasts/{ensemble_id}").json()
        assert waiting["status"] == "queued" and waiting["attempts"] == 0, waiting
        assert "ensemble cluster started" not in server.log()
    finally:
        cluster.resume()
    final = wait_for(client, f"/v1/forecasts/{ensemble_id}", lambda b: b["status"] == "succeeded",
                     timeout_s=WAITING_S)
    assert final["ensemble"]["done"] == 2 and final["attempts"] == 1
    assert metric(server, 'icedrift_ensemble_cluster_starts_total{reason="first"}') == 1
    assert metric(server, "icedrift_ensemble_cluster_lost_total") == 0


def test_cluster_killed_between_jobs_is_restarted(server):
    client = server.client
    before = cluster_process(server).pid
    kill_cluster(server)
    forecast_id = submit(server, seed_scene(members=2, seed=12))
    final = wait_for(client, f"/v1/forecasts/{forecast_id}", lambda b: b["status"] == "succeeded",
                     timeout_s=WAITING_S)
    assert final["ensemble"]["done"] == 2 and final["attempts"] == 1
    assert cluster_process(server).pid != before
    assert metric(server, 'icedrift_ensemble_cluster_starts_total{reason="restart"}') == 1
    assert metric(server, "icedrift_ensemble_cluster_lost_total") == 1
    assert "ensemble cluster process ended (exit code -9)" in server.log()


def test_cluster_killed_during_a_run_retries_then_fails_the_job(server):
    """Killed in each of the job's two attempts: re-queued after the first, failed after the
    second with the reason in its status and each unfinished member's; the service runs on."""
    client = server.client
    forecast_id = submit(server, seed_scene(duration_hours=6.0, members=2, seed=13))
    path = f"/v1/forecasts/{forecast_id}"

    def on_the_cluster(attempt):
        return lambda b: (b["status"] == "running" and b["attempts"] == attempt and b["ensemble"]["states"]
                          and any(m["status"] in ("submitted", "running") for m in b["ensemble"]["states"]))

    wait_for(client, path, on_the_cluster(1), timeout_s=WAITING_S)
    kill_cluster(server)
    wait_for(client, path, on_the_cluster(2), timeout_s=WAITING_S)   # re-queued, a new cluster, run again
    kill_cluster(server)
    final = wait_for(client, path, lambda b: b["status"] == "failed", timeout_s=60.0)
    assert final["error"] == "the ensemble cluster stopped during the run (attempt 2 of 2)", final
    states = final["ensemble"]["states"]
    assert states and all(m["status"] in ("done", "failed") for m in states)
    assert all("stopped answering" in m["error"] for m in states if m["status"] == "failed")
    assert any(m["status"] == "failed" for m in states)
    lines = [line for line in server.log().splitlines() if forecast_id in line]
    assert sum("ensemble cluster lost" in line for line in lines) == 2, lines[-10:]
    assert not any("Traceback" in line for line in lines)
    assert metric(server, "icedrift_ensemble_cluster_lost_total") == 3
    assert metric(server, 'icedrift_ensemble_cluster_starts_total{reason="restart"}') == 2
    assert metric(server, 'icedrift_run_failures_total{reason="cluster"}') == 1
    assert client.get("/healthz").status_code == 200


def test_a_cluster_that_does_not_start_fails_the_ensembles_only(tmp_path):
    """In-process pool on a real SQLite file: a cluster start that times out fails the
    oldest ensemble with the reason, the next ensemble tries a new start, and a
    deterministic forecast queued between them is claimed during the first start."""
    from forecast.bench.service_inputs import scene, write_inputs
    from service.metrics import Metrics
    from service.queue import WorkerPool
    from service.scenes import accept
    from service.settings import Settings

    write_inputs(tmp_path / "data")
    settings = Settings(data_dir=tmp_path / "data", state_dir=tmp_path / "state", heartbeat_s=0.2,
                        worker_poll_s=0.1, ensemble_workers=1)
    settings.prepare()
    sf = init_db(make_engine(settings.database_url))
    metrics = Metrics()
    metrics.bind(sf)
    pool = WorkerPool(settings, sf, metrics)
    pool.cluster.start_timeout_s = 0.05
    first, _ = jobs.submit(sf, {"name": "e1", "ensemble": {"members": 2}}, "digest-e1", "e1")
    _, canonical, digest = accept(scene(name="single", duration_hours=1.0), settings)
    single, _ = jobs.submit(sf, canonical, digest, "single")
    second, _ = jobs.submit(sf, {"name": "e2", "ensemble": {"members": 2}}, "digest-e2", "e2")
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and jobs.get(sf, second.id).status != "failed":
            pool.tick()
            time.sleep(0.05)
        failed = [jobs.get(sf, job.id) for job in (first, second)]
        for job in failed:
            assert job.status == "failed" and job.error == "the ensemble cluster did not start within 0.05 s", job.error
        # claimed while the first start was under way (one slot: the failures waited for it to free)
        assert jobs.get(sf, single.id).started <= failed[0].finished
        assert jobs.get(sf, single.id).status in ("running", "succeeded")
        assert pool.cluster.starts == {"first": 1, "restart": 1} and pool.cluster.process is None
        sample = metrics.registry.get_sample_value
        assert sample("icedrift_run_failures_total", {"reason": "cluster"}) == 2
        assert sample("icedrift_ensemble_cluster_starts_total", {"reason": "restart"}) == 1
        service = psutil.Process()
        assert not [p for p in service.children(recursive=True) if "service.cluster" in " ".join(p.cmdline())]
    finally:
        pool.stop()


def test_a_cluster_process_that_ends_before_reading_its_configuration(tmp_path, monkeypatch):
    """A cluster process gone before it reads its configuration (the write to its stdin
    fails) is a failed start with the reason, not an exception in the starting thread;
    the next poll starts again."""
    import subprocess
    import sys

    from service import cluster as cluster_module
    from service.cluster import ClusterError, EnsembleCluster
    from service.settings import Settings

    class ClosedPipe:
        def __init__(self, pipe):
            self.pipe = pipe

        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def close(self):
            self.pipe.close()

    real_popen = subprocess.Popen

    def popen(args, **kwargs):
        process = real_popen([sys.executable, "-c", "pass"], **kwargs)
        process.stdin = ClosedPipe(process.stdin)
        return process

    monkeypatch.setattr(cluster_module.subprocess, "Popen", popen)
    settings = Settings(data_dir=tmp_path / "data", state_dir=tmp_path / "state", ensemble_workers=1)
    settings.prepare()
    cluster = EnsembleCluster(settings)
    try:
        assert cluster.poll() is None
        cluster._starter.join(timeout=30)
        with pytest.raises(ClusterError, match="ended while starting"):
            cluster.poll()
        assert cluster.poll() is None and cluster.starts == {"first": 1, "restart": 1}
    finally:
        cluster.close()
    assert cluster._starting is None or cluster._starting.poll() is not None
