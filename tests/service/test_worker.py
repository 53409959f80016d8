"""service/worker.py's run_job on a real SQLite job store: a run that completes after
its job was cancelled is not reported as a success."""
from __future__ import annotations

import logging
import os

from service import jobs, worker
from service.db import init_db, make_engine


def test_run_completing_after_cancel_is_not_a_success(tmp_path, monkeypatch, caplog):
    url = f"sqlite:///{tmp_path / 'jobs.db'}"
    engine = make_engine(url)
    sf = init_db(engine)
    job, _ = jobs.submit(sf, {"name": "x"}, "d1", "x")
    claim = jobs.claim_next(sf, "h")

    def run_cancelled_meanwhile(job, config, sf, attempt, beat, extra):
        # the forecaster cancels while the run does its last work, after its last cancel check
        jobs.cancel(sf, job.id)
        return "done, 0 warning(s)"

    monkeypatch.setattr(worker, "_run", run_cancelled_meanwhile)
    config = {"job_id": claim.job_id, "attempt": claim.attempt, "database_url": url, "heartbeat_s": 60.0,
              "parent_pid": os.getppid()}
    with caplog.at_level(logging.INFO):
        assert worker.run_job(config) == 0
    assert jobs.get(sf, job.id).status == "cancelled"
    messages = [r.getMessage() for r in caplog.records]
    assert "run finished after the job became cancelled: result discarded" in messages
    assert "run succeeded" not in messages
    engine.dispose()
