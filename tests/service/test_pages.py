"""The map page's routes over real HTTP (``icedrift serve`` on loopback, a real SQLite
file, a real forecast computed by the service's worker): static files, the
coastline endpoint against the full-resolution GSHHG land, and the map data
against the particles.nc, fields.nc and ice_edge.geojson the run wrote."""
from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import httpx
import netCDF4
import numpy as np
import pytest
import shapely
from shapely.geometry import shape

from forecast.bench.service_inputs import scene, write_inputs
from forecast.bench.service_server import Server, wait_for
from forecast.coast import land_geometry
from forecast.errors import InputError
from service.web import mapdata

TOKEN = "pages-token-91c2"
WEB = Path(__file__).resolve().parents[2] / "service" / "web"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    root = tmp_path_factory.mktemp("pages")
    write_inputs(root / "data")
    srv = Server(root / "state", root / "data", ICEDRIFT_API_TOKEN=TOKEN).start(timeout_s=120)   # a busy CI machine starts slowly
    with httpx.Client(base_url=srv.url, headers=AUTH, timeout=30.0) as client:
        answer = client.post("/v1/forecasts", json=scene(name="pages-test", duration_hours=2.0))
        assert answer.status_code == 202, answer.text
        srv.forecast_id = answer.json()["id"]
        body = wait_for(client, f"/v1/forecasts/{srv.forecast_id}", lambda b: b["status"] not in ("queued", "running"),
                        timeout_s=180)
        assert body["status"] == "succeeded", (body, srv.log()[-3000:])
        srv.client = client
        srv.run_dir = srv.state_dir / "runs" / srv.forecast_id
        yield srv
    srv.stop()


def decode(text: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(text), dtype="<f4")


# ------------------------------------------------------------------ pages and static files
@pytest.mark.parametrize("path", ["/", "/forecasts/anything"])
def test_pages_need_no_token_and_forbid_other_origins(server, path):
    answer = httpx.get(server.url + path)
    assert answer.status_code == 200 and answer.headers["content-type"].startswith("text/html")
    policy = answer.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "connect-src 'self'" in policy


def test_page_config_says_a_token_is_needed_without_serving_it(server):
    answer = httpx.get(f"{server.url}/page-config.json")
    assert answer.json() == {"token_required": True} and TOKEN not in answer.text


def test_every_asset_the_pages_name_is_served(server):
    for page in ("index.html", "forecast.html"):
        html = (WEB / page).read_text()
        assets = re.findall(r'(?:src|href)="(/static/[^"]+)"', html)
        assert assets, page
        for asset in assets:
            answer = httpx.get(server.url + asset)
            assert answer.status_code == 200, asset
            assert answer.headers["content-type"].split(";")[0] in ("text/javascript", "text/css", "image/svg+xml")
    for module in (WEB / "static").glob("*.js"):
        for imported in re.findall(r'from "\./([^"]+)"', module.read_text()):
            assert (WEB / "static" / imported).is_file(), f"{module.name} imports a missing {imported}"


@pytest.mark.parametrize("path", ["/static/../routers/pages.py", "/static/%2e%2e/mapdata.py", "/static/nothing.js",
                                  "/static/vendor/leaflet-1.9.4", "/static/../../../pyproject.toml"])
def test_static_serves_nothing_outside_its_folder(server, path):
    answer = httpx.get(server.url + path)
    assert answer.status_code == 404
    assert "[build-system]" not in answer.text and "APIRouter" not in answer.text


def test_no_page_loads_anything_from_elsewhere():
    """Closed network: our own HTML, scripts and styles name no other host."""
    for path in [*WEB.glob("*.html"), *(WEB / "static").glob("*.js"), *(WEB / "static").glob("*.css")]:
        text = path.read_text().replace("http://www.w3.org/2000/svg", "")
        assert not re.search(r"https?://|//[a-z0-9.-]+\.[a-z]{2,}/", text), path.name


def test_vendored_leaflet_is_the_pinned_release():
    readme = (WEB / "README.md").read_text()
    folder = WEB / "static" / "vendor" / "leaflet-1.9.4"
    for name in ("leaflet.js", "leaflet.css"):
        digest = hashlib.sha256((folder / name).read_bytes()).hexdigest()
        assert digest in readme, f"{name}: sha256 {digest} is not the one recorded in service/web/README.md"
    assert "Leaflet 1.9.4" in (folder / "leaflet.js").read_text()[:200]
    assert "BSD 2-Clause" in (folder / "LICENSE.txt").read_text() or "Redistribution" in (folder / "LICENSE.txt").read_text()


# ------------------------------------------------------------------ coastline
def test_coastline_needs_the_token(server):
    assert httpx.get(f"{server.url}/v1/coastline", params={"bbox": "121,40,122,41"}).status_code == 401


@pytest.mark.parametrize("bbox, named", [("121,40,122", "bbox"), ("a,b,c,d", "bbox"), ("122,40,121,41", "bbox"),
                                         ("0,-80,40,80", "bbox"), ("121,40,122,nan", "bbox")])
def test_bad_bbox_is_422_naming_it(server, bbox, named):
    answer = server.client.get("/v1/coastline", params={"bbox": bbox})
    assert answer.status_code == 422 and named in answer.json()["detail"]


def test_coastline_of_a_forecast_is_its_box_widened(server):
    by_forecast = server.client.get("/v1/coastline", params={"forecast": server.forecast_id}).json()
    lon_min, lat_min, lon_max, lat_max = scene()["domain"]["bbox"]
    margin = max(0.5, 0.5 * max(lon_max - lon_min, lat_max - lat_min))   # pages.COAST_MARGIN_DEG, _FRACTION
    # the server does the same arithmetic and str()s it, which round-trips: exact under approx's default rel 1e-6
    assert by_forecast["bbox"] == pytest.approx([lon_min - margin, lat_min - margin, lon_max + margin, lat_max + margin])
    by_box = server.client.get("/v1/coastline", params={"bbox": ",".join(map(str, by_forecast["bbox"]))}).json()
    assert by_box["features"] == by_forecast["features"]
    assert any((server.state_dir / "coast-cache").iterdir())   # kept for a restarted service
    assert server.client.get("/v1/coastline", params={"forecast": "nope"}).status_code == 404
    for params in ({}, {"forecast": server.forecast_id, "bbox": "121,40,122,41"}):
        answer = server.client.get("/v1/coastline", params=params)
        assert answer.status_code == 422 and "bbox" in answer.json()["detail"]


def test_coastline_file_cache_answers_a_fresh_process(tmp_path):
    from service.web import coastline

    bbox = (121.4, 40.3, 122.2, 40.9)
    built = coastline.coastline_geojson(bbox, None, tmp_path)
    (cached,) = tmp_path.iterdir()
    assert json.loads(cached.read_text()) == json.loads(json.dumps(built))
    coastline._CACHE.clear()   # as in a restarted service
    marked = json.loads(cached.read_text())
    marked["features"][0]["properties"]["source"] = "from the file"
    cached.write_text(json.dumps(marked))
    assert coastline.coastline_geojson(bbox, None, tmp_path)["features"][0]["properties"]["source"] == "from the file"


def test_bad_tolerance_is_422_naming_it(server):
    answer = server.client.get("/v1/coastline", params={"bbox": "121,40,122,41", "tolerance_deg": 5})
    assert answer.status_code == 422 and "tolerance_deg" in answer.json()["detail"]


def test_coastline_is_the_gshhg_land_simplified_within_its_tolerance(server):
    bbox = (120.5, 39.5, 122.5, 41.0)   # Liaodong Bay: coasts on three sides
    body = server.client.get("/v1/coastline", params={"bbox": ",".join(map(str, bbox))}).json()
    (feature,) = body["features"]
    props = feature["properties"]
    simple = shape(feature["geometry"])
    full = land_geometry(bbox, source="gshhg")
    tolerance = props["tolerance_deg"]
    assert simple.is_valid and simple.geom_type in ("MultiPolygon", "Polygon")
    assert props["vertices"] < props["vertices_full_resolution"] / 3   # it is simplified: far fewer points
    for ring in [p.exterior for p in getattr(simple, "geoms", [simple])]:
        assert ring.coords[0] == ring.coords[-1]
    # Douglas-Peucker keeps every point within the tolerance of the original line, so
    # the two coasts are within tolerance of each other in the Hausdorff sense (plus the
    # rounding to 1e-5 degree: 0.5e-5 in each coordinate), and the land area changes by at
    # most perimeter * tolerance.
    assert shapely.hausdorff_distance(simple.boundary, full.boundary) <= tolerance + 0.71e-5
    assert shapely.symmetric_difference(simple, full).area <= full.boundary.length * tolerance


# ------------------------------------------------------------------ map data
def test_map_data_needs_the_token_and_a_known_forecast(server):
    assert httpx.get(f"{server.url}/v1/map/{server.forecast_id}").status_code == 401
    answer = server.client.get("/v1/map/no-such-forecast")
    assert answer.status_code == 404 and "no-such-forecast" in answer.json()["detail"]
    assert server.client.get(f"/v1/map/{server.forecast_id}", params={"max_particles": 0}).status_code == 422


def test_map_particles_are_the_products_values(server):
    with netCDF4.Dataset(server.run_dir / "particles.nc") as nc:
        lon = np.ma.filled(nc["lon"][:].astype(np.float64), np.nan)
        lat = np.ma.filled(nc["lat"][:].astype(np.float64), np.nan)
        thickness = np.ma.filled(nc["thickness"][:].astype(np.float64), np.nan)
    n_total, n_times = lon.shape
    wanted = 10
    assert n_total > wanted
    body = server.client.get(f"/v1/map/{server.forecast_id}", params={"max_particles": wanted}).json()
    particles = body["particles"]
    assert (particles["count"], particles["total"], particles["n_times"]) == (wanted, n_total, n_times)
    rows = mapdata.sample_indices(n_total, wanted)
    assert np.unique(rows).size == wanted and rows.max() < n_total
    got_lon = decode(particles["lon"]).reshape(wanted, n_times)
    got_thickness = decode(particles["thickness"]).reshape(wanted, n_times)
    # float32 on the wire: 1e-5 degree (about 1 m) is the float32 spacing near 121 degrees, times 2
    np.testing.assert_allclose(got_lon, lon[rows], atol=2e-5, equal_nan=True)
    np.testing.assert_allclose(decode(particles["lat"]).reshape(wanted, n_times), lat[rows], atol=2e-5, equal_nan=True)
    # float32 on the wire: relative rounding 6e-8, so 1e-6
    np.testing.assert_allclose(got_thickness, thickness[rows], rtol=1e-6, equal_nan=True)
    low, high = particles["thickness_range_m"]
    # high = low + 0.1, both rounded to 4 decimals: their float difference is 0.1 to ~1e-17, within approx's default
    assert low <= np.nanmedian(thickness) <= high or high - low == pytest.approx(0.1)
    everything = server.client.get(f"/v1/map/{server.forecast_id}").json()["particles"]
    assert everything["count"] == n_total   # below the default sample size every particle is drawn


def test_map_vectors_are_the_gridded_drift_where_there_is_ice(server):
    body = server.client.get(f"/v1/map/{server.forecast_id}").json()
    vectors = body["vectors"]
    with netCDF4.Dataset(server.run_dir / "fields.nc") as nc:
        siu = np.ma.filled(nc["siu"][:].astype(np.float64), np.nan)
        siconc = np.ma.filled(nc["siconc"][:].astype(np.float64), 0.0)
        grid_lon = nc["lon"][:]
    step = max(1, int(np.ceil(grid_lon.size / mapdata.VECTOR_GRID)))
    assert len(vectors["lon"]) == len(grid_lon[::step]) and len(vectors["times"]) == siu.shape[0]
    u = decode(vectors["u"]).reshape(siu.shape[0], len(vectors["lat"]), len(vectors["lon"]))
    lat_step = max(1, int(np.ceil(siu.shape[1] / mapdata.VECTOR_GRID)))
    expected = siu[:, ::lat_step, ::step].copy()
    expected[~(siconc[:, ::lat_step, ::step] >= 0.15)] = np.nan
    np.testing.assert_allclose(u, expected, rtol=1e-6, equal_nan=True)   # float32 round trip of float32 data
    assert np.isfinite(u).any()


def test_map_ice_edge_is_the_product_simplified(server):
    body = server.client.get(f"/v1/map/{server.forecast_id}").json()
    product = json.loads((server.run_dir / "ice_edge.geojson").read_text())
    assert [e["time"] for e in body["ice_edge"]] == [f["properties"]["time"] for f in product["features"]]
    assert body["particles"]["times"] == [e["time"] for e in body["ice_edge"]]
    bbox = body["bbox"]
    tolerance = mapdata.EDGE_TOLERANCE_FRACTION * np.hypot(bbox[2] - bbox[0], bbox[3] - bbox[1])
    for edge, feature in zip(body["ice_edge"], product["features"]):
        original = shape(feature["geometry"])
        if original.is_empty:
            assert edge["geometry"]["coordinates"] == []
            continue
        simple = shape(edge["geometry"])
        # as for the coastline: within the tolerance, plus the rounding to 1e-4 degree
        # (at most 0.5e-4 in each coordinate, so 0.71e-4 degree)
        assert shapely.hausdorff_distance(simple.boundary, original.boundary) <= tolerance + 0.71e-4
        assert edge["ice_extent_km2"] == feature["properties"]["ice_extent_km2"]


def test_map_data_is_built_once_per_version_of_the_products(server, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name in ("particles.nc", "fields.nc", "ice_edge.geojson"):
        (run / name).write_bytes((server.run_dir / name).read_bytes())
    bbox = scene()["domain"]["bbox"]
    first = mapdata.map_document(run, bbox, 7)
    (cached,) = (run / mapdata.CACHE_FOLDER).iterdir()
    assert cached.read_bytes() == first
    mapdata._CACHE.clear()   # a fresh process: the file answers
    cached.write_bytes(first.replace(b'"count":7', b'"count":-7'))   # marks that the file, not a rebuild, answered
    assert b'"count":-7' in mapdata.map_document(run, bbox, 7)
    edge = json.loads((run / "ice_edge.geojson").read_text())
    edge["features"] = edge["features"][:1]
    (run / "ice_edge.geojson").write_text(json.dumps(edge))   # a new version of a product: rebuilt
    rebuilt = json.loads(mapdata.map_document(run, bbox, 7))
    assert rebuilt["particles"]["count"] == 7 and len(rebuilt["ice_edge"]) == 1
    assert len(list((run / mapdata.CACHE_FOLDER).iterdir())) == 2


def test_map_data_builds_in_threads_do_not_crash(server):
    """HDF5 here is not thread-safe: without mapdata.NETCDF_LOCK, concurrent reads in a
    thread pool (as the server's) fail with 'NetCDF: HDF error' or a segfault. Run in a
    child process so that a crash is a failed test, not a dead test run."""
    code = (
        "import sys\n"
        "from concurrent.futures import ThreadPoolExecutor\n"
        "from pathlib import Path\n"
        "from service.web import mapdata\n"
        "run = Path(sys.argv[1])\n"
        "def build(k):\n"
        "    return (mapdata.particle_sample(run / 'particles.nc', 5)['count']\n"
        "            + len(mapdata.drift_vectors(run / 'fields.nc')['times']))\n"
        "with ThreadPoolExecutor(4) as pool:\n"
        "    print(sum(pool.map(build, range(300))))\n")
    child = subprocess.run([sys.executable, "-c", code, str(server.run_dir)], capture_output=True, text=True,
                           timeout=240)
    assert child.returncode == 0, child.stderr[-2000:]


@pytest.mark.parametrize("page", ["/", "/forecasts/{id}"])
def test_serving_a_page_prepares_the_map_data(server, page):
    cache = server.run_dir / mapdata.CACHE_FOLDER
    before = set(cache.iterdir()) if cache.is_dir() else set()
    edge = server.run_dir / "ice_edge.geojson"
    os.utime(edge, ns=(edge.stat().st_atime_ns, edge.stat().st_mtime_ns + 10**9))   # a version never built
    answer = httpx.get(server.url + page.format(id=server.forecast_id))   # no token, no API call
    assert answer.status_code == 200
    wait_for(server.client, "/healthz", lambda body: cache.is_dir() and set(cache.iterdir()) - before, timeout_s=30)
    assert httpx.get(f"{server.url}/forecasts/no-such-forecast").status_code == 200   # the page reports it itself


def test_missing_or_broken_products_are_named(server, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name in ("particles.nc", "fields.nc", "ice_edge.geojson"):
        (run / name).write_bytes((server.run_dir / name).read_bytes())
    bbox = scene()["domain"]["bbox"]
    (run / "ice_edge.geojson").write_text('{"type": "FeatureCollection"}')
    with pytest.raises(InputError, match="ice_edge.geojson"):
        mapdata.map_document(run, bbox)
    with netCDF4.Dataset(run / "particles.nc", "w") as nc:   # a trajectory file without thickness
        nc.createDimension("trajectory", 2)
        nc.createDimension("time", 1)
        nc.createVariable("time", "f8", ("time",), fill_value=False).setncatts(
            {"units": "hours since 2026-01-01", "calendar": "standard"})
        for name in ("lon", "lat"):
            nc.createVariable(name, "f8", ("trajectory", "time"))[:] = 1.0
    with pytest.raises(InputError, match="particles.nc.*'thickness'"):
        mapdata.particle_sample(run / "particles.nc", 10)
    (run / "fields.nc").unlink()
    with pytest.raises(FileNotFoundError, match="fields.nc"):
        mapdata.map_document(run, bbox)
