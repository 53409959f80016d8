"""The HTTP API over real HTTP: ``icedrift serve`` in a subprocess on loopback, a
real SQLite file, real NetCDF inputs and the real pipeline (shared CONTRACT.md "HTTP API")."""
from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import httpx
import pytest
import xarray as xr

from forecast.bench.service_inputs import scene, write_inputs
from forecast.bench.service_server import Server, sample_scene_json, wait_for

TOKEN = "test-token-7f3a9c"
SCHEDULE = "every-minute"


SAMPLE = Path(__file__).resolve().parents[2] / "samples" / "liaodong_1999"


def seed_scene(folder: str, duration_hours: float = 2.0) -> dict:
    """The seed sample's scene as JSON, its files in ``folder`` under the data directory."""
    body = sample_scene_json(folder)
    body["duration_hours"] = duration_hours
    return body


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("api")
    write_inputs(root / "data")
    shutil.copytree(SAMPLE, root / "data" / "liaodong_1999")
    (root / "outside.nc").write_bytes(b"not for you")
    (root / "data" / "escape.nc").symlink_to(root / "outside.nc")
    srv = Server(root / "state", root / "data", ICEDRIFT_API_TOKEN=TOKEN, ICEDRIFT_MAX_WORKERS="2",
                 ICEDRIFT_SCHEDULER_TICK_S="1", ICEDRIFT_MAX_REQUEST_BYTES="20000", ICEDRIFT_MAX_PARTICLES="20000").start()
    with httpx.Client(base_url=srv.url, headers={"Authorization": f"Bearer {TOKEN}"}, timeout=10.0) as client:
        # Created first so that its first minute boundary passes while the other tests run.
        answer = client.post("/v1/schedules", json={"name": SCHEDULE, "cron": "* * * * *",
                                                    "scene": scene(name="scheduled")})
        assert answer.status_code == 201, answer.text
        srv.client = client
        yield srv
    srv.stop()


@pytest.fixture()
def client(server):
    return server.client


def test_healthz_needs_no_token(server):
    answer = httpx.get(f"{server.url}/healthz")
    assert answer.status_code == 200 and answer.json()["database"] == "ok"


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}])
def test_no_token_401(server, headers):
    for method, path in (("GET", "/v1/forecasts"), ("POST", "/v1/forecasts"), ("GET", "/v1/schedules")):
        answer = httpx.request(method, f"{server.url}{path}", headers=headers, json=scene())
        assert answer.status_code == 401, (method, path, answer.text)
        assert "bearer token" in answer.json()["detail"]
    # before the body is parsed or measured, and before routing: a caller without the token
    # learns nothing from a 422, 413 or 404
    for method, path, kwargs in (("POST", "/v1/forecasts", {"content": b"{not json"}),
                                 ("POST", "/v1/forecasts", {"content": b"x" * (8 * 2 ** 20)}),
                                 ("GET", "/v1/no-such-route", {})):
        answer = httpx.request(method, f"{server.url}{path}", headers={**headers, "Content-Type": "application/json"},
                               **kwargs)
        assert answer.status_code == 401, (method, path, answer.status_code)
        assert answer.headers["www-authenticate"] == "Bearer"


@pytest.mark.parametrize("where, value", [
    ({"forcing": {"atmosphere": "../outside.nc"}}, "forcing.atmosphere"),
    ({"ice": {"file": "escape.nc"}}, "ice.file"),
    ({"ice": {"file": "/etc/passwd"}}, "ice.file"),
])
def test_path_escape_403(client, where, value):
    answer = client.post("/v1/forecasts", json=scene(**where))
    assert answer.status_code == 403, answer.text
    assert value in answer.json()["detail"]


def test_unknown_scene_key_422(client):
    answer = client.post("/v1/forecasts", json=scene(physics={"ice_strenght": 1e4}))
    assert answer.status_code == 422
    assert "physics.ice_strenght" in answer.json()["detail"]


@pytest.mark.parametrize("body, named", [
    (scene(duration_hours=100000.0), "duration_hours"),
    (scene(ice={"spacing_m": 100.0}), "ICEDRIFT_MAX_PARTICLES"),
    (scene(forcing={"atmosphere": "atmosphere\u0000.nc"}), "forcing.atmosphere"),   # NUL byte: was a 500
    ({"name": "x"}, "start"),
    ([1, 2, 3], "body"),
])
def test_bad_scene_422_names_problem(client, body, named):
    answer = client.post("/v1/forecasts", json=body)
    assert answer.status_code == 422, answer.text
    assert named in answer.json()["detail"]


def test_inputs_that_cannot_run_the_scene_are_refused_at_submission(client):
    """The forcing covers the sample's 96 h, not 200: a 422 naming the file and both ranges,
    not a 202 and a forecast that fails once the client polls; nothing is queued."""
    before = client.get("/v1/forecasts").json()["count"]
    answer = client.post("/v1/forecasts", json=scene(name="too-long", duration_hours=200.0))
    assert answer.status_code == 422, answer.text
    detail = answer.json()["detail"]
    assert "does not cover the run" in detail and "atmosphere.nc" in detail
    assert client.get("/v1/forecasts").json()["count"] == before


def test_a_platform_on_land_is_refused_at_submission(client):
    """JZ9-3 moved onto the shore (122.4 E, 40.95 N is land in GSHHG): its report would say
    risk "none" whatever the ice does, so the scene is a 422 naming the platform; nothing is queued."""
    before = client.get("/v1/forecasts").json()["count"]
    body = seed_scene("liaodong_1999")
    body["platforms"][0].update(lon=122.4, lat=40.95)
    answer = client.post("/v1/forecasts", json=body)
    assert answer.status_code == 422, answer.text
    assert "key 'platforms.0': JZ9-3 at 122.4, 40.95 lies on land" in answer.json()["detail"]
    assert client.get("/v1/forecasts").json()["count"] == before


def test_malformed_json_and_missing_file(client):
    answer = client.post("/v1/forecasts", content=b"{not json", headers={"Content-Type": "application/json"})
    assert answer.status_code == 422
    answer = client.post("/v1/forecasts", json=scene(forcing={"atmosphere": "nope.nc"}))
    assert answer.status_code == 422 and "nope.nc" in answer.json()["detail"]


def test_request_too_large_413(client):
    big = scene(name="big")
    big["platforms"] = [{"name": f"p{i}", "lon": 121.1, "lat": 40.1, "width_m": 1.0} for i in range(400)]
    answer = client.post("/v1/forecasts", json=big)
    assert answer.status_code == 413 and "ICEDRIFT_MAX_REQUEST_BYTES" in answer.json()["detail"]


def test_streamed_request_too_large_413(client):
    # No Content-Length (chunked transfer): the limit is enforced while the body arrives.
    def chunks():
        yield b'{"name": "'
        for _ in range(30):
            yield b"x" * 1000
        yield b'"}'

    answer = client.post("/v1/forecasts", content=chunks(), headers={"Content-Type": "application/json"})
    assert answer.status_code == 413 and "ICEDRIFT_MAX_REQUEST_BYTES" in answer.json()["detail"]


def test_unknown_forecast_404(client):
    assert client.get("/v1/forecasts/" + "0" * 32).status_code == 404
    assert client.delete("/v1/forecasts/" + "0" * 32).status_code == 404


def test_round_trip_and_identical_submission(client, tmp_path):
    # The seed case (real GSHHG coastline, ERA5-layout wind, tidal currents), 2 h of it.
    body = seed_scene("liaodong_1999")
    first = client.post("/v1/forecasts", json=body)
    assert first.status_code == 202, first.text
    created = first.json()
    assert created["status"] == "queued" and set(created["links"]) >= {"self", "fields.nc", "particles.geojson"}
    only = client.post("/v1/forecasts", json=scene(name="few", output={"products": ["fields.nc"]})).json()
    assert set(only["links"]) == {"self", "fields.nc", "run.json"}  # run.json is always written
    client.delete(f"/v1/forecasts/{only['id']}")
    again = client.post("/v1/forecasts", json=body)
    assert again.status_code == 200 and again.json()["id"] == created["id"]
    forecast_id = created["id"]
    early = client.get(f"/v1/forecasts/{forecast_id}/fields.nc")  # the run takes seconds: not written yet
    assert early.status_code == 404 and "does not exist" in early.json()["detail"]
    status = wait_for(client, f"/v1/forecasts/{forecast_id}",
                      lambda b: b["status"] in ("succeeded", "failed", "cancelled"), timeout_s=240)
    assert status["status"] == "succeeded", status
    assert status["progress"] == 1.0 and status["started"] and status["finished"]

    fields = client.get(f"/v1/forecasts/{forecast_id}/fields.nc")
    assert fields.status_code == 200 and fields.headers["content-type"] == "application/x-netcdf"
    (tmp_path / "fields.nc").write_bytes(fields.content)
    with xr.open_dataset(tmp_path / "fields.nc", engine="netcdf4") as ds:
        assert {"siconc", "sithick", "sivol", "siu", "siv"} <= set(ds.data_vars)
        assert ds.siconc.attrs["standard_name"] == "sea_ice_area_fraction"
        assert ds.sizes["time"] == 3  # 2 h at 1 h interval: 0, 1, 2 h
        assert float(ds.siconc.max()) <= 1.0 and float(ds.siconc.min()) >= 0.0
        assert float(ds.siconc.max()) > 0.15  # the seed's ice patch is in the product
        assert "liaodong-1999" in json.dumps(dict(ds.attrs))

    particles = client.get(f"/v1/forecasts/{forecast_id}/particles.geojson")
    assert particles.status_code == 200 and particles.headers["content-type"] == "application/geo+json"
    collection = particles.json()
    assert collection["type"] == "FeatureCollection" and collection["features"]
    assert all(f["geometry"]["type"] == "LineString" for f in collection["features"])

    platform = client.get(f"/v1/forecasts/{forecast_id}/platforms/JZ9-3")
    assert platform.status_code == 200 and platform.json()["name"] == "JZ9-3" and "risk_level" in platform.json()
    missing = client.get(f"/v1/forecasts/{forecast_id}/platforms/nowhere")
    assert missing.status_code == 404 and "JZ20-2" in missing.json()["detail"]
    for product, media_type in (("report.html", "text/html"), ("map.png", "image/png"),
                                ("ice_edge.geojson", "application/geo+json"), ("run.json", "application/json")):
        answer = client.get(f"/v1/forecasts/{forecast_id}/{product}")
        assert answer.status_code == 200 and answer.headers["content-type"].startswith(media_type), product
    assert client.get(f"/v1/forecasts/{forecast_id}/nonsense.bin").status_code == 404
    listed = client.get("/v1/forecasts", params={"status": "succeeded"}).json()
    assert forecast_id in [item["id"] for item in listed["data"]] and listed["count"] == len(listed["data"])
    assert all(item["schedule"] is None or item["schedule"] == SCHEDULE for item in listed["data"])
    # a misspelt filter is refused rather than ignored (it would list every forecast)
    answer = client.get("/v1/forecasts", params={"statu": "failed"})
    assert answer.status_code == 422 and "'statu'" in answer.json()["detail"]


def test_cancel_running(client, server):
    body = scene(name="to-cancel", duration_hours=24.0, ice={"spacing_m": 600.0})
    created = client.post("/v1/forecasts", json=body).json()
    path = f"/v1/forecasts/{created['id']}"
    # Cancelled as soon as a worker has it: the worker's heartbeat turns the cancellation
    # into the pipeline's cancel signal wherever the run has got to.
    wait_for(client, path, lambda b: b["status"] == "running", timeout_s=180, interval_s=0.1)
    answer = client.delete(path)
    assert answer.status_code == 200 and answer.json()["status"] == "cancelled"
    assert client.delete(path).status_code == 409
    run_dir = server.state_dir / "runs" / created["id"]
    deadline = time.monotonic() + 20
    while run_dir.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not run_dir.exists()  # the worker stopped and its partial products were removed
    assert client.get(path).json()["status"] == "cancelled"
    assert client.get(f"{path}/fields.nc").status_code == 404


def test_cancel_queued(client):
    # Two long runs fill both workers; a third waits in the queue and is cancelled there.
    ids = [client.post("/v1/forecasts", json=scene(name=f"fill-{i}", duration_hours=24.0,
                                                    ice={"spacing_m": 600.0})).json()["id"] for i in range(3)]
    third = client.get(f"/v1/forecasts/{ids[2]}").json()
    assert third["status"] == "queued"
    for forecast_id in ids:
        assert client.delete(f"/v1/forecasts/{forecast_id}").json()["status"] == "cancelled"
    assert client.get(f"/v1/forecasts/{ids[2]}").json()["started"] is None


def test_metrics(server):
    text = httpx.get(f"{server.url}/metrics").text
    assert "icedrift_queue_depth" in text and "icedrift_run_duration_seconds_bucket" in text
    assert 'icedrift_jobs{status="succeeded"}' in text
    assert 'route="/v1/forecasts/{forecast_id}"' in text  # latency by route template, not by id


def test_schedule_rejections(client):
    base = {"name": "bad", "cron": "0 0 * * *", "scene": scene(name="bad")}
    answer = client.post("/v1/schedules", json={**base, "cron": "61 * * * *"})
    assert answer.status_code == 422 and "cron" in answer.json()["detail"]
    # valid to croniter but never firing (30 February): was a 500
    answer = client.post("/v1/schedules", json={**base, "cron": "0 0 30 2 *"})
    assert answer.status_code == 422 and "never fires" in answer.json()["detail"]
    # six fields: croniter reads the sixth as seconds, a run every scheduler tick
    answer = client.post("/v1/schedules", json={**base, "cron": "* * * * * *"})
    assert answer.status_code == 422 and "five fields" in answer.json()["detail"]
    answer = client.post("/v1/schedules", json={**base, "scene": scene(forcing={"atmosphere": "../outside.nc"})})
    assert answer.status_code == 403 and "forcing.atmosphere" in answer.json()["detail"]
    answer = client.post("/v1/schedules", json={**base, "scene": scene(ice={"spacing_m": 100.0})})
    assert answer.status_code == 422 and "ICEDRIFT_MAX_PARTICLES" in answer.json()["detail"]
    # the start rule in the scene's [schedule] table: a bad value names the key, a contradiction is refused
    answer = client.post("/v1/schedules", json={**base, "scene": {**scene(name="bad"),
                                                                  "schedule": {"start_rule": "noon"}}})
    assert answer.status_code == 422 and "schedule.start_rule" in answer.json()["detail"]
    answer = client.post("/v1/schedules", json={**base, "start_offset_hours": -3.0,
                                                "scene": {**scene(name="bad"), "schedule": {"start_offset_hours": -6}}})
    assert answer.status_code == 422 and "contradicts" in answer.json()["detail"]
    answer = client.post("/v1/schedules", json={**base, "name": "yearly", "cron": "0 0 1 1 *",
                                                "scene": {**scene(name="yearly"), "schedule": {"start_offset_hours": -6}}})
    assert answer.status_code == 201, answer.text
    assert (answer.json()["start_rule"], answer.json()["start_offset_hours"]) == ("fire-time", -6.0)
    assert client.delete("/v1/schedules/yearly").status_code == 204
    answer = client.post("/v1/schedules", json={**base, "name": SCHEDULE})
    assert answer.status_code == 409 and SCHEDULE in answer.json()["detail"]
    assert client.delete("/v1/schedules/nothing-here").status_code == 404


def test_schedule_fires(client):
    listed = client.get("/v1/schedules").json()
    assert [s["name"] for s in listed["data"]] == [SCHEDULE]
    found = wait_for(client, f"/v1/forecasts?schedule={SCHEDULE}", lambda b: b["count"] >= 1, timeout_s=75,
                     interval_s=0.5)
    job = found["data"][0]
    assert job["schedule"] == SCHEDULE and job["name"] == "scheduled"
    assert client.get(f"/v1/schedules/{SCHEDULE}").json()["last_job"] == job["id"]
    assert client.delete(f"/v1/schedules/{SCHEDULE}").status_code == 204
    assert client.get(f"/v1/schedules/{SCHEDULE}").status_code == 404


def test_log_is_json_without_secrets(server):
    lines = [line for line in server.log().splitlines() if line.startswith("{")]
    assert lines and all(json.loads(line)["level"] for line in lines)
    assert any(json.loads(line).get("forecast_id") for line in lines)
    assert TOKEN not in server.log()
