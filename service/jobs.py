"""Job store operations: submit with deduplication, claim, heartbeat, finish, cancel,
crash handling with a retry policy, recovery after a restart and retention.

Every write that a worker process makes is fenced by ``(id, attempts)``: a worker
from an earlier attempt (one that was presumed dead and re-queued) can no longer
change the job.
"""
from __future__ import annotations

import datetime as dt
import uuid
from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy import select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import sessionmaker

from service import members
from service.db import ACTIVE, TERMINAL, Job, utcnow


#: a job claimed this long ago with no worker process recorded is taken as abandoned, s
CLAIM_GRACE_S = 10.0
#: how many of the oldest queued jobs claim_next looks through when it passes some over
CLAIM_SCAN = 200


class JobNotFound(LookupError):
    def __init__(self, job_id: str):
        super().__init__(f"forecast '{job_id}' not found")
        self.job_id = job_id


class JobFinished(RuntimeError):
    def __init__(self, job: Job):
        super().__init__(f"forecast '{job.id}' is already {job.status}")
        self.job = job


@dataclass(frozen=True)
class Claim:
    """A queued job handed to a worker: the attempt number fences its writes."""

    job_id: str
    attempt: int
    scene: dict


def _existing(session, digest: str) -> Job | None:
    """The forecast on record with this deduplication digest, if any."""
    return session.scalars(select(Job).where(Job.dedup_key == digest)).first()


def known(sf: sessionmaker, digest: str) -> bool:
    """Whether a forecast with this deduplication digest is on record (``submit`` would
    return it rather than queue a new one)."""
    with sf() as s:
        return _existing(s, digest) is not None


def submit(sf: sessionmaker, scene: dict, digest: str, scene_name: str,
           schedule: str | None = None, session=None) -> tuple[Job, bool]:
    """Queue ``scene`` unless an identical one is queued, running or succeeded.

    Returns ``(job, created)``. Pass ``session`` to take part in a caller's transaction
    (the scheduler records the firing and the job in one commit).
    """
    if session is not None:
        existing = _existing(session, digest)
        if existing is not None:
            return existing, False
        job = Job(id=uuid.uuid4().hex, status="queued", scene=scene, digest=digest, dedup_key=digest,
                  scene_name=scene_name, schedule=schedule, created=utcnow(), progress=0.0, attempts=0)
        session.add(job)
        session.flush()
        return job, True
    for _ in range(3):
        with sf() as s:
            existing = _existing(s, digest)
            if existing is not None:
                return existing, False
            job = Job(id=uuid.uuid4().hex, status="queued", scene=scene, digest=digest, dedup_key=digest,
                      scene_name=scene_name, schedule=schedule, created=utcnow(), progress=0.0, attempts=0)
            s.add(job)
            try:
                s.commit()
                return job, True
            except IntegrityError:
                s.rollback()  # an identical request committed first: return that one
    raise RuntimeError("could not insert or find the forecast after three tries")


def get(sf: sessionmaker, job_id: str) -> Job:
    with sf() as s:
        job = s.get(Job, job_id)
        if job is None:
            raise JobNotFound(job_id)
        return job


def list_jobs(sf: sessionmaker, schedule: str | None, status: str | None, limit: int) -> list[Job]:
    query = select(Job).order_by(Job.created.desc(), Job.id.desc()).limit(limit)
    if schedule is not None:
        query = query.where(Job.schedule == schedule)
    if status is not None:
        query = query.where(Job.status == status)
    with sf() as s:
        return list(s.scalars(query))


def count_by_status(sf: sessionmaker) -> dict[str, int]:
    from sqlalchemy import func

    with sf() as s:
        rows = s.execute(select(Job.status, func.count()).group_by(Job.status)).all()
    return {status: n for status, n in rows}


def cancel(sf: sessionmaker, job_id: str) -> Job:
    """Cancel a queued or running job. The worker notices at its next heartbeat."""
    with sf() as s:
        job = s.get(Job, job_id)
        if job is None:
            raise JobNotFound(job_id)
        if job.status in TERMINAL:
            raise JobFinished(job)
        res = s.execute(update(Job).where(Job.id == job_id, Job.status.in_(ACTIVE))
                        .values(status="cancelled", finished=utcnow(), dedup_key=None,
                                message="cancelled on request"))
        s.commit()
        if res.rowcount == 0:
            s.refresh(job)
            raise JobFinished(job)
        s.refresh(job)
        return job


def claim_next(sf: sessionmaker, host: str, accept: Callable[[dict], bool] | None = None) -> Claim | None:
    """Move the oldest queued job to running and return it, or None if there is none.
    With ``accept``, jobs whose scene it refuses are passed over (they stay queued)."""
    with sf() as s:
        queued = select(Job).where(Job.status == "queued").order_by(Job.created)
        for job in s.scalars(queued.limit(5 if accept is None else CLAIM_SCAN)):
            if accept is not None and not accept(dict(job.scene)):
                continue
            now = utcnow()
            attempt = job.attempts + 1
            res = s.execute(update(Job).where(Job.id == job.id, Job.status == "queued",
                                              Job.attempts == job.attempts)
                            .values(status="running", attempts=attempt, started=now, heartbeat=now,
                                    worker_host=host, worker_pid=None, progress=0.0,
                                    message=f"starting (attempt {attempt})"))
            s.commit()
            if res.rowcount == 1:
                return Claim(job.id, attempt, dict(job.scene))
    return None


def _fenced(job_id: str, attempt: int):
    return (Job.id == job_id, Job.attempts == attempt, Job.status == "running")


def set_pid(sf: sessionmaker, job_id: str, attempt: int, pid: int) -> None:
    with sf() as s:
        s.execute(update(Job).where(*_fenced(job_id, attempt)).values(worker_pid=pid))
        s.commit()


def heartbeat(sf: sessionmaker, job_id: str, attempt: int, progress: float | None = None,
              message: str | None = None) -> bool:
    """Record liveness and progress; False when the job is no longer this worker's to run."""
    values: dict = {"heartbeat": utcnow()}
    if progress is not None:
        values["progress"] = min(1.0, max(0.0, float(progress)))
    if message is not None:
        values["message"] = message[:2000]
    with sf() as s:
        res = s.execute(update(Job).where(*_fenced(job_id, attempt)).values(**values))
        s.commit()
        return res.rowcount == 1


def finish(sf: sessionmaker, job_id: str, attempt: int, status: str, error: str | None = None,
           message: str | None = None) -> bool:
    """Record the end of a run; False if the job was cancelled or taken over meanwhile."""
    if status not in TERMINAL:
        raise ValueError(f"not a terminal status: {status}")
    values: dict = {"status": status, "finished": utcnow(), "error": error, "message": message}
    if status == "succeeded":
        values["progress"] = 1.0
    else:
        values["dedup_key"] = None
    with sf() as s:
        res = s.execute(update(Job).where(*_fenced(job_id, attempt)).values(**values))
        s.commit()
        return res.rowcount == 1


def crashed(sf: sessionmaker, job_id: str, attempt: int, reason: str, max_attempts: int) -> str | None:
    """Apply the retry policy to a run whose worker died: re-queue it while tries remain,
    otherwise fail it with the reason. Returns the new status (None if no longer ours)."""
    with sf() as s:
        if attempt < max_attempts:
            values = {"status": "queued", "started": None, "worker_pid": None, "progress": 0.0,
                      "message": f"re-queued after attempt {attempt}: {reason}"}
            new = "queued"
        else:
            values = {"status": "failed", "finished": utcnow(), "dedup_key": None,
                      "error": f"{reason} (attempt {attempt} of {max_attempts})"}
            new = "failed"
        res = s.execute(update(Job).where(*_fenced(job_id, attempt)).values(**values))
        s.commit()
        return new if res.rowcount == 1 else None


def requeue_on_shutdown(sf: sessionmaker, job_id: str, attempt: int) -> bool:
    """Put a run stopped by an orderly shutdown back in the queue without using up a try."""
    with sf() as s:
        res = s.execute(update(Job).where(*_fenced(job_id, attempt))
                        .values(status="queued", attempts=attempt - 1, started=None, worker_pid=None,
                                progress=0.0, message="re-queued: the service stopped during the run"))
        s.commit()
        return res.rowcount == 1


def stale_running(sf: sessionmaker, host: str, lease_s: float, pid_alive,
                  exclude: frozenset[str] = frozenset()) -> list[Claim]:
    """Running jobs whose worker is gone: on this host with a dead pid (or none recorded
    before the restart), or anywhere with a heartbeat older than the lease. Jobs in
    ``exclude`` (the ones this pool is watching itself) are skipped."""
    cutoff = utcnow() - dt.timedelta(seconds=lease_s)
    found = []
    with sf() as s:
        for job in s.scalars(select(Job).where(Job.status == "running")):
            if job.id in exclude:
                continue
            if job.worker_pid is not None:
                gone = not pid_alive(job.worker_pid)
            else:  # claimed, worker not started yet: another pool on this host may be starting it
                gone = job.heartbeat is None or job.heartbeat < utcnow() - dt.timedelta(seconds=CLAIM_GRACE_S)
            local_dead = job.worker_host == host and gone
            expired = job.heartbeat is None or job.heartbeat < cutoff
            if local_dead or expired:
                found.append(Claim(job.id, job.attempts, dict(job.scene)))
    return found


def expired(sf: sessionmaker, older_than_days: float) -> list[str]:
    """Finished jobs older than the retention period, deleted from the store; returns their ids."""
    cutoff = utcnow() - dt.timedelta(days=older_than_days)
    with sf() as s:
        jobs = list(s.scalars(select(Job).where(Job.status.in_(TERMINAL), Job.finished < cutoff)))
        for job in jobs:
            s.delete(job)
        members.forget(s, [job.id for job in jobs])
        s.commit()
        return [job.id for job in jobs]
