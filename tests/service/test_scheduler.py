"""Cron schedules (service/scheduler.py) on a real SQLite file: UTC due times, one
firing per scheduled time across restarts, the start rule, failures recorded."""
from __future__ import annotations

import datetime as dt

import pytest

from forecast.errors import SceneError
from service import jobs
from service.db import Schedule, init_db, make_engine
from service.metrics import Metrics
from service.scheduler import Scheduler, due_time, scene_for
from service.settings import Settings

from forecast.bench.service_inputs import scene, write_inputs

UTC = dt.timezone.utc


def test_due_time_daily():
    last = dt.datetime(2026, 1, 1, 0, 0, tzinfo=UTC)
    assert due_time("0 0 * * *", last, dt.datetime(2026, 1, 1, 23, 59, tzinfo=UTC)) is None
    assert due_time("0 0 * * *", last, dt.datetime(2026, 1, 2, 0, 0, tzinfo=UTC)) == dt.datetime(2026, 1, 2, tzinfo=UTC)
    # Three days of downtime fire once, for the latest time, not three times.
    assert due_time("0 0 * * *", last, dt.datetime(2026, 1, 4, 7, 30, tzinfo=UTC)) == dt.datetime(2026, 1, 4, tzinfo=UTC)


def test_due_time_is_utc():
    # 06:00 UTC is 14:00 in Beijing: the cron hour is read as UTC whatever the offset of "now".
    beijing = dt.timezone(dt.timedelta(hours=8))
    last = dt.datetime(2026, 1, 1, 6, 0, tzinfo=UTC)
    now = dt.datetime(2026, 1, 2, 14, 0, tzinfo=beijing)
    assert due_time("0 6 * * *", last, now) == dt.datetime(2026, 1, 2, 6, 0, tzinfo=UTC)


def test_start_rule():
    fire = dt.datetime(2026, 2, 1, 0, 0, tzinfo=UTC)
    sched = Schedule(name="s", cron="0 0 * * *", scene={"name": "x", "start": "1999-01-01T00:00:00Z"},
                     start_rule="fire-time", start_offset_hours=-6.0)
    assert scene_for(sched, fire)["start"] == "2026-01-31T18:00:00Z"
    sched.start_rule = "scene"
    assert scene_for(sched, fire)["start"] == "1999-01-01T00:00:00Z"


def test_start_rule_from_the_scene():
    # CONTRACT: "each run's start is the scheduled time, unless the scene gives a rule for it".
    fire = dt.datetime(2026, 2, 1, 0, 0, tzinfo=UTC)
    kept = Schedule(name="s", cron="0 0 * * *", start_rule="fire-time", start_offset_hours=0.0,
                    scene={"name": "x", "start": "1999-01-01T00:00:00Z", "schedule": {"start_rule": "scene"}})
    assert scene_for(kept, fire)["start"] == "1999-01-01T00:00:00Z"
    offset = Schedule(name="s", cron="0 0 * * *", start_rule="fire-time", start_offset_hours=0.0,
                      scene={"name": "x", "schedule": {"start_offset_hours": -6}})
    assert scene_for(offset, fire)["start"] == "2026-01-31T18:00:00Z"
    bad = Schedule(name="s", cron="0 0 * * *", start_rule="fire-time", start_offset_hours=0.0,
                   scene={"name": "x", "schedule": {"start_rule": "midnight"}})
    with pytest.raises(SceneError, match="schedule.start_rule"):
        scene_for(bad, fire)
    bad.scene = {"name": "x", "schedule": {"offset": 1}}
    with pytest.raises(SceneError, match="unknown key 'schedule.offset'"):
        scene_for(bad, fire)


@pytest.fixture()
def setup(tmp_path):
    data = tmp_path / "data"
    write_inputs(data)
    settings = Settings(data_dir=data, state_dir=tmp_path / "state")
    settings.prepare()
    return settings


def _scheduler(settings):
    engine = make_engine(settings.database_url)
    sf = init_db(engine)
    return Scheduler(settings, sf, Metrics()), sf, engine


def test_fires_once_across_restart(setup):
    created = dt.datetime(2026, 3, 1, 0, 0, 30, tzinfo=UTC)
    first, sf, engine = _scheduler(setup)
    with sf() as s:
        s.add(Schedule(name="minutely", cron="* * * * *", scene=scene(), created=created))
        s.commit()
    now = dt.datetime(2026, 3, 1, 0, 1, 5, tzinfo=UTC)
    fired = first.tick(now)
    assert len(fired) == 1
    assert first.tick(now) == []
    engine.dispose()
    # A fresh scheduler on the same database (a restart) does not fire 00:01 again.
    second, sf2, engine2 = _scheduler(setup)
    assert second.tick(now) == []
    later = second.tick(now + dt.timedelta(minutes=1))
    assert len(later) == 1 and later != fired
    job = jobs.get(sf2, later[0])
    assert job.schedule == "minutely" and job.scene["start"].startswith("2026-03-01T00:02:00")
    with sf2() as s:
        assert s.get(Schedule, "minutely").last_fire == dt.datetime(2026, 3, 1, 0, 2, tzinfo=UTC)
    engine2.dispose()


def test_bad_scene_at_fire_time_recorded_as_failed(setup, caplog):
    sched, sf, engine = _scheduler(setup)
    with sf() as s:
        s.add(Schedule(name="broken", cron="0 * * * *", scene=scene(forcing={"atmosphere": "missing.nc"}),
                       created=dt.datetime(2026, 3, 1, tzinfo=UTC)))
        s.commit()
    with caplog.at_level("INFO", logger="icedrift.scheduler"):
        fired = sched.tick(dt.datetime(2026, 3, 1, 1, 0, 1, tzinfo=UTC))
    job = jobs.get(sf, fired[0])
    assert job.status == "failed" and "missing.nc" in job.error
    assert str(setup.data_dir) not in job.error  # server paths are not shown
    # an operator's failure alert and log see it as they see a run that failed with an error
    sample = sched.metrics.registry.get_sample_value
    assert sample("icedrift_run_failures_total", {"reason": "error"}) == 1.0
    assert sample("icedrift_schedule_fires_total", {"schedule": "broken"}) == 1.0
    [record] = [r for r in caplog.records if r.name == "icedrift.scheduler"]
    assert record.levelname == "WARNING" and "the forecast failed" in record.getMessage()
    assert "missing.nc" in record.getMessage()
    engine.dispose()


def test_retention_cleanup_removes_folders(setup):
    sched, sf, engine = _scheduler(setup)
    job, _ = jobs.submit(sf, {}, "d", "x")
    claim = jobs.claim_next(sf, "h")
    jobs.finish(sf, job.id, claim.attempt, "succeeded")
    folder = setup.runs_dir / job.id
    folder.mkdir()
    (folder / "fields.nc").write_bytes(b"x")
    setup.retention_days = 1e-9  # everything finished is now older than the retention period
    assert sched.cleanup() == [job.id]
    assert not folder.exists()
    engine.dispose()
