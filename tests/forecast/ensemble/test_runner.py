"""Ensembles on a dask LocalCluster of process workers: the same seed gives the same
products, a killed worker loses nothing, SPS equals IIEE for one member, the CLI entry.

The members are the seed case (samples/liaodong_1999) shortened to 1 h of free drift,
so that the whole module stays near half a minute on two busy cores.
"""
import json
import os
import signal
import threading
import time
from pathlib import Path

import netCDF4
import numpy as np
import pytest
from rich.console import Console

from forecast.bench.ensemble import compare_products
from forecast.ensemble import SCHEDULER_ENV, load_ensemble_scene, run_ensemble
from forecast.ensemble.cli import run_ensemble_cli
from forecast.ensemble.runner import WORKER_ENV, ensemble_client, resolve_scheduler
from forecast.errors import SceneError

SCENE = Path(__file__).resolve().parents[3] / "samples" / "liaodong_1999" / "scene.toml"
SHORT = ["duration_hours=1", "physics.rheology=free-drift", "output.interval_hours=0.5"]
FIELD_NAMES = ("siconc_mean", "siconc_spread", "sithick_mean", "sithick_spread", "sivol_mean", "sivol_spread",
               "ice_probability")


@pytest.fixture(scope="module")
def cluster():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=40, env=dict(WORKER_ENV)) as local:
        with Client(local) as client:
            yield local, client


def _fields(path):
    with netCDF4.Dataset(path) as nc:
        return {name: np.ma.filled(nc[name][:], np.nan) for name in FIELD_NAMES}


def _same_products(a: Path, b: Path) -> bool:
    fa, fb = _fields(a / "ensemble_fields.nc"), _fields(b / "ensemble_fields.nc")
    same_fields = all(np.array_equal(fa[n], fb[n], equal_nan=True) for n in FIELD_NAMES)
    report_a = json.loads((a / "ensemble_report.json").read_text())
    report_b = json.loads((b / "ensemble_report.json").read_text())
    return same_fields and report_a == report_b


@pytest.fixture(scope="module")
def reference_run(cluster, tmp_path_factory):
    scene, settings = load_ensemble_scene(SCENE, SHORT + ["ensemble.members=4", "ensemble.seed=42"])
    out = tmp_path_factory.mktemp("first")
    result = run_ensemble(scene, settings, out, scheduler=cluster[0].scheduler_address)
    return scene, settings, out, result


def test_same_seed_same_products(cluster, reference_run, tmp_path, monkeypatch):
    scene, settings, first, result = reference_run
    assert sorted(p.name for p in first.iterdir()) == ["ensemble.json", "ensemble_fields.nc", "ensemble_report.json"]
    assert result.record["cluster"]["embedded"] is False
    assert [m["member"] for m in result.record["members"]] == [0, 1, 2, 3]
    assert result.record["shared_forcing_bytes"] > 0
    # again through the CLI entry, the scheduler given by the environment variable
    monkeypatch.setenv(SCHEDULER_ENV, cluster[0].scheduler_address)
    console = Console(record=True, width=160)
    code = run_ensemble_cli(SCENE, tmp_path / "again", SHORT + ["ensemble.members=4", "ensemble.seed=42"], console,
                            show_progress=False)
    assert code == 0
    text = console.export_text()
    assert "P(ice arrives)" in text and "JZ20-2" in text and cluster[0].scheduler_address in text
    assert _same_products(first, tmp_path / "again")
    same = compare_products(first, tmp_path / "again")   # the reproducibility benchmark's comparison
    assert same["fields_largest_difference"] == 0.0 and all(same[k] for k in (
        "fields_identical", "attributes_identical", "report_identical", "record_identical"))
    other = settings.model_copy(update={"seed": 43})
    run_ensemble(scene, other, tmp_path / "other")
    assert not _same_products(first, tmp_path / "other")   # the comparison can fail
    differs = compare_products(first, tmp_path / "other")
    assert not differs["fields_identical"] and differs["fields_largest_difference"] > 0.0
    assert not differs["report_identical"] and not differs["record_identical"]


def test_products_are_consistent(reference_run):
    scene, settings, out, _ = reference_run
    fields = _fields(out / "ensemble_fields.nc")
    probability = fields["ice_probability"]
    water = np.isfinite(probability)
    assert np.all((probability[water] >= 0) & (probability[water] <= 1))
    # 4 members: a probability is a multiple of 1/4 (float32 of k/4 is exact)
    assert np.array_equal(probability[water] * 4, np.round(probability[water] * 4))
    assert np.nanmax(fields["siconc_spread"]) > 0.0
    report = json.loads((out / "ensemble_report.json").read_text())
    names = [p["name"] for p in report["platforms"]]
    assert names == [p.name for p in scene.platforms]
    for platform in report["platforms"]:
        arrived = platform["series"]["probability_arrived"]
        assert arrived == sorted(arrived)   # probability of arrival by time never decreases
        assert all(a >= b for a, b in zip(arrived, platform["series"]["probability_ice"]))
        q = platform["load_mn"]
        assert q["q0.05"] <= q["q0.5"] <= q["q0.95"]
        # a sum of counts / members over the levels: a few ulp off 1, abs 1e-12
        assert sum(platform["risk_level_probability"].values()) == pytest.approx(1.0, abs=1e-12)


def test_killed_worker_loses_nothing(cluster, reference_run, tmp_path):
    local, client = cluster
    scene, settings, first, _ = reference_run
    pids = client.run(os.getpid)
    killed = {}

    def kill_first_busy_worker():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            busy = [address for address, keys in client.processing().items()
                    if any(str(k).startswith("icedrift-member-") for k in keys)]
            if busy:
                killed[busy[0]] = pids[busy[0]]
                os.kill(pids[busy[0]], signal.SIGKILL)
                return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_first_busy_worker)
    killer.start()
    result = run_ensemble(scene, settings, tmp_path / "lost", scheduler=local.scheduler_address)
    killer.join()
    assert killed, "no worker was busy with a member"
    dead_pid = next(iter(killed.values()))
    assert dead_pid not in [m["pid"] for m in result.record["members"]]
    assert len(result.record["members"]) == settings.members
    assert _same_products(first, tmp_path / "lost")
    client.wait_for_workers(2, timeout=60)   # the nanny restarted the worker


def test_one_member_sps_equals_iiee(cluster, tmp_path):
    from forecast.metrics import integrated_ice_edge_error
    from forecast.projection import LocalProjection
    from forecast.writers.sph_interpolation import OutputGrid

    scene, _ = load_ensemble_scene(SCENE, SHORT)
    grid = OutputGrid.for_bbox(scene.domain.bbox, scene.output.grid_spacing_deg,
                               LocalProjection.for_bbox(scene.domain.bbox))
    rng = np.random.default_rng(8)
    reference = np.clip(rng.normal(0.15, 0.3, (grid.lat.size, grid.lon.size)), 0.0, 1.0)
    path = tmp_path / "observed.nc"
    with netCDF4.Dataset(path, "w") as nc:
        nc.createDimension("lat", grid.lat.size)
        nc.createDimension("lon", grid.lon.size)
        for name, values, units in (("lat", grid.lat, "degrees_north"), ("lon", grid.lon, "degrees_east")):
            var = nc.createVariable(name, "f8", (name,))
            var.setncatts({"standard_name": {"lat": "latitude", "lon": "longitude"}[name], "units": units})
            var[:] = values
        var = nc.createVariable("ice_conc", "f8", ("lat", "lon"))
        var.setncatts({"standard_name": "sea_ice_area_fraction", "units": "1"})
        var[:] = reference
    scene, settings = load_ensemble_scene(SCENE, SHORT + ["ensemble.members=1", f"ensemble.reference={path}"])
    result = run_ensemble(scene, settings, tmp_path / "one", scheduler=cluster[0].scheduler_address)
    verification = json.loads((tmp_path / "one" / "ensemble_report.json").read_text())["verification"]
    with netCDF4.Dataset(tmp_path / "one" / "ensemble_fields.nc") as nc:
        final = np.ma.filled(nc["siconc_mean"][-1].astype(float), np.nan)
        area = nc["cell_area"][:]
    water = np.isfinite(final)
    edge = integrated_ice_edge_error(np.where(water, final, np.nan), np.where(water, reference, np.nan), area)
    assert edge.iiee_km2 > 0.0
    # one member: (P - O)^2 is 1 exactly where forecast and reference disagree; the
    # reference is sampled at its own nodes (bilinear weights 0/1), so only summation order differs
    assert verification["sps_km2"] == pytest.approx(edge.iiee_km2, rel=1e-9)
    assert verification["member_iiee_km2"][0] == pytest.approx(edge.iiee_km2, rel=1e-9)
    assert result.record["members"][0]["wind_speed_factor"] == 1.0   # the control member


def test_cli_errors_name_the_key(tmp_path, monkeypatch):
    console = Console(record=True, width=160)
    with pytest.raises(SceneError, match="ensemble.members"):
        run_ensemble_cli(SCENE, tmp_path / "bad", ["ensemble.members=-1"], console, False)
    with pytest.raises(SceneError, match="--scheduler"):
        resolve_scheduler("localhost:8786")
    monkeypatch.setenv(SCHEDULER_ENV, "8786")
    with pytest.raises(SceneError, match=SCHEDULER_ENV):
        resolve_scheduler(None)
    assert resolve_scheduler("tcp://10.0.0.5:8786") == "tcp://10.0.0.5:8786"


def test_a_failed_ensemble_leaves_no_run_folder_and_a_file_is_no_run_folder(tmp_path):
    """Bad input (forcing that does not cover 200 h) into a folder that did not exist leaves
    no empty folder behind; --out naming a file is an InputError naming it. Both fail before
    any cluster is contacted."""
    from forecast.errors import InputError

    scene, settings = load_ensemble_scene(SCENE, ["duration_hours=200", "ensemble.members=2"])
    with pytest.raises(InputError, match="does not cover the run"):
        run_ensemble(scene, settings, tmp_path / "runs" / "new")
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "a-file").write_text("not a folder")
    with pytest.raises(InputError, match="a-file: cannot be the run folder"):
        run_ensemble(scene, settings, tmp_path / "a-file")


def _refused():
    from forecast.ensemble.member import MemberFailure

    return MemberFailure(3, "UnstableConfiguration", "the dynamics step became unstable")


def _slow():
    time.sleep(30)


def test_a_refused_member_stops_the_run_and_cancel_is_polled(cluster):
    from forecast.ensemble.runner import _gather
    from forecast.errors import Cancelled, UserError

    client = cluster[1]
    seen = []
    futures = {client.submit(_refused, pure=False): 3}
    with pytest.raises(UserError, match="ensemble member 3: the dynamics step became unstable"):
        _gather(client, futures, None, None, lambda m, status, info: seen.append((m, status)))
    # "running" too when a poll caught the member on its worker
    assert seen[-1] == (3, "failed") and set(seen[:-1]) <= {(3, "running")}
    futures = {client.submit(_slow, pure=False): 0}
    started = time.monotonic()
    with pytest.raises(Cancelled):
        _gather(client, futures, None, lambda: time.monotonic() - started > 1.5, None)
    assert time.monotonic() - started < 10.0   # polled about every second, not at the member's end


def _member_after(seconds: float, member: int):
    from forecast.ensemble.member import MemberResult

    time.sleep(seconds)
    empty = np.zeros((1, 1))
    return MemberResult(member, np.zeros(1), np.zeros(1), np.zeros(1), empty, empty.astype(bool), {},
                        wall_s=seconds, host="worker-host")


def test_members_are_reported_running_while_a_worker_executes_them(cluster):
    from forecast.ensemble.runner import _gather

    client = cluster[1]
    seen = []
    # member 1 computes for 3 s: several one-second polls see it executing on its worker
    futures = {client.submit(_member_after, 3.0, 1, pure=False): 1}
    results = _gather(client, futures, None, None, lambda m, status, info: seen.append((m, status, info)))
    assert [r.member for r in results] == [1]
    assert [(m, status) for m, status, _ in seen] == [(1, "running"), (1, "done")]
    assert seen[0][2]["worker"] in client.scheduler_info()["workers"]
    assert seen[1][2] == {"wall_s": 3.0, "host": "worker-host"}


@pytest.fixture(scope="module")
def preloaded():
    from forecast.ensemble.shared import preload
    from forecast.pipeline import ingest

    scene, _ = load_ensemble_scene(SCENE, SHORT)
    return scene, preload(ingest(scene))


def test_members_never_open_an_input_file(preloaded, monkeypatch):
    import xarray

    import forecast.readers
    from forecast.ensemble.member import MemberResult, run_member
    from forecast.ensemble.perturbations import MemberPerturbation

    def refuse(*args, **kwargs):
        raise AssertionError(f"a member opened {args[:1]}")

    monkeypatch.setattr(xarray, "open_dataset", refuse)
    monkeypatch.setattr(forecast.readers, "open_dataset", refuse)
    scene, inputs = preloaded
    result = run_member(inputs, scene, "digest", MemberPerturbation(1, wind_speed_factor=1.2, edge_shift_x_m=900.0))
    assert isinstance(result, MemberResult) and result.fields["siconc"].shape[0] == 3


def test_member_refusal_is_returned_not_raised(preloaded):
    from forecast.ensemble.member import MemberFailure, run_member
    from forecast.ensemble.perturbations import MemberPerturbation

    scene, inputs = preloaded
    # an offset of -1 across the threshold removes every cell's ice: the seeding refuses the member
    failure = run_member(inputs, scene, "digest",
                         MemberPerturbation(5, concentration_offset=-1.0, concentration_crosses_threshold=True))
    assert isinstance(failure, MemberFailure) and failure.member == 5
    assert "concentration" in failure.message


def test_member_refusal_names_the_members_perturbation(preloaded):
    """A member refused for its perturbed inputs says what its perturbation was: the message
    names the scene's ice file, which holds ice, and a failed run writes no ensemble.json
    with the draws. The initial ice moved 60 km east leaves the box without ice."""
    from forecast.ensemble.member import MemberFailure, run_member
    from forecast.ensemble.perturbations import MemberPerturbation

    scene, inputs = preloaded
    failure = run_member(inputs, scene, "digest", MemberPerturbation(2, wind_speed_factor=1.1, edge_shift_x_m=6e4))
    assert isinstance(failure, MemberFailure)
    assert "no ice with concentration >= 0.15" in failure.message
    assert failure.message.endswith("; this member's perturbation: wind x 1.100 rotated +0.0 deg, "
                                    "initial ice moved by (+60000, +0) m")
    assert MemberPerturbation(0).summary() == "none (the control)"


def test_embedded_cluster_runs_single_threaded_process_workers():
    with ensemble_client(None, 1, 5) as client:
        env = client.run(lambda: (os.getpid(), os.environ.get("NUMBA_NUM_THREADS")))
    (pid, threads), = env.values()
    assert pid != os.getpid() and threads == "1"


def test_embedded_cluster_serves_on_a_free_loopback_port():
    """dask's default status port, 8787, held by another cluster on the machine (here a
    plain socket): the embedded cluster takes a free loopback port without the "Port 8787 is
    already in use" warning that dask's default gives on the user's terminal."""
    import socket
    import warnings

    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))
        holder.listen()
    except OSError:
        pass                    # already held by something else: the case under test either way
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with ensemble_client(None, 1, 1) as client:
                link = client.dashboard_link
    finally:
        holder.close()
    assert not [w for w in caught if "already in use" in str(w.message)]
    assert link.startswith("http://127.0.0.1:") and ":8787/" not in link


def test_existing_cluster_workers_must_run_this_version(cluster, monkeypatch):
    from forecast.ensemble import runner
    from forecast.errors import UserError

    client = cluster[1]
    runner._check_workers(client, "tcp://test")
    monkeypatch.setattr(runner, "_icedrift_version", lambda: "0.0.0-other")
    with pytest.raises(UserError, match="runs icedrift .*, this client 0.0.0-other"):
        runner._check_workers(client, "tcp://test")


def test_cancel_is_honoured_while_a_worker_does_not_answer(cluster):
    """One worker that does not answer (here stopped with SIGSTOP; in service, its event
    loop held up behind a long kernel on a loaded machine) holds every ``Client.run`` up for
    as long: the member loop still sees the cancel within its poll, not when the worker
    answers again (the service kills a worker process that takes CANCEL_GRACE_S = 10 s)."""
    from forecast.ensemble.runner import _gather
    from forecast.errors import Cancelled

    client = cluster[1]
    pids = client.run(os.getpid)
    futures = {client.submit(_member_after, 4.0, m, pure=False): m for m in range(2)}
    stopped = next(iter(pids.values()))
    os.kill(stopped, signal.SIGSTOP)
    # the worker answers again after 15 s, past the service's grace period, so that a loop
    # that waits for it ends (and fails below) instead of hanging the test
    resume = threading.Timer(15.0, os.kill, (stopped, signal.SIGCONT))
    resume.start()
    seen = []
    try:
        started = time.monotonic()
        with pytest.raises(Cancelled):
            _gather(client, futures, None, lambda: time.monotonic() - started > 2.0,
                    lambda m, status, info: seen.append((m, status)))
        took = time.monotonic() - started
    finally:
        resume.cancel()
        os.kill(stopped, signal.SIGCONT)
    # asked at 2 s: one 1 s poll, the scheduler's answer to the cancel of the members and
    # room for two loaded cores; the loop that waited for the stopped worker took 15 s
    assert took < 2.0 + 4.0, took
    assert (0, "done") not in seen and (1, "done") not in seen   # cancelled before the 4 s members ended
    # the watch thread, whose call the stopped worker held up, ends once the worker answers
    deadline = time.monotonic() + 20.0   # the worker's first answer after SIGCONT on two busy cores
    while any(t.name == "ensemble-running-watch" for t in threading.enumerate()) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(t.name == "ensemble-running-watch" for t in threading.enumerate())
    client.wait_for_workers(2, timeout=60)   # both workers still there for the tests after


def test_cancel_is_honoured_while_a_worker_holds_up_the_start(cluster, monkeypatch, tmp_path):
    """Before the members too: the version check of an existing cluster's workers (and
    the broadcast scatter) wait for every worker's answer; a cancel asked meanwhile is
    honoured within the poll, not when the stopped worker answers again."""
    from forecast.ensemble import runner
    from forecast.errors import Cancelled

    local, client = cluster
    scene, settings = load_ensemble_scene(SCENE, SHORT + ["ensemble.members=2", "ensemble.seed=5"])
    checking = []
    real_check = runner._check_workers

    def check_workers(*args, **kwargs):
        checking.append(time.monotonic())   # the run has reached the workers' check
        return real_check(*args, **kwargs)

    monkeypatch.setattr(runner, "_check_workers", check_workers)
    stopped = next(iter(client.run(os.getpid).values()))
    os.kill(stopped, signal.SIGSTOP)
    # the worker answers again after 15 s, past the service's grace period, so that a run
    # that waits for it ends (and fails below) instead of hanging the test
    resume = threading.Timer(15.0, os.kill, (stopped, signal.SIGCONT))
    resume.start()
    try:
        with pytest.raises(Cancelled):
            run_ensemble(scene, settings, tmp_path / "held", scheduler=local.scheduler_address,
                         cancel=lambda: bool(checking) and time.monotonic() - checking[0] > 1.0)
        took = time.monotonic() - checking[0]
    finally:
        resume.cancel()
        os.kill(stopped, signal.SIGCONT)
    # asked 1 s into the check: one 1 s poll and room for two loaded cores; the run that
    # waited for the stopped worker went on to its member loop only after the 15 s
    assert took < 1.0 + 4.0, took
    assert not (tmp_path / "held" / "ensemble.json").exists()
    client.wait_for_workers(2, timeout=60)   # both workers still there for the tests after


def test_scattered_inputs_keep_a_copy_on_every_worker(cluster):
    """The broadcast inputs stay on both workers while no task waits on them: the
    scheduler's active memory manager (on by default, every 2 s) would drop the copy on
    one of them, and a later death of the other would lose the inputs."""
    from forecast.ensemble.runner import ensemble_client

    local, _ = cluster
    with ensemble_client(local.scheduler_address, None, 2) as client:
        assert not client.amm.running()
        [future] = client.scatter([np.arange(1000.0)], broadcast=True, hash=False)
        # three of the manager's 2-s intervals (distributed's default
        # active-memory-manager.interval): without keep_replicas the copy count falls to
        # 1 within one or two of them (measured 4.5 s at most)
        time.sleep(6.0)
        assert len(client.who_has([future])[future.key]) == 2
        client.cancel([future])
