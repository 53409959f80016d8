"""The worker pool: takes queued forecasts from the store and runs each in its own
process (``python -m service.worker``), never in the API's event loop.

At most ``ICEDRIFT_MAX_WORKERS`` run at once. The pool notices cancellation (the job
left ``running``), kills a worker that does not stop within the grace period or runs
past the timeout, and applies the retry policy when a worker dies. On start it
recovers the jobs a crash left ``running``; while it runs it also takes over jobs
whose heartbeat has expired (a replica that died).

An ensemble forecast's worker process is a dask client: its members run on the
service's long-lived ensemble cluster (service.cluster), or on ICEDRIFT_DASK_SCHEDULER.
The cluster is started in the background when an ensemble is first due (and again after
it died); until it answers, queued ensembles stay queued and the pool claims the
deterministic forecasts behind them, so a cluster start holds up no slot and no other
job. A worker whose cluster died under it exits with EXIT_CLUSTER_LOST and the job is
retried like a crash.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil
from prometheus_client import Counter

from service import jobs, logs
from service.cluster import EXIT_CLUSTER_LOST, ClusterError, EnsembleCluster
from service.db import Job
from service.scenes import is_ensemble

log = logging.getLogger("icedrift.queue")


@dataclass
class Running:
    job_id: str
    attempt: int
    process: subprocess.Popen
    started: float = field(default_factory=time.monotonic)
    stop_asked: float | None = None
    reason: str | None = None  # why the pool stopped it: "timeout", "cancelled", "superseded"


def pid_alive(pid: int) -> bool:
    try:
        proc = psutil.Process(pid)
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


class WorkerPool:
    def __init__(self, settings, sf, metrics):
        self.settings, self.sf, self.metrics = settings, sf, metrics
        self.host = socket.gethostname()
        self.running: dict[str, Running] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_lease_check = 0.0
        self.cluster = EnsembleCluster(settings)
        self._scheduler: str | None = None       # the cluster's answer for the scene claim_next last looked at
        self._cluster_error: str | None = None   # or why the cluster's latest start failed
        self._cluster_starts = Counter(
            "icedrift_ensemble_cluster_starts", "Starts of the service's ensemble cluster, by reason (first, restart).",
            ["reason"], registry=metrics.registry)
        self._cluster_lost = Counter(
            "icedrift_ensemble_cluster_lost", "Times the service's ensemble cluster was found gone.",
            registry=metrics.registry)
        self._counted_starts = {"first": 0, "restart": 0}
        self._counted_lost = 0

    # ------------------------------------------------------------ lifecycle
    def start(self) -> None:
        self.recover(startup=True)
        self._thread = threading.Thread(target=self._loop, name="worker-pool", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop; running workers are stopped and their jobs go back in the queue."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        for run in list(self.running.values()):
            run.process.terminate()
        for run in list(self.running.values()):
            try:
                run.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                run.process.kill()
                run.process.wait()
            if jobs.requeue_on_shutdown(self.sf, run.job_id, run.attempt):
                log.info("run re-queued at shutdown", extra={"forecast_id": run.job_id})
        self.running.clear()
        self.cluster.close()

    def wake(self) -> None:
        """Look at the queue now instead of at the next poll."""
        self._wake.set()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:  # noqa: BLE001 - a database hiccup must not stop the pool
                log.exception("worker pool tick failed")
            self._wake.wait(self.settings.worker_poll_s)
            self._wake.clear()

    # ------------------------------------------------------------ one pass
    def tick(self) -> None:
        self._reap()
        self._watch()
        now = time.monotonic()
        if now - self._last_lease_check > self.settings.lease_s / 4:
            self._last_lease_check = now
            self.recover(startup=False)
        while len(self.running) < self.settings.max_workers and not self._stop.is_set():
            claim = jobs.claim_next(self.sf, self.host, accept=self._can_start)
            self._count_cluster_events()
            if claim is None:
                break
            self._spawn(claim)

    def recover(self, startup: bool) -> None:
        """Jobs left ``running`` by a dead worker: re-queue them while tries remain, else fail."""
        stale = jobs.stale_running(self.sf, self.host, self.settings.lease_s, pid_alive,
                                   exclude=frozenset(self.running))
        for claim in stale:
            reason = "the service stopped during the run" if startup else "the worker's heartbeat expired"
            status = jobs.crashed(self.sf, claim.job_id, claim.attempt, reason, self.settings.max_attempts)
            if status == "failed":
                self.metrics.run_failures.labels("crash").inc()
            log.warning("recovered interrupted run: %s", status or "taken over elsewhere",
                        extra={"forecast_id": claim.job_id, "status": status})

    def run_dir(self, job_id: str) -> Path:
        return self.settings.runs_dir / job_id

    def _can_start(self, scene: dict) -> bool:
        """claim_next's filter: a deterministic forecast always; an ensemble once the
        cluster answers. The poll starts the cluster in the background when it is not
        running and never waits for it; an ensemble is also taken when the start failed,
        to be failed with the reason."""
        self._scheduler, self._cluster_error = None, None   # this scene's answer only
        if not is_ensemble(scene):
            return True
        if self._stop.is_set():
            return False
        try:
            self._scheduler = self.cluster.poll()
        except ClusterError as exc:
            self._cluster_error = str(exc)
            return True
        return self._scheduler is not None

    def _count_cluster_events(self) -> None:
        for reason, count in self.cluster.starts.items():
            if count > self._counted_starts[reason]:
                self._cluster_starts.labels(reason).inc(count - self._counted_starts[reason])
                self._counted_starts[reason] = count
        if self.cluster.lost > self._counted_lost:
            self._cluster_lost.inc(self.cluster.lost - self._counted_lost)
            self._counted_lost = self.cluster.lost

    def _spawn(self, claim: jobs.Claim) -> None:
        run_dir = self.run_dir(claim.job_id)
        # A retry runs in the same folder: the pipeline clears earlier products and
        # resumes from the crashed attempt's latest checkpoint when there is one.
        run_dir.mkdir(parents=True, exist_ok=True)
        scheduler = None
        if is_ensemble(claim.scene):
            error, self._cluster_error = self._cluster_error, None
            if error is not None or self._scheduler is None:
                error = error or "internal error: an ensemble was claimed without a cluster"
                jobs.finish(self.sf, claim.job_id, claim.attempt, "failed", error=error)
                self.metrics.run_failures.labels("cluster").inc()
                log.error("ensemble cluster not started: %s", error, extra={"forecast_id": claim.job_id})
                return
            scheduler = self._scheduler
        config = {
            "job_id": claim.job_id, "attempt": claim.attempt, "run_dir": str(run_dir),
            "data_dir": str(self.settings.data_dir), "database_url": self.settings.database_url,
            "heartbeat_s": self.settings.heartbeat_s, "log_level": self.settings.log_level,
            "parent_pid": os.getpid(), "secrets": logs.secrets(), "nice": self.settings.worker_nice,
            "dask_scheduler": scheduler,
        }
        env = {k: v for k, v in os.environ.items() if k not in ("ICEDRIFT_API_TOKEN", "ICEDRIFT_DATABASE_URL")}
        process = subprocess.Popen([sys.executable, "-m", "service.worker"], stdin=subprocess.PIPE,
                                   env=env, cwd=run_dir)
        process.stdin.write(json.dumps(config).encode())
        process.stdin.close()
        jobs.set_pid(self.sf, claim.job_id, claim.attempt, process.pid)
        self.running[claim.job_id] = Running(claim.job_id, claim.attempt, process)
        self.metrics.runs_started.inc()
        log.info("worker started", extra={"forecast_id": claim.job_id, "attempt": claim.attempt,
                                           "pid": process.pid})

    def _watch(self) -> None:
        """Stop workers whose job was cancelled or taken over, or that ran too long."""
        if not self.running:
            return
        with self.sf() as s:
            rows = {job.id: job for job in s.query(Job).filter(Job.id.in_(list(self.running)))}
        now = time.monotonic()
        for run in self.running.values():
            job = rows.get(run.job_id)
            if run.stop_asked is None:
                if job is None or job.status != "running" or job.attempts != run.attempt:
                    run.reason = "cancelled" if job is not None and job.status == "cancelled" else "superseded"
                    run.stop_asked = now  # the worker's heartbeat sees it too and stops itself
                elif now - run.started > self.settings.run_timeout_s:
                    run.reason = "timeout"
                    run.stop_asked = now
                    run.process.terminate()
            elif now - run.stop_asked > self.settings.cancel_grace_s and run.process.poll() is None:
                log.warning("worker did not stop in time: killed", extra={"forecast_id": run.job_id})
                run.process.kill()

    def _reap(self) -> None:
        for job_id, run in list(self.running.items()):
            code = run.process.poll()
            if code is None:
                continue
            del self.running[job_id]
            extra = {"forecast_id": job_id, "attempt": run.attempt}
            if run.reason == "timeout":
                jobs.finish(self.sf, job_id, run.attempt, "failed",
                            error=f"the run exceeded ICEDRIFT_RUN_TIMEOUT_S = {self.settings.run_timeout_s:g} s")
                self.metrics.run_failures.labels("timeout").inc()
            elif code != 0 and run.reason is None:
                lost = code == EXIT_CLUSTER_LOST
                reason = ("the ensemble cluster stopped during the run" if lost
                          else f"the worker process died (exit code {code})")
                status = jobs.crashed(self.sf, job_id, run.attempt, reason, self.settings.max_attempts)
                if status == "failed":
                    self.metrics.run_failures.labels("cluster" if lost else "crash").inc()
                if lost:
                    self.cluster.check()
                    self._count_cluster_events()
                log.warning("worker crashed: %s", status, extra={**extra, "status": status})
                if status == "queued":
                    continue
            try:
                job = jobs.get(self.sf, job_id)
            except jobs.JobNotFound:
                continue
            if job.status == "cancelled":
                shutil.rmtree(self.run_dir(job_id), ignore_errors=True)
            if job.status in ("succeeded", "failed", "cancelled") and job.started and job.finished:
                self.metrics.run_duration.labels(job.status).observe((job.finished - job.started).total_seconds())
                if job.status == "failed" and run.reason != "timeout" and code == 0:
                    self.metrics.run_failures.labels("error").inc()
            log.info("worker finished", extra={**extra, "status": job.status})
