"""Per-member progress of ensemble forecasts in the job store (service.db.EnsembleMember).

The worker process of an ensemble job resets the rows when its attempt starts (one
``queued`` row per member) and moves each member through ``submitted`` (sent to the
dask cluster), ``running`` (seen computing on a worker) to ``done`` or ``failed``, from
forecast.ensemble.run_ensemble's ``on_member`` callback; an attempt that lost its
cluster marks the unfinished ones ``failed`` (``fail_unfinished``). Every write is fenced by the
job's ``(id, attempts)`` while it is running, as in :mod:`service.jobs`: a worker of an
earlier attempt cannot change them. The status endpoint reads them back.
"""
from __future__ import annotations

from sqlalchemy import delete, select, update
from sqlalchemy.orm import sessionmaker

from service.db import MEMBER_STATUSES, EnsembleMember, Job, utcnow


def _ours(job_id: str, attempt: int):
    return select(Job.id).where(Job.id == job_id, Job.attempts == attempt, Job.status == "running").exists()


def reset(sf: sessionmaker, job_id: str, attempt: int, count: int) -> bool:
    """Replace the job's member rows by ``count`` queued ones; False if the job is no
    longer this attempt's to run."""
    with sf() as s:
        if not s.scalar(select(_ours(job_id, attempt))):
            return False
        s.execute(delete(EnsembleMember).where(EnsembleMember.job_id == job_id))
        now = utcnow()
        s.add_all([EnsembleMember(job_id=job_id, member=m, status="queued", updated=now) for m in range(count)])
        s.commit()
        return True


def record(sf: sessionmaker, job_id: str, attempt: int, member: int, status: str, info: dict) -> bool:
    """One member's new state (info: wall_s and host when done, error when failed)."""
    if status not in MEMBER_STATUSES:
        raise ValueError(f"not a member status: {status}")
    values: dict = {"status": status, "updated": utcnow()}
    if info.get("wall_s") is not None:
        values["wall_s"] = float(info["wall_s"])
    if info.get("host") is not None:
        values["host"] = str(info["host"])[:256]
    if info.get("error") is not None:
        values["error"] = str(info["error"])[:2000]
    with sf() as s:
        res = s.execute(update(EnsembleMember)
                        .where(EnsembleMember.job_id == job_id, EnsembleMember.member == member,
                               _ours(job_id, attempt))
                        .values(**values).execution_options(synchronize_session=False))
        s.commit()
        return res.rowcount == 1


def fail_unfinished(sf: sessionmaker, job_id: str, attempt: int, error: str) -> int:
    """Mark every member of the job not yet done or failed as failed with ``error`` (the
    attempt lost its cluster); returns how many. Fenced like ``record``."""
    with sf() as s:
        res = s.execute(update(EnsembleMember)
                        .where(EnsembleMember.job_id == job_id, EnsembleMember.status.not_in(("done", "failed")),
                               _ours(job_id, attempt))
                        .values(status="failed", error=error[:2000], updated=utcnow())
                        .execution_options(synchronize_session=False))
        s.commit()
        return res.rowcount


def of_jobs(sf: sessionmaker, job_ids: list[str]) -> dict[str, list[EnsembleMember]]:
    """The member rows of each of ``job_ids`` (in member order), in one query."""
    if not job_ids:
        return {}
    out: dict[str, list[EnsembleMember]] = {}
    with sf() as s:
        rows = s.scalars(select(EnsembleMember).where(EnsembleMember.job_id.in_(job_ids))
                         .order_by(EnsembleMember.job_id, EnsembleMember.member))
        for row in rows:
            out.setdefault(row.job_id, []).append(row)
    return out


def forget(session, job_ids: list[str]) -> None:
    """Delete the member rows of ``job_ids`` in the caller's session (retention)."""
    if job_ids:
        session.execute(delete(EnsembleMember).where(EnsembleMember.job_id.in_(job_ids)))
