"""Prometheus metrics: queue depth and job counts (read from the store at scrape
time, so they are right across restarts and replicas), run durations, failures and
HTTP request latency. Each app has its own registry so that tests can build many.
"""
from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily
from prometheus_client.registry import Collector

from service import jobs
from service.db import STATUSES


class JobsCollector(Collector):
    def __init__(self, sf):
        self.sf = sf

    def collect(self):
        counts = jobs.count_by_status(self.sf)
        depth = GaugeMetricFamily("icedrift_queue_depth", "Forecasts waiting for a worker.")
        depth.add_metric([], counts.get("queued", 0))
        yield depth
        by_status = GaugeMetricFamily("icedrift_jobs", "Forecasts in the store, by status.", labels=["status"])
        for status in STATUSES:
            by_status.add_metric([status], counts.get(status, 0))
        yield by_status


class Metrics:
    def __init__(self):
        self.registry = CollectorRegistry()
        self._jobs: JobsCollector | None = None
        self.run_duration = Histogram(
            "icedrift_run_duration_seconds", "Wall time of finished runs, by outcome.", ["status"],
            buckets=(1, 5, 15, 30, 60, 120, 300, 600, 1800, 3600, 7200, 21600), registry=self.registry)
        self.run_failures = Counter(
            "icedrift_run_failures", "Runs that failed, by reason (error, crash, timeout, cluster); error includes "
            "schedule firings whose scene could not run.", ["reason"],
            registry=self.registry)
        self.runs_started = Counter("icedrift_runs_started", "Worker processes started.", registry=self.registry)
        self.schedule_fires = Counter("icedrift_schedule_fires", "Cron schedule firings.", ["schedule"],
                                      registry=self.registry)
        self.request_latency = Histogram(
            "icedrift_http_request_duration_seconds", "HTTP request latency.", ["method", "route", "code"],
            buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.2, 0.5, 1, 2.5, 5), registry=self.registry)

    def bind(self, sf) -> None:
        """Report the job counts of this store (called once the database is open)."""
        if self._jobs is not None:
            self.registry.unregister(self._jobs)
        self._jobs = JobsCollector(sf)
        self.registry.register(self._jobs)
