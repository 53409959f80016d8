"""Cron schedules (UTC) and housekeeping.

Every ``ICEDRIFT_SCHEDULER_TICK_S`` the scheduler looks at each schedule. When a
scheduled time has passed since ``last_fire`` it fires once, for the most recent
such time (missed firings during downtime are not replayed one by one). The new
``last_fire`` and the submitted job commit in one transaction, guarded by the old
value, so a restart, or a second replica, never fires the same time twice.

Housekeeping applies the retention policy: finished runs older than
``ICEDRIFT_RETENTION_DAYS`` lose their folder and their row.
"""
from __future__ import annotations

import datetime as dt
import logging
import shutil
import threading
import time
import uuid
from pathlib import Path

from croniter import croniter
from sqlalchemy import select, update

from forecast.errors import UserError
from forecast.scene import schedule_rule
from service import jobs
from service.db import Job, Schedule, utcnow
from service.scenes import PathEscape, accept, public_message

log = logging.getLogger("icedrift.scheduler")


def due_time(cron: str, last: dt.datetime, now: dt.datetime) -> dt.datetime | None:
    """The latest scheduled time in (last, now], or None when none has come yet.

    croniter reads the cron fields in the time zone of its base time, so both times are
    taken to UTC first: schedules fire in UTC whatever the zone of the caller.
    """
    last, now = last.astimezone(dt.timezone.utc), now.astimezone(dt.timezone.utc)
    if croniter(cron, last).get_next(dt.datetime) > now:
        return None
    return croniter(cron, now + dt.timedelta(microseconds=1)).get_prev(dt.datetime)


def start_rule(schedule: Schedule) -> tuple[str, float]:
    """The start rule of a schedule's runs: the scene's ``[schedule]`` table when it has one
    (CONTRACT: "unless the scene gives a rule for it"), else the schedule's own keys.

    A malformed table is a SceneError naming its key (HTTP 422 at POST /v1/schedules; a firing
    records it as the failed forecast's reason)."""
    table = schedule.scene.get("schedule") if isinstance(schedule.scene, dict) else None
    if table is None:
        return schedule.start_rule, schedule.start_offset_hours
    rule = schedule_rule(table)
    return rule.start_rule, rule.start_offset_hours


def scene_for(schedule: Schedule, fire_time: dt.datetime) -> dict:
    """The schedule's scene for one firing: its start is the fire time (plus the offset)
    unless the start rule (start_rule above) is "scene"."""
    scene = dict(schedule.scene)
    rule, offset_hours = start_rule(schedule)
    if rule == "fire-time":
        start = fire_time + dt.timedelta(hours=offset_hours)
        scene["start"] = start.isoformat().replace("+00:00", "Z")
    return scene


class Scheduler:
    def __init__(self, settings, sf, metrics, pool=None):
        self.settings, self.sf, self.metrics, self.pool = settings, sf, metrics, pool
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_cleanup = float("-inf")

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="scheduler", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick(utcnow())
            except Exception:  # noqa: BLE001 - one bad tick must not stop the schedules
                log.exception("scheduler tick failed")
            self._stop.wait(self.settings.scheduler_tick_s)

    def tick(self, now: dt.datetime) -> list[str]:
        """Fire the schedules that are due; returns the ids of the jobs they gave."""
        fired = []
        with self.sf() as s:
            names = list(s.scalars(select(Schedule.name)))
        for name in names:
            job_id = self.fire_if_due(name, now)
            if job_id:
                fired.append(job_id)
        if fired and self.pool is not None:
            self.pool.wake()
        if time.monotonic() - self._last_cleanup > self.settings.retention_check_s:
            self._last_cleanup = time.monotonic()
            self.cleanup()
        return fired

    def fire_if_due(self, name: str, now: dt.datetime) -> str | None:
        with self.sf() as s:
            schedule = s.get(Schedule, name)
            if schedule is None:
                return None
            previous = schedule.last_fire
            fire_time = due_time(schedule.cron, previous or schedule.created, now)
            if fire_time is None:
                return None
            mapping = scene_for(schedule, fire_time)
        # Validation and input digests read files: do it before taking the write lock.
        try:
            _, canonical, digest = accept(mapping, self.settings)
            problem = None
        except (UserError, PathEscape) as exc:
            canonical, digest, problem = mapping, "", public_message(str(exc), self.settings.data_dir)
        with self.sf() as s:
            guard = Schedule.last_fire.is_(None) if previous is None else Schedule.last_fire == previous
            claimed = s.execute(update(Schedule).where(Schedule.name == name, guard)
                                .values(last_fire=fire_time)).rowcount
            if claimed != 1:
                s.rollback()
                return None  # fired meanwhile by another replica
            if problem is None:
                job, created = jobs.submit(self.sf, canonical, digest, canonical["name"], schedule=name, session=s)
            else:
                # The scene does not run for this time (e.g. no forcing covers it): record why.
                job = Job(id=uuid.uuid4().hex, status="failed", scene=mapping, digest="", dedup_key=None,
                          scene_name=str(mapping.get("name", name))[:256], schedule=name, created=utcnow(),
                          finished=utcnow(), progress=0.0, attempts=0, error=problem)
                s.add(job)
                created = True
            s.execute(update(Schedule).where(Schedule.name == name).values(last_job=job.id))
            s.commit()
        self.metrics.schedule_fires.labels(name).inc()
        extra = {"schedule": name, "forecast_id": job.id, "status": job.status if created else "existing"}
        if problem is not None:
            # a forecast that failed without a worker: counted and logged as a run's error is
            self.metrics.run_failures.labels("error").inc()
            log.warning("schedule fired for %s; the forecast failed: %s", fire_time.isoformat(), problem, extra=extra)
        else:
            log.info("schedule fired for %s", fire_time.isoformat(), extra=extra)
        return job.id

    def cleanup(self) -> list[str]:
        """Delete finished runs older than the retention period, and run folders with no job."""
        if self.settings.retention_days <= 0:
            return []
        removed = jobs.expired(self.sf, self.settings.retention_days)
        for job_id in removed:
            shutil.rmtree(self.settings.runs_dir / job_id, ignore_errors=True)
        cutoff = time.time() - self.settings.retention_days * 86400.0
        with self.sf() as s:
            known = set(s.scalars(select(Job.id)))
        for folder in Path(self.settings.runs_dir).iterdir():
            if folder.is_dir() and folder.name not in known and folder.stat().st_mtime < cutoff:
                shutil.rmtree(folder, ignore_errors=True)
                removed.append(folder.name)
        if removed:
            log.info("retention removed %d run(s)", len(removed))
        return removed
