"""Run an ensemble on dask.distributed and write its products.

``run_ensemble(scene, settings, out_dir)``:

1. ingest the scene once on the client (forecast.pipeline.ingest) and preload its
   forcing into memory (forecast.ensemble.shared);
2. connect to the cluster: ``scheduler`` (``tcp://host:port``), else the
   ``ICEDRIFT_DASK_SCHEDULER`` environment variable, else an embedded LocalCluster of
   process workers (one thread each, ``workers`` of them, default min(members, CPUs));
3. scatter the preloaded inputs to every worker (``Client.scatter(broadcast=True)``):
   members get them from worker memory and never open an input file;
4. submit one task per member (forecast.ensemble.member.run_member) with
   ``retries = ensemble.retries`` for unexpected failures (a member refused with a
   UserError returns it instead and stops the run, without retrying); a task whose
   worker dies is re-run elsewhere by the scheduler
   (``distributed.scheduler.allowed-failures``, default 3), and the scattered inputs
   survive on the other workers;
5. gather the members as they complete (progress per member), then write
   ensemble_fields.nc and ensemble_report.json and last ensemble.json
   (forecast.ensemble.products), each to a temporary name renamed when complete.

Member results depend only on (scene, seed, member): which worker runs a member, and
how often, does not change the products.
"""
from __future__ import annotations

import json
import os
import queue
import shutil
import threading
import time as wallclock
import uuid
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from forecast.ensemble.member import MemberFailure, run_member
from forecast.ensemble.perturbations import draw_members, perturb_scene
from forecast.ensemble.products import (ensemble_fields, open_reference, platform_products, reference_scores,
                                        write_ensemble_fields)
from forecast.ensemble.shared import preload, shared_bytes
from forecast.errors import Cancelled, SceneError, UserError
from forecast.products import make_run_folder, remove_made_folders

SCHEDULER_ENV = "ICEDRIFT_DASK_SCHEDULER"
#: the ensemble products (written in this order, ensemble.json last) and their media types
PRODUCT_TYPES = {"ensemble_fields.nc": "application/x-netcdf", "ensemble_report.json": "application/json",
                 "ensemble.json": "application/json"}
PRODUCTS = tuple(PRODUCT_TYPES)
WORK_DIR = ".ensemble-work"
#: environment of the embedded cluster's worker processes: one member per core, so the
#: numba and BLAS thread pools are one thread each (and results do not depend on them)
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "NUMBA_THREADING_LAYER": "workqueue", "OMP_NUM_THREADS": "1",
              "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: where an embedded cluster's scheduler serves its HTTP routes (health, metrics): loopback, a
#: free port. dask's default (``dashboard_address=None``) takes port 8787 and, when another
#: cluster on the machine holds it (the service's, another ensemble), warns "Port 8787 is
#: already in use" on the user's terminal before it picks another port.
STATUS_ADDRESS = "127.0.0.1:0"
SCHEDULER_PROTOCOLS = ("tcp://", "tls://", "ucx://", "inproc://")
#: seconds between two looks at ``cancel`` while the run waits on the cluster: the longest
#: the member loop waits for a member to complete before it looks again (docs/service.md,
#: Cancellation)
POLL_S = 1.0
#: seconds between two "which members are executing" questions to the workers
#: (_RunningWatch), and the longest a member seen executing waits in its queue before the
#: member loop reports it "running": short against a member's run time (seconds), so the
#: job store shows members computing, not only queued and done
RUNNING_POLL_S = 0.25


@dataclass
class EnsembleResult:
    out_dir: Path
    products: dict[str, Path]
    record: dict
    timings: dict[str, float] = field(default_factory=dict)


def resolve_scheduler(scheduler: str | None) -> str | None:
    """The scheduler address to use: the argument, else $ICEDRIFT_DASK_SCHEDULER, else None
    (embedded LocalCluster). SceneError names a malformed address."""
    address = scheduler if scheduler else os.environ.get(SCHEDULER_ENV) or None
    if address is None:
        return None
    if not address.startswith(SCHEDULER_PROTOCOLS) or ":" not in address.split("://", 1)[1]:
        where = "--scheduler" if scheduler else SCHEDULER_ENV
        raise SceneError(where, f"expected a dask scheduler address such as tcp://host:8786, got {address!r}")
    return address


@contextmanager
def ensemble_client(scheduler: str | None, workers: int | None, members: int,
                    cancel: Callable[[], bool] | None = None):
    """A dask Client on the given scheduler, or on an embedded LocalCluster (closed after);
    ``cancel`` is looked at while the scheduler's workers are checked (_unless_cancelled)."""
    from distributed import Client, LocalCluster

    address = resolve_scheduler(scheduler)
    if address is not None:
        try:
            client = Client(address, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise UserError(f"dask scheduler {address}: cannot connect ({exc})") from None
        try:
            _unless_cancelled(cancel, _check_workers, client, address)
            keep_replicas(client)
            yield client
        finally:
            client.close()
        return
    count = workers or max(1, min(members, os.cpu_count() or 1))
    cluster = LocalCluster(n_workers=count, threads_per_worker=1, processes=True, dashboard_address=STATUS_ADDRESS,
                           silence_logs=40, env=dict(WORKER_ENV))
    client = Client(cluster)
    try:
        keep_replicas(client)
        yield client
    finally:
        client.close()
        cluster.close()


def keep_replicas(client) -> bool:
    """Stop the scheduler's active memory manager if it runs (True when it was stopped).

    Its default policy (ReduceReplicas, ``distributed.scheduler.active-memory-manager``)
    drops a scattered key's replicas down to the workers its waiting tasks are on, and
    to one once they all run on the same worker: the broadcast inputs would then live on
    one worker only, and that worker's death would lose them, failing the members still
    to run ("already forgotten") instead of re-running them elsewhere (step 4 of the
    module docstring). The manager is a scheduler-wide setting, so on a scheduler given
    by address it is stopped for every client of that scheduler (docs/ensemble.md)."""
    if client.amm.running():
        client.amm.stop()
        return True
    return False


def _icedrift_version() -> str:
    """The icedrift version installed here (on the client, or where a worker runs it)."""
    from importlib import metadata

    return metadata.version("icedrift")


def _worker_icedrift_version() -> str:
    """Run on every worker by ``Client.run``."""
    return _icedrift_version()


def _check_workers(client, address: str, wait_s: float = 60.0) -> None:
    """An existing cluster must have workers, running the same icedrift version as the
    client (members pickled by one version may not run, or run differently, on another)."""
    try:
        client.wait_for_workers(1, timeout=wait_s)
    except TimeoutError:
        raise UserError(f"dask scheduler {address}: no worker joined within {wait_s:g} s") from None
    mine = _icedrift_version()
    theirs = client.run(_worker_icedrift_version)
    wrong = {worker: version for worker, version in theirs.items() if version != mine}
    if wrong:
        worker, version = next(iter(wrong.items()))
        raise UserError(f"dask scheduler {address}: worker {worker} runs icedrift {version}, this client {mine} "
                        f"({len(wrong)} of {len(theirs)} workers differ); install the same version everywhere")


def _attributes(scene, settings, digest: str) -> dict:
    from forecast.report.runinfo import software_versions
    from forecast.scene import canonical_json

    version = software_versions()["icedrift"]
    lon_min, lat_min, lon_max, lat_max = scene.domain.bbox
    return {"Conventions": "CF-1.8, ACDD-1.3",
            "title": f"icedrift sea-ice drift ensemble forecast {scene.name} (mean, spread, probability)",
            "summary": f"{settings.members}-member ensemble of Lagrangian SPH sea-ice drift forecasts; "
                       "perturbations of wind, currents, initial ice and drag (docs/ensemble.md).",
            "source": f"icedrift {version}", "history": f"created by icedrift {version} from scene {scene.name}",
            "geospatial_lat_min": lat_min, "geospatial_lat_max": lat_max,
            "geospatial_lon_min": lon_min, "geospatial_lon_max": lon_max,
            "time_coverage_start": scene.start.strftime("%Y-%m-%dT%H:%M:%SZ"),
            "time_coverage_end": scene.end.strftime("%Y-%m-%dT%H:%M:%SZ"),
            "scene_name": scene.name, "scene_digest": digest, "scene": canonical_json(scene),
            "ensemble": settings.model_dump_json()}


def _write_json(data, path: Path) -> None:
    partial = path.with_name(path.name + ".part")
    partial.write_text(json.dumps(data, indent=1, allow_nan=False, default=str) + "\n", encoding="utf-8")
    os.replace(partial, path)


def _clean(value):
    """JSON-safe copy (NaN -> None)."""
    if isinstance(value, float):
        return value if value == value and abs(value) != float("inf") else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def _executing_keys(dask_worker) -> list[str]:
    """Run on every worker by ``Client.run``: the keys of the tasks computing there now."""
    return [str(ts.key) for ts in dask_worker.state.executing]


class _RunningWatch(threading.Thread):
    """Asks every worker, once every ``interval_s``, which member tasks it is executing
    (not the scheduler's ``processing``, which also counts tasks merely queued on a
    worker), and queues each member seen for the first time in ``started`` as (member,
    worker address) for the member loop to report.

    A thread of its own, off the loop that polls ``cancel``: ``Client.run`` takes no
    timeout and waits for every worker's answer, so one worker that does not answer (its
    event loop held up behind a long kernel on a loaded machine, the process stopped or
    dying) holds the call up for as long; in the member loop it held up the cancel past
    the service's grace period. Here it holds up only the next "running" reports. The
    thread is never joined: ``stopping`` ends it after the call in progress returns or
    fails (the client closed)."""

    def __init__(self, client, members_by_key: dict, interval_s: float = POLL_S):
        super().__init__(name="ensemble-running-watch", daemon=True)
        self.client, self.members_by_key, self.interval_s = client, members_by_key, interval_s
        self.started: queue.SimpleQueue = queue.SimpleQueue()
        self.stopping = threading.Event()

    def run(self) -> None:
        seen: set[int] = set()
        while not self.stopping.is_set():
            try:
                answers = self.client.run(_executing_keys, on_error="ignore")
            except Exception:  # noqa: BLE001 - the client closed, or a scheduler hiccup: try again
                answers = {}
            for worker, keys in answers.items():
                for key in keys:
                    member = self.members_by_key.get(key)
                    if member is not None and member not in seen:
                        seen.add(member)
                        self.started.put((member, worker))
            self.stopping.wait(self.interval_s)

    def report(self, finished: set, on_member) -> None:
        """on_member(m, "running", {"worker": address}) for each member the workers were
        seen executing since the last call, but not one already reported done or failed."""
        while True:
            try:
                member, worker = self.started.get_nowait()
            except queue.Empty:
                return
            if member not in finished:
                on_member(member, "running", {"worker": worker})


def _gather(client, futures: dict, progress, cancel, on_member, poll_s: float = POLL_S) -> list:
    """Results of the member futures as they complete; the first refused or failed member
    cancels the rest and raises. ``cancel`` is polled at least every ``poll_s`` seconds and
    before each member's callbacks; no call in this loop waits on a worker's answer
    (the "running" reports come from a _RunningWatch thread), so a cancel is honoured
    within ``poll_s`` plus the callbacks' own time and the scheduler's answer to the
    cancel of the members."""
    from distributed import wait

    results = []
    total = len(futures)
    pending = set(futures)
    finished: set[int] = set()

    def honour_cancel() -> None:
        if cancel is not None and cancel():
            client.cancel(list(futures))
            raise Cancelled(f"cancelled with {len(results)} of {total} members done")

    watch = None
    if on_member is not None:
        watch = _RunningWatch(client, {future.key: member for future, member in futures.items()},
                              min(poll_s, RUNNING_POLL_S))
        watch.start()
    wait_s = poll_s if watch is None else min(poll_s, RUNNING_POLL_S)
    try:
        while pending:
            honour_cancel()
            if watch is not None:
                watch.report(finished, on_member)
            try:
                done, pending = wait(pending, timeout=wait_s, return_when="FIRST_COMPLETED")
            except TimeoutError:
                continue
            if watch is not None:     # members seen executing before they completed: "running" first
                watch.report(finished, on_member)
            for future in done:
                honour_cancel()
                member = futures[future]
                finished.add(member)
                try:
                    result = future.result()
                except Exception as exc:
                    client.cancel(list(futures))
                    if on_member is not None:
                        on_member(member, "failed", {"error": f"{type(exc).__name__}: {exc}"})
                    raise RuntimeError(f"ensemble member {member} failed: {type(exc).__name__}: {exc}") from exc
                if isinstance(result, MemberFailure):
                    client.cancel(list(futures))
                    if on_member is not None:
                        on_member(member, "failed", {"error": result.message})
                    raise UserError(f"ensemble member {member}: {result.message}")
                results.append(result)
                if on_member is not None:
                    on_member(member, "done", {"wall_s": result.wall_s, "host": result.host})
                if progress is not None:
                    progress(0.05 + 0.9 * len(results) / total, f"member {member} done ({len(results)}/{total})")
    finally:
        if watch is not None:
            watch.stopping.set()
    return sorted(results, key=lambda r: r.member)


def _stop_if_cancelled(cancel) -> None:
    """Cancelled when ``cancel()`` says so (before any member was submitted)."""
    if cancel is not None and cancel():
        raise Cancelled("cancelled before the members were submitted")


def _unless_cancelled(cancel, call, *args, **kwargs):
    """``call(*args, **kwargs)``, in a thread of its own while ``cancel`` is looked at every
    POLL_S: for the calls before the members that wait for every worker's answer (the
    version check's Client.run, the broadcast scatter), which one worker that does not
    answer holds up for as long. Cancelled when ``cancel()`` says so first; the call goes
    on in its daemon thread until it returns or fails (the client is closed after)."""
    if cancel is None:
        return call(*args, **kwargs)
    outcome: dict = {}
    finished = threading.Event()

    def target() -> None:
        try:
            outcome["value"] = call(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
            outcome["error"] = exc
        finally:
            finished.set()

    threading.Thread(target=target, name="ensemble-start-call", daemon=True).start()
    while not finished.wait(POLL_S):
        _stop_if_cancelled(cancel)
    if "error" in outcome:
        raise outcome["error"]
    return outcome["value"]


def run_ensemble(scene, settings, out_dir, scheduler: str | None = None, workers: int | None = None,
                 progress: Callable[[float, str], None] | None = None,
                 cancel: Callable[[], bool] | None = None,
                 on_member: Callable[[int, str, dict], None] | None = None) -> EnsembleResult:
    """Run the ensemble of ``scene`` under ``settings`` into ``out_dir`` (module docstring).

    progress(fraction, message): overall progress; on_member(member, status, info): each
    member's "submitted", "running" once a worker has started it (info: worker; polled
    every second, so a member quicker than that may skip it), then "done" (info: wall_s,
    host) or "failed" (info: error);
    workers: the embedded LocalCluster's process count, at least 1 (SceneError naming
    ``--workers`` otherwise, before anything is read or made);
    cancel(): True stops the run (Cancelled); looked at before connecting to the cluster,
    at least every second while the run waits on the cluster (the version check of an
    existing cluster's workers, the scatter, the members: _unless_cancelled, _gather) and
    after the scatter."""
    from forecast.pipeline import ingest
    from forecast.report.runinfo import software_versions
    from forecast.scene import canonical_json, scene_digest

    if workers is not None and workers < 1:   # 0 would read as "the default", below 0 dask finds no worker
        raise SceneError("--workers", f"must be at least 1, got {workers}")
    out_dir = Path(out_dir)
    made = make_run_folder(out_dir)
    for name in PRODUCTS:
        (out_dir / name).unlink(missing_ok=True)
    work = out_dir / WORK_DIR
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir()
    timings: dict[str, float] = {}
    started = wallclock.perf_counter()
    try:
        if progress is not None:
            progress(0.0, "ingest")
        digest = scene_digest(scene)
        inputs = preload(ingest(scene))
        timings["ingest_s"] = wallclock.perf_counter() - started
        draws = draw_members(settings)
        for draw in draws:
            perturb_scene(scene, draw)   # refuse out-of-bounds perturbed settings before any member runs
        reference = open_reference(scene, settings)  # and a bad reference file or time
        _stop_if_cancelled(cancel)
        with ensemble_client(scheduler, workers, settings.members, cancel) as client:
            t = wallclock.perf_counter()
            shared = _unless_cancelled(cancel, client.scatter, inputs, broadcast=True, hash=False)
            timings["scatter_s"] = wallclock.perf_counter() - t
            _stop_if_cancelled(cancel)
            token = uuid.uuid4().hex[:8]
            futures = {client.submit(run_member, shared, scene, digest, p, retries=settings.retries, pure=False,
                                     key=f"icedrift-member-{p.member:04d}-{token}"): p.member for p in draws}
            if on_member is not None:
                for p in draws:
                    on_member(p.member, "submitted", {})
            t = wallclock.perf_counter()
            results = _gather(client, futures, progress, cancel, on_member)
            timings["members_s"] = wallclock.perf_counter() - t
            address = client.scheduler_info()["address"]
            worker_count = len(client.scheduler_info()["workers"])
        t = wallclock.perf_counter()
        fields = ensemble_fields(results)
        write_ensemble_fields(work / "ensemble_fields.nc", fields, scene.start.strftime("%Y-%m-%d %H:%M:%S"),
                              _attributes(scene, settings, digest))
        report = {"scene": scene.name, "members": settings.members, "seed": settings.seed,
                  "platforms": platform_products(results, scene, settings.quantiles),
                  "verification": reference_scores(results, fields, scene, settings, reference)}
        _write_json(_clean(report), work / "ensemble_report.json")
        timings["products_s"] = wallclock.perf_counter() - t
        timings["total_s"] = wallclock.perf_counter() - started
        record = {
            "scene": json.loads(canonical_json(scene)), "scene_digest": digest,
            "inputs": dict(inputs.provenance),
            "ensemble": json.loads(settings.model_dump_json()),
            "members": [{**p.as_dict(), "particles": r.particles, "wall_s": round(r.wall_s, 3), "host": r.host,
                         "pid": r.pid, "warnings": r.warnings} for p, r in zip(draws, results)],
            "cluster": {"scheduler": address, "embedded": resolve_scheduler(scheduler) is None,
                        "workers_at_end": worker_count,
                        "worker_processes_used": len({(r.host, r.pid) for r in results})},
            "shared_forcing_bytes": shared_bytes(inputs), "timings": {k: round(v, 3) for k, v in timings.items()},
            "software": software_versions(),
        }
        _write_json(_clean(record), work / "ensemble.json")
        products = {}
        for name in PRODUCTS:
            (work / name).replace(out_dir / name)
            products[name] = out_dir / name
        if progress is not None:
            progress(1.0, "done")
        return EnsembleResult(out_dir, products, record, timings)
    finally:
        shutil.rmtree(work, ignore_errors=True)
        remove_made_folders(made)           # only where nothing was written: a failed run
