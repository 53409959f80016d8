"""The service's dask cluster for ensemble forecasts: one long-lived LocalCluster.

Why one cluster for the service, not one per forecast: a fresh worker process spends
about 10 s (on the 2-core development machine, loaded) importing and loading numba's
cached kernels before its first member (docs/bench/ensemble.md), which one cluster per
job would pay again for every forecast. So the worker pool (service.queue) starts one
cluster when the first ensemble forecast is due and keeps it until the service stops;
every ensemble job's worker process connects to it as a client
(forecast.ensemble.run_ensemble with its address). Deterministic forecasts never start it.

The start does not block the pool: ``EnsembleCluster.poll`` starts the process from a
thread of its own and answers None until the scheduler address is read, and the pool
leaves ensembles queued meanwhile. Each poll also checks that the running cluster is
still there (its process alive, its scheduler port open); one found gone is counted in
``lost``, stopped, and a new one started. A worker process whose scheduler stopped
answering mid-run exits with ``EXIT_CLUSTER_LOST`` (service.worker).

The cluster runs in its own process, ``python -m service.cluster`` (configuration as
JSON on stdin, the scheduler address as the first line of stdout), so that the dask
scheduler's event loop does not share the API process's interpreter, and a crash of
the cluster cannot take the API down: the next ensemble job starts a new one. It has
``ICEDRIFT_ENSEMBLE_WORKERS`` process workers (default the CPU count), one thread each,
with the single-threaded numba/BLAS environment of forecast.ensemble.runner.WORKER_ENV,
and the worker processes' nice level. The process stops when the service stops or dies
(PR_SET_PDEATHSIG), closing its workers.

With ``ICEDRIFT_DASK_SCHEDULER`` set, no cluster is started: ensemble jobs run on that
existing scheduler.
"""
from __future__ import annotations

import json
import logging
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time

log = logging.getLogger("icedrift.cluster")

#: the first line the cluster process writes: this prefix and the scheduler address
READY = "scheduler "


class ClusterError(RuntimeError):
    """The ensemble cluster could not be started."""


#: exit status of a worker process whose ensemble lost its dask scheduler mid-run
#: (service.worker); the pool retries the job like a crash (service.queue)
EXIT_CLUSTER_LOST = 4


def reachable(address: str, timeout_s: float = 2.0) -> bool:
    """Whether a TCP connection to the scheduler at ``tcp://host:port`` (or ``tls://``) opens."""
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except (OSError, ValueError):
        return False


class EnsembleCluster:
    """The address of the dask scheduler that runs ensemble members (module docstring).

    ``poll()`` never blocks the caller: the first call (and the first after the cluster
    process ended) starts the cluster from a thread of its own and answers None until it
    is up. ``starts`` counts the starts by reason ("first", "restart"), ``lost`` the
    times the running cluster was found gone."""

    def __init__(self, settings, start_timeout_s: float = 120.0):
        self.settings = settings
        self.start_timeout_s = start_timeout_s
        self.process: subprocess.Popen | None = None
        self.starts = {"first": 0, "restart": 0}
        self.lost = 0
        self._address: str | None = None
        self._starting: subprocess.Popen | None = None
        self._starter: threading.Thread | None = None
        self._error: str | None = None
        self._closed = False
        self._lock = threading.Lock()

    def poll(self) -> str | None:
        """The scheduler address: ICEDRIFT_DASK_SCHEDULER, else the service's own cluster
        when it is up and answers; None while it starts (started now if it is not
        running). ClusterError says why the last start failed (the next call starts again)."""
        if self.settings.dask_scheduler:
            return self.settings.dask_scheduler
        with self._lock:
            if self.process is None and self._starter is not None:
                if self._starter.is_alive():
                    return None
                self._starter = None
                if self._error is not None:
                    error, self._error = self._error, None
                    raise ClusterError(error)
            old = self._found_gone()
            if self.process is not None:
                return self._address
            if self._closed:
                raise ClusterError("the service is stopping")
            self.starts["restart" if sum(self.starts.values()) else "first"] += 1
            self._starter = threading.Thread(target=self._keep, args=(old,), name="ensemble-cluster", daemon=True)
            self._starter.start()
            return None

    def check(self) -> None:
        """Look at the running cluster now (a worker reported its scheduler gone): when it
        has ended or does not answer, count it lost and stop it; the next poll starts a new one."""
        with self._lock:
            old = self._found_gone()
        if old is not None:
            self._stop(old)

    def _found_gone(self) -> subprocess.Popen | None:
        """Under the lock: the cluster process if it has ended or its scheduler does not
        answer (counted, logged and forgotten, for the caller to stop), else None."""
        if self.process is None:
            return None
        code = self.process.poll()
        if code is None and self._address and reachable(self._address):
            return None
        self.lost += 1
        if code is None:
            log.warning("ensemble cluster %s does not answer: stopping it", self._address,
                        extra={"event": "cluster-lost"})
        else:
            log.warning("ensemble cluster process ended (exit code %s)", code, extra={"event": "cluster-lost"})
        old, self.process, self._address = self.process, None, None
        return old

    def _keep(self, old: subprocess.Popen | None) -> None:
        """The cluster's own thread: stop ``old`` (a cluster found gone), start the cluster
        process, read its address and wait for the process to end. The thread lasts as long
        as the process because the parent-death signal of a child started from a thread
        is sent when that thread ends (prctl(2)), not only when the service does."""
        from service import logs

        if old is not None:
            self._stop(old)

        workers = self.settings.ensemble_workers or os.cpu_count() or 1
        config = {"workers": workers, "parent_pid": os.getpid(), "nice": self.settings.worker_nice,
                  "log_level": self.settings.log_level, "secrets": logs.secrets()}
        env = {k: v for k, v in os.environ.items() if k not in ("ICEDRIFT_API_TOKEN", "ICEDRIFT_DATABASE_URL")}
        started = time.monotonic()
        try:
            process = subprocess.Popen([sys.executable, "-m", "service.cluster"], stdin=subprocess.PIPE,
                                       stdout=subprocess.PIPE, env=env, cwd=self.settings.state_dir, text=True)
        except OSError as exc:
            with self._lock:
                self._error = f"the ensemble cluster process could not be started: {exc}"
            return
        with self._lock:
            self._starting = process
            closed = self._closed
        error = None
        if closed:
            error = "the service is stopping"
        else:
            try:
                process.stdin.write(json.dumps(config))
                process.stdin.close()
            except OSError as exc:   # the process ended before reading its configuration
                error = f"the ensemble cluster process ended while starting: {exc}"
            else:
                try:
                    line = self._first_line(process, started)
                except ClusterError as exc:
                    error = str(exc)
        for pipe in (process.stdin, process.stdout):
            try:
                pipe.close()
            except OSError:
                pass
        with self._lock:
            self._starting = None
            if error is None and self._closed:
                error = "the service is stopping"
            if error is not None:
                self._error = error
            else:
                address = line[len(READY):].strip()
                self.process, self._address = process, address
        if error is not None:
            self._stop(process)
            return
        log.info("ensemble cluster started: %s, %d worker(s), %.1f s", address, workers,
                 time.monotonic() - started, extra={"event": "cluster-start"})
        process.wait()

    def _first_line(self, process: subprocess.Popen, started: float) -> str:
        with selectors.DefaultSelector() as sel:
            sel.register(process.stdout, selectors.EVENT_READ)
            while time.monotonic() - started < self.start_timeout_s:
                if sel.select(timeout=0.5):
                    line = process.stdout.readline()
                    if line.startswith(READY):
                        return line
                    if not line:  # end of output: the process ended
                        break
                elif process.poll() is not None:
                    break
        code = process.poll()
        if code is None:
            raise ClusterError(f"the ensemble cluster did not start within {self.start_timeout_s:g} s")
        raise ClusterError(f"the ensemble cluster process exited with code {code} while starting "
                           "(the service log has its output)")

    @staticmethod
    def _stop(process: subprocess.Popen) -> None:
        if process.poll() is not None:
            return
        process.terminate()
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()

    def close(self) -> None:
        """Stop the cluster process and its workers, and one still starting (nothing to do
        for an external scheduler); later polls raise ClusterError."""
        with self._lock:
            self._closed = True
            process, self.process, self._address = self.process, None, None
            starting, starter = self._starting, self._starter
        if starting is not None and starting.poll() is None:
            starting.terminate()   # its thread sees the end of output and stops it
        if process is not None:
            self._stop(process)
        if starter is not None:
            starter.join(timeout=40)


def _serve(config: dict) -> int:
    """In the cluster process: start the LocalCluster, announce it, wait for SIGTERM or
    the service's death, close it."""
    from distributed import LocalCluster

    from forecast.ensemble.runner import STATUS_ADDRESS, WORKER_ENV

    # A plain flag: a handler that takes a lock (threading.Event.set) would deadlock with
    # the main thread waiting on that same lock when the signal arrives.
    stopping: list[int] = []
    signal.signal(signal.SIGTERM, lambda signum, _frame: stopping.append(signum))
    # The service reads one line from the pipe on fd 1 and then stops reading: everything
    # else this process and its workers write to stdout goes to stderr (the service log).
    announce = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    for name in list(logging.root.manager.loggerDict):
        if name.startswith("distributed"):   # its INFO lines (connections, workers) are not service events
            logging.getLogger(name).setLevel(logging.WARNING)
    cluster = LocalCluster(n_workers=int(config["workers"]), threads_per_worker=1, processes=True,
                           dashboard_address=STATUS_ADDRESS, silence_logs=logging.ERROR, env=dict(WORKER_ENV),
                           scheduler_port=0, host="127.0.0.1")
    try:
        announce.write(f"{READY}{cluster.scheduler_address}\n")
        announce.close()
        while not stopping and os.getppid() == int(config["parent_pid"]):
            time.sleep(1.0)
    finally:
        cluster.close(timeout=20)
    return 0


def main() -> int:
    from service.worker import child_setup

    config = json.loads(sys.stdin.read())
    # SIGTERM, not SIGKILL, when the service dies: the handler closes the worker processes too
    child_setup(config, signal.SIGTERM)
    return _serve(config)


if __name__ == "__main__":
    sys.exit(main())
