"""Service benchmarks (``icedrift bench service`` and ``icedrift bench service-schema``).

service: 50 concurrent HTTP clients (two client processes) poll a computing forecast's status, list the
forecasts and download a finished forecast's products, on loopback, while the worker
computes. Each client asks about once a second (a poller); then the same clients go
back to back (saturation). Reports latency percentiles and errors for both (target for
the pollers: p99 < 200 ms, zero errors).

service-schema: a bounded schemathesis run against the service's OpenAPI schema with
the not_a_server_error check (schemathesis must be installed; it is not a dependency).

Both start ``icedrift serve`` in a subprocess with inputs written by
:mod:`forecast.bench.service_inputs`.
"""
from __future__ import annotations

import asyncio
import multiprocessing
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import psutil

from forecast.bench import benchmark
from forecast.bench.service_inputs import scene, write_inputs
from forecast.bench.service_server import Server, wait_for

TOKEN = "bench-token-5d1e"
CLIENTS = 50
# The clients' own event loop was the poll tail when all 50 ran in one process: the same
# clients from one process and from two gave p99 113-287 and 31-41 ms against the same
# idle API (docs/bench/service.md, 2026-12-15). Two processes, one per core.
CLIENT_PROCESSES = 2
POLL_INTERVAL_S = 1.0


async def _client_loop(base_url: str, paths: list[str], until: float, latencies: list, errors: list,
                       think_s: float, rng: random.Random) -> None:
    async with httpx.AsyncClient(base_url=base_url, headers={"Authorization": f"Bearer {TOKEN}"},
                                 timeout=30.0) as client:
        k = 0
        if think_s:
            await asyncio.sleep(rng.uniform(0.0, think_s))  # clients do not start in step
        while time.monotonic() < until:
            path = paths[k % len(paths)]
            k += 1
            t0 = time.perf_counter()
            try:
                answer = await client.get(path)
                await answer.aread()
                ok = answer.status_code == 200
            except httpx.HTTPError as exc:
                ok, answer = False, exc
            latencies.append(time.perf_counter() - t0)
            if not ok:
                errors.append(f"{path}: {getattr(answer, 'status_code', answer)}")
            if think_s:
                await asyncio.sleep(rng.uniform(0.5, 1.5) * think_s)


async def _load_clients(base_url: str, paths: list[str], seconds: float, think_s: float, first: int,
                        count: int) -> tuple[list, list]:
    latencies: list[float] = []
    errors: list[str] = []
    until = time.monotonic() + seconds
    rng = random.Random(1 + first)
    # Stagger the clients over the paths so that every kind of request runs all the time.
    await asyncio.gather(*(_client_loop(base_url, paths[i % len(paths):] + paths[:i % len(paths)], until,
                                        latencies, errors, think_s, rng) for i in range(first, first + count)))
    return latencies, errors


def _load_part(args: tuple) -> tuple[list, list]:
    return asyncio.run(_load_clients(*args))


def _load(base_url: str, paths: list[str], seconds: float, think_s: float) -> tuple[list, list]:
    """CLIENTS clients for ``seconds``, in CLIENT_PROCESSES processes; each waits about
    ``think_s`` between its requests (0: back to back, which measures saturation rather
    than a poller's experience)."""
    share = CLIENTS // CLIENT_PROCESSES
    jobs = [(base_url, paths, seconds, think_s, k * share, share if k < CLIENT_PROCESSES - 1 else CLIENTS - k * share)
            for k in range(CLIENT_PROCESSES)]
    with multiprocessing.get_context("spawn").Pool(CLIENT_PROCESSES) as pool:
        parts = pool.map(_load_part, jobs)
    return [t for lat, _ in parts for t in lat], [e for _, err in parts for e in err]


def _percentiles(latencies: list[float], errors: list[str], seconds: float, prefix: str) -> dict:
    ms = np.array(latencies) * 1000.0
    return {
        f"{prefix}_requests": int(ms.size), f"{prefix}_requests_per_s": round(ms.size / seconds, 1),
        f"{prefix}_errors": len(errors), f"{prefix}_first_errors": "; ".join(errors[:3]),
        f"{prefix}_p50_ms": round(float(np.percentile(ms, 50)), 1),
        f"{prefix}_p95_ms": round(float(np.percentile(ms, 95)), 1),
        f"{prefix}_p99_ms": round(float(np.percentile(ms, 99)), 1), f"{prefix}_max_ms": round(float(ms.max()), 1),
    }


def _server_share_within(metrics_text: str, bound: str) -> float:
    """Share of the GET requests the API itself (request in to response out, from its
    latency histogram) answered within ``bound`` seconds."""
    within = total = 0.0
    for line in metrics_text.splitlines():
        if line.startswith("icedrift_http_request_duration_seconds_bucket") and 'method="GET"' in line:
            if f'le="{bound}"' in line:
                within += float(line.rsplit(" ", 1)[1])
            elif 'le="+Inf"' in line:
                total += float(line.rsplit(" ", 1)[1])
    return within / total if total else float("nan")


def _start(root: Path) -> tuple[Server, httpx.Client]:
    write_inputs(root / "data")
    server = Server(root / "state", root / "data", ICEDRIFT_API_TOKEN=TOKEN, ICEDRIFT_MAX_WORKERS="1",
                    ICEDRIFT_LOG_LEVEL="WARNING").start()
    client = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=30.0)
    return server, client


@benchmark("service")
def service_load(quick: bool) -> dict:
    seconds = 10.0 if quick else 30.0
    root = Path(tempfile.mkdtemp(prefix="icedrift-bench-service-"))
    server, client = _start(root)
    try:
        done = client.post("/v1/forecasts", json=scene(name="bench-done")).json()["id"]
        wait_for(client, f"/v1/forecasts/{done}", lambda b: b["status"] == "succeeded", timeout_s=300)
        # viscous-plastic, so that it computes through both load phases (a free-drift run of
        # the same size finished within the first 30 s on the Intel machine, 2026-12-15)
        busy = client.post("/v1/forecasts", json=scene(name="bench-busy", duration_hours=60.0,
                                                        ice={"spacing_m": 250.0},
                                                        physics={"rheology": "viscous-plastic"})).json()["id"]
        wait_for(client, f"/v1/forecasts/{busy}", lambda b: b["status"] == "running" and b["progress"] > 0,
                 timeout_s=300)
        paths = [f"/v1/forecasts/{busy}", f"/v1/forecasts/{done}", "/v1/forecasts?limit=20",
                 f"/v1/forecasts/{done}/particles.geojson", f"/v1/forecasts/{done}/fields.nc",
                 f"/v1/forecasts/{done}/report.json"]
        load_before = os.getloadavg()[0]
        api = psutil.Process(server.process.pid)
        cpu_before = sum(api.cpu_times()[:2])
        # Pollers: each client asks about once a second (status, list, downloads in turn).
        polling = _percentiles(*_load(server.url, paths, seconds, POLL_INTERVAL_S), seconds, "poll")
        # CPU the API process spent per request: what the latency costs on an idle machine.
        api_cpu_ms = (sum(api.cpu_times()[:2]) - cpu_before) / max(polling["poll_requests"], 1) * 1000.0
        server_side = _server_share_within(client.get("/metrics").text, "0.2")
        running_after_poll = client.get(f"/v1/forecasts/{busy}").json()["status"] == "running"
        # Saturation: the same 50 clients back to back.
        saturation = _percentiles(*_load(server.url, paths, seconds / 2, 0.0), seconds / 2, "burst")
        load_after = os.getloadavg()[0]
        still = client.get(f"/v1/forecasts/{busy}").json()
        sizes = {p: len(client.get(p).content) for p in paths[3:]}
        client.delete(f"/v1/forecasts/{busy}")
    finally:
        client.close()
        server.stop()
        shutil.rmtree(root, ignore_errors=True)
    return {
        "clients": CLIENTS, "seconds": seconds, "poll_interval_s": POLL_INTERVAL_S, **polling, **saturation,
        "forecast_running_through_poll": running_after_poll, "forecast_still_running": still["status"] == "running", "forecast_progress": round(still["progress"], 3),
        "product_bytes": ", ".join(f"{p.rsplit('/', 1)[1]} {n}" for p, n in sizes.items()),
        "api_cpu_ms_per_request": round(api_cpu_ms, 2),
        "poll_server_side_share_within_200ms": round(server_side, 4),
        "load_average_1min": f"{load_before:.1f} before, {load_after:.1f} after",
        "poll_p99_below_200ms_no_errors": polling["poll_p99_ms"] < 200.0 and polling["poll_errors"] == 0,
    }


@benchmark("service-schema")
def service_schema(quick: bool) -> dict:
    schemathesis = shutil.which("schemathesis", path=str(Path(sys.executable).parent)) or shutil.which("schemathesis")
    if schemathesis is None:
        return {"skipped": "schemathesis is not installed (pip install schemathesis)"}
    version = subprocess.run([schemathesis, "--version"], capture_output=True, text=True).stdout.strip()
    root = Path(tempfile.mkdtemp(prefix="icedrift-bench-schema-"))
    server, client = _start(root)
    try:
        # One real forecast, so that the id-taking operations also see an existing id.
        client.post("/v1/forecasts", json=scene(name="schema-seed"))
        examples = 20 if quick else 100
        t0 = time.perf_counter()
        done = subprocess.run(
            [schemathesis, "run", f"{server.url}/openapi.json", "-H", f"Authorization: Bearer {TOKEN}",
             "--checks", "not_a_server_error", "--max-examples", str(examples), "--seed", "1", "--no-color",
             "--suppress-health-check", "all"],
            capture_output=True, text=True, timeout=1800, cwd=root)
        elapsed = time.perf_counter() - t0
        summary = [line for line in done.stdout.splitlines() if "generated" in line or "passed" in line]
        errors_logged = sum('"level": "ERROR"' in line for line in server.log().splitlines())
    finally:
        client.close()
        server.stop()
        shutil.rmtree(root, ignore_errors=True)
    return {"schemathesis": version, "max_examples": examples, "exit_code": done.returncode,
            "summary": summary[-1].strip() if summary else done.stdout[-300:],
            "server_errors_logged": errors_logged, "schema_run_s": round(elapsed, 1),
            "no_500s": done.returncode == 0 and errors_logged == 0}
