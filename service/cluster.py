"""The service's dask cluster for ensemble forecasts: one long-lived LocalCluster.

Why one cluster for the service, not one per forecast: a fresh worker process spends
about 10 s (on the 2-core development machine, loaded) importing and loading numba's
cached kernels before its first member (docs/bench/ensemble.md), which one cluster per
job would pay again for every forecast. So the worker pool (service.queue) starts one
cluster the first time an ensemble forecast is claimed and keeps it until the service
stops; every ensemble job's worker process connects to it as a client
(forecast.ensemble.run_ensemble with its address). Deterministic forecasts never start it.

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
import subprocess
import sys
import threading
import time

log = logging.getLogger("icedrift.cluster")

#: the first line the cluster process writes: this prefix and the scheduler address
READY = "scheduler "


class ClusterError(RuntimeError):
    """The ensemble cluster could not be started."""


class EnsembleCluster:
    """The address of the dask scheduler that runs ensemble members (module docstring)."""

    def __init__(self, settings, start_timeout_s: float = 120.0):
        self.settings = settings
        self.start_timeout_s = start_timeout_s
        self.process: subprocess.Popen | None = None
        self._address: str | None = None
        self._lock = threading.Lock()

    def address(self) -> str:
        """The scheduler address: ICEDRIFT_DASK_SCHEDULER, else the service's own cluster
        (started now if it is not running). ClusterError says why it could not start."""
        if self.settings.dask_scheduler:
            return self.settings.dask_scheduler
        with self._lock:
            if self.process is not None and self.process.poll() is None and self._address:
                return self._address
            if self.process is not None:
                log.warning("ensemble cluster process ended (exit code %s): starting a new one",
                            self.process.returncode)
            self._address = self._start()
            return self._address

    def _start(self) -> str:
        from service import logs

        workers = self.settings.ensemble_workers or os.cpu_count() or 1
        config = {"workers": workers, "parent_pid": os.getpid(), "nice": self.settings.worker_nice,
                  "log_level": self.settings.log_level, "secrets": logs.secrets()}
        env = {k: v for k, v in os.environ.items() if k not in ("ICEDRIFT_API_TOKEN", "ICEDRIFT_DATABASE_URL")}
        started = time.monotonic()
        self.process = subprocess.Popen([sys.executable, "-m", "service.cluster"], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, env=env, cwd=self.settings.state_dir, text=True)
        self.process.stdin.write(json.dumps(config))
        self.process.stdin.close()
        line = self._first_line(started)
        self.process.stdout.close()
        address = line[len(READY):].strip()
        log.info("ensemble cluster started: %s, %d worker(s), %.1f s", address, workers, time.monotonic() - started,
                 extra={"event": "cluster-start"})
        return address

    def _first_line(self, started: float) -> str:
        with selectors.DefaultSelector() as sel:
            sel.register(self.process.stdout, selectors.EVENT_READ)
            while time.monotonic() - started < self.start_timeout_s:
                if sel.select(timeout=0.5):
                    line = self.process.stdout.readline()
                    if line.startswith(READY):
                        return line
                    if not line:  # end of output: the process ended
                        break
                elif self.process.poll() is not None:
                    break
        code = self.process.poll()
        self.close()
        if code is None:
            raise ClusterError(f"the ensemble cluster did not start within {self.start_timeout_s:g} s")
        raise ClusterError(f"the ensemble cluster process exited with code {code} while starting "
                           "(the service log has its output)")

    def close(self) -> None:
        """Stop the cluster process and its workers (nothing to do for an external scheduler)."""
        process, self.process, self._address = self.process, None, None
        if process is None or process.poll() is not None:
            return
        process.terminate()
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _serve(config: dict) -> int:
    """In the cluster process: start the LocalCluster, announce it, wait for SIGTERM or
    the service's death, close it."""
    from distributed import LocalCluster

    from forecast.ensemble.runner import WORKER_ENV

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
                           dashboard_address=None, silence_logs=logging.ERROR, env=dict(WORKER_ENV),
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
