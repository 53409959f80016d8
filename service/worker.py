"""A worker process: runs one claimed forecast and records what happened.

Started by :mod:`service.queue` as ``python -m service.worker`` with its configuration
as JSON on stdin (so the database URL never appears in the process list). A heartbeat
thread records progress every ``heartbeat_s`` and turns cancellation (the job left the
``running`` state) or the death of the service into the pipeline's ``cancel`` signal.

A scene with an ``[ensemble]`` table runs as an ensemble (forecast.ensemble.run_ensemble)
on the dask scheduler the pool gives in the configuration (``dask_scheduler``); each
member's state goes to the job store as it changes (service.members), and cancellation
cancels the members on the cluster. An ensemble that fails while its scheduler no
longer answers (the cluster process died) marks its unfinished members failed and exits
with service.cluster.EXIT_CLUSTER_LOST.

Exit status 0 means the outcome is in the database; anything else is a crash, which
the pool handles with its retry policy.
"""
from __future__ import annotations

import ctypes
import json
import logging
import os
import signal
import sys
import threading
from pathlib import Path

from forecast.errors import Cancelled, UserError
from service import jobs, logs, members
from service.cluster import EXIT_CLUSTER_LOST, reachable
from service.db import init_db, make_engine

log = logging.getLogger("icedrift.worker")
EXIT_PARENT_GONE = 3


def _die_with_parent(parent_pid: int, signum: int = signal.SIGKILL) -> None:
    """Linux: ask the kernel to send ``signum`` to this process if the service dies
    (PR_SET_PDEATHSIG); exit now if it already has."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signum, 0, 0, 0)
    if os.getppid() != parent_pid:
        sys.exit(EXIT_PARENT_GONE)


def child_setup(config: dict, signum: int = signal.SIGKILL) -> None:
    """What a process the service starts (this worker, service.cluster) does first with
    its stdin configuration: die with the service, lower its priority, set up logging."""
    _die_with_parent(int(config["parent_pid"]), signum)
    if config.get("nice"):
        os.nice(int(config["nice"]))  # the API process keeps priority over the computation
    logs.configure(config.get("log_level", "INFO"))
    for secret in config.get("secrets", []):
        logs.redact(secret)


class Heartbeat(threading.Thread):
    """Writes the latest progress to the job and watches for reasons to stop."""

    def __init__(self, sf, job_id: str, attempt: int, interval_s: float, parent_pid: int):
        super().__init__(daemon=True, name="heartbeat")
        self.sf, self.job_id, self.attempt = sf, job_id, attempt
        self.interval_s, self.parent_pid = interval_s, parent_pid
        self.stop = threading.Event()
        self.parent_gone = False
        self.done = threading.Event()
        self.fraction: float | None = None
        self.note: str | None = None

    def progress(self, fraction: float, message: str = "") -> None:
        self.fraction, self.note = fraction, message

    def run(self) -> None:
        while not self.done.wait(self.interval_s):
            if os.getppid() != self.parent_pid:
                self.parent_gone = True
                self.stop.set()
                return
            try:
                ours = jobs.heartbeat(self.sf, self.job_id, self.attempt, self.fraction, self.note)
            except Exception:  # noqa: BLE001 - a transient database error must not kill the run
                log.warning("heartbeat failed", exc_info=True, extra={"forecast_id": self.job_id})
                continue
            if not ours:
                self.stop.set()
                return


def _prepare_map_page(run_dir: Path, scene, extra: dict) -> None:
    """Build the map page's data while the run still shows "running", so that the first
    view of a finished forecast is served from the cache (docs/bench/map-page.md). A
    failure here is logged and leaves the forecast itself untouched."""
    from service.web.mapdata import map_document

    try:
        map_document(run_dir, list(scene.domain.bbox))
    except FileNotFoundError as missing:
        log.info("no map page data: the scene does not make %s", missing, extra=extra)
    except Exception:  # noqa: BLE001 - the page rebuilds on request; the forecast stands
        log.warning("map page data not prepared", exc_info=True, extra=extra)


class ClusterLost(Exception):
    """The ensemble's dask scheduler stopped answering during the run."""


class MemberLog:
    """on_member callback of forecast.ensemble.run_ensemble: each member's state into the
    job store (service.members), fenced by the attempt."""

    def __init__(self, sf, job_id: str, attempt: int):
        self.sf, self.job_id, self.attempt = sf, job_id, attempt

    def __call__(self, member: int, status: str, info: dict) -> None:
        try:
            members.record(self.sf, self.job_id, self.attempt, member, status, info)
        except Exception:  # noqa: BLE001 - a transient database error must not kill the run
            log.warning("member state not recorded", exc_info=True,
                        extra={"forecast_id": self.job_id, "member": member})


def _run(job, config: dict, sf, attempt: int, beat: Heartbeat, extra: dict) -> str:
    """Run the job's scene: a deterministic forecast (and its map page data), or an
    ensemble on the dask scheduler the pool handed over. Returns the success message."""
    from forecast.pipeline import run_forecast
    from service.scenes import build_ensemble

    scene, ensemble = build_ensemble(job.scene, Path(config["data_dir"]))
    if ensemble is None:
        result = run_forecast(scene, Path(config["run_dir"]), progress=beat.progress, cancel=beat.stop.is_set)
        _prepare_map_page(Path(config["run_dir"]), scene, extra)
        resumed = f", resumed at step {result.resumed_from_iteration}" if result.resumed_from_iteration else ""
        return f"done, {len(result.warnings)} warning(s){resumed}"
    from forecast.ensemble.runner import run_ensemble

    members.reset(sf, job.id, attempt, ensemble.members)
    scheduler = config.get("dask_scheduler")
    try:
        result = run_ensemble(scene, ensemble, Path(config["run_dir"]), scheduler=scheduler,
                              progress=beat.progress, cancel=beat.stop.is_set,
                              on_member=MemberLog(sf, job.id, attempt))
    except Cancelled:
        raise
    except Exception as exc:
        # dask reports a lost scheduler in several ways (futures cancelled for
        # "scheduler-connection-lost", closed comms, a refused connect): ask the address
        if scheduler and not reachable(scheduler):
            raise ClusterLost(f"the dask scheduler {scheduler} stopped answering ({type(exc).__name__})") from exc
        raise
    warned = sum(1 for m in result.record["members"] if m["warnings"])
    return (f"done, {ensemble.members} members on {result.record['cluster']['worker_processes_used']} "
            f"worker process(es), {warned} member(s) with warnings")


def run_job(config: dict) -> int:
    from service.scenes import public_message

    job_id, attempt = config["job_id"], int(config["attempt"])
    extra = {"forecast_id": job_id, "attempt": attempt}
    engine = make_engine(config["database_url"])
    sf = init_db(engine)
    job = jobs.get(sf, job_id)
    beat = Heartbeat(sf, job_id, attempt, float(config["heartbeat_s"]), int(config["parent_pid"]))
    beat.start()
    log.info("run started", extra=extra)
    try:
        done_message = _run(job, config, sf, attempt, beat, extra)
    except ClusterLost as exc:
        beat.done.set()
        members.fail_unfinished(sf, job_id, attempt, str(exc))
        log.warning("ensemble cluster lost: %s", exc, extra=extra)
        return EXIT_CLUSTER_LOST
    except Cancelled:
        beat.done.set()
        if beat.parent_gone:
            log.warning("service gone: run abandoned", extra=extra)
            return EXIT_PARENT_GONE
        log.info("run cancelled", extra=extra)
        return 0
    except UserError as exc:
        beat.done.set()
        jobs.finish(sf, job_id, attempt, "failed", error=public_message(str(exc), Path(config["data_dir"])))
        log.info("run failed: %s", exc, extra={**extra, "status": "failed"})
        return 0
    except Exception as exc:  # noqa: BLE001 - any failure is recorded, not lost
        beat.done.set()
        jobs.finish(sf, job_id, attempt, "failed", error=f"internal error: {type(exc).__name__}: {exc}")
        log.exception("run failed with an internal error", extra={**extra, "status": "failed"})
        return 0
    beat.done.set()
    if not jobs.finish(sf, job_id, attempt, "succeeded", message=done_message):
        # cancelled (or taken over) after the run's last check: the store keeps that status
        # and the pool removes the folder, so the result is not a success anyone sees
        try:
            status = jobs.get(sf, job_id).status
        except jobs.JobNotFound:
            status = "removed"
        log.info("run finished after the job became %s: result discarded", status, extra={**extra, "status": status})
        return 0
    log.info("run succeeded", extra={**extra, "status": "succeeded"})
    return 0


def main() -> int:
    config = json.loads(sys.stdin.read())
    child_setup(config)
    return run_job(config)


if __name__ == "__main__":
    sys.exit(main())
