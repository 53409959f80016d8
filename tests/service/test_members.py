"""Per-member ensemble progress in a real SQLite job store: fenced by the attempt,
reset by a new attempt, removed with the job by retention."""
from __future__ import annotations

import datetime as dt

from service import jobs, members
from service.db import EnsembleMember, init_db, make_engine, utcnow


def _store(tmp_path):
    return init_db(make_engine(f"sqlite:///{tmp_path / 'icedrift.db'}"))


def _running(sf, scene=None):
    job, _ = jobs.submit(sf, scene or {"name": "e", "ensemble": {"members": 3}}, "digest-1", "e")
    claim = jobs.claim_next(sf, "host")
    assert claim.job_id == job.id
    return claim


def test_members_move_through_their_states(tmp_path):
    sf = _store(tmp_path)
    claim = _running(sf)
    assert members.reset(sf, claim.job_id, claim.attempt, 3)
    assert members.record(sf, claim.job_id, claim.attempt, 1, "running", {"worker": "tcp://w"})
    assert members.record(sf, claim.job_id, claim.attempt, 2, "done", {"wall_s": 1.5, "host": "h"})
    rows = members.of_jobs(sf, [claim.job_id])[claim.job_id]
    assert [(r.member, r.status, r.wall_s, r.host) for r in rows] == [
        (0, "queued", None, None), (1, "running", None, None), (2, "done", 1.5, "h")]
    assert not members.record(sf, claim.job_id, claim.attempt, 7, "done", {})   # no such member


def test_an_earlier_attempt_cannot_write(tmp_path):
    sf = _store(tmp_path)
    claim = _running(sf)
    members.reset(sf, claim.job_id, claim.attempt, 2)
    members.record(sf, claim.job_id, claim.attempt, 0, "done", {"wall_s": 2.0})
    # the worker crashed: re-queued and claimed again, a second attempt starts afresh
    assert jobs.crashed(sf, claim.job_id, claim.attempt, "died", max_attempts=2) == "queued"
    second = jobs.claim_next(sf, "host")
    assert second.attempt == claim.attempt + 1
    assert not members.reset(sf, claim.job_id, claim.attempt, 2)
    assert not members.record(sf, claim.job_id, claim.attempt, 1, "done", {})
    assert members.reset(sf, second.job_id, second.attempt, 2)
    assert [r.status for r in members.of_jobs(sf, [claim.job_id])[claim.job_id]] == ["queued", "queued"]
    # a cancelled job takes no more writes
    jobs.cancel(sf, claim.job_id)
    assert not members.record(sf, second.job_id, second.attempt, 0, "done", {})


def test_retention_removes_member_rows(tmp_path):
    sf = _store(tmp_path)
    claim = _running(sf)
    members.reset(sf, claim.job_id, claim.attempt, 4)
    jobs.finish(sf, claim.job_id, claim.attempt, "succeeded")
    with sf() as s:
        s.get(jobs.Job, claim.job_id).finished = utcnow() - dt.timedelta(days=30)
        s.commit()
    assert jobs.expired(sf, older_than_days=14) == [claim.job_id]
    with sf() as s:
        assert s.query(EnsembleMember).count() == 0


def test_unfinished_members_fail_when_the_cluster_is_lost(tmp_path):
    sf = _store(tmp_path)
    claim = _running(sf)
    members.reset(sf, claim.job_id, claim.attempt, 4)
    members.record(sf, claim.job_id, claim.attempt, 0, "done", {"wall_s": 1.0, "host": "h"})
    members.record(sf, claim.job_id, claim.attempt, 1, "failed", {"error": "member error"})
    members.record(sf, claim.job_id, claim.attempt, 2, "running", {})
    assert members.fail_unfinished(sf, claim.job_id, claim.attempt - 1, "lost") == 0   # not the attempt's
    assert members.fail_unfinished(sf, claim.job_id, claim.attempt, "the dask scheduler stopped answering") == 2
    rows = members.of_jobs(sf, [claim.job_id])[claim.job_id]
    assert [(r.status, r.error) for r in rows] == [
        ("done", None), ("failed", "member error"),
        ("failed", "the dask scheduler stopped answering"), ("failed", "the dask scheduler stopped answering")]
