"""The job store: SQLAlchemy 2 models for forecasts (jobs) and cron schedules.

SQLite in the state folder by default (WAL journal, busy timeout, so the API,
the worker pool and worker processes can share it); PostgreSQL by URL.
"""
from __future__ import annotations

import datetime as dt

from sqlalchemy import (
    JSON,
    DateTime,
    Float,
    Integer,
    String,
    Text,
    TypeDecorator,
    create_engine,
    event,
)
from sqlalchemy.engine import Engine
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, sessionmaker

STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
ACTIVE = ("queued", "running")
TERMINAL = ("succeeded", "failed", "cancelled")
#: an ensemble member: waiting to be sent, on the cluster, computing on a worker, finished, refused or failed
MEMBER_STATUSES = ("queued", "submitted", "running", "done", "failed")


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.timezone.utc)


class UTCDateTime(TypeDecorator):
    """Timezone-aware UTC datetimes on every backend (SQLite stores naive values)."""

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        return value.astimezone(dt.timezone.utc).replace(tzinfo=None)

    def process_result_value(self, value, dialect):
        if value is None:
            return None
        return value.replace(tzinfo=dt.timezone.utc)


class Base(DeclarativeBase):
    pass


class Job(Base):
    """One forecast request and its run."""

    __tablename__ = "jobs"

    id: Mapped[str] = mapped_column(String(32), primary_key=True)
    status: Mapped[str] = mapped_column(String(16), index=True, default="queued")
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    message: Mapped[str | None] = mapped_column(Text, nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    created: Mapped[dt.datetime] = mapped_column(UTCDateTime, index=True, default=utcnow)
    started: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    finished: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    schedule: Mapped[str | None] = mapped_column(String(128), index=True, nullable=True)
    scene_name: Mapped[str] = mapped_column(String(256))
    digest: Mapped[str] = mapped_column(String(128), index=True)
    # Equal to digest while the job is queued, running or succeeded; NULL once it
    # failed or was cancelled. The unique constraint makes deduplication race-free.
    dedup_key: Mapped[str | None] = mapped_column(String(128), unique=True, nullable=True)
    scene: Mapped[dict] = mapped_column(JSON)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    worker_host: Mapped[str | None] = mapped_column(String(256), nullable=True)
    worker_pid: Mapped[int | None] = mapped_column(Integer, nullable=True)
    heartbeat: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)


class EnsembleMember(Base):
    """One member of an ensemble forecast (a job whose scene has an ``[ensemble]`` table):
    its state in the run of the job's current attempt. A table of its own, so that a
    store created before ensembles gains it with ``create_all`` (no column migration)."""

    __tablename__ = "ensemble_members"

    job_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    member: Mapped[int] = mapped_column(Integer, primary_key=True)
    status: Mapped[str] = mapped_column(String(16), default="queued")  # MEMBER_STATUSES
    wall_s: Mapped[float | None] = mapped_column(Float, nullable=True)
    host: Mapped[str | None] = mapped_column(String(256), nullable=True)
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    updated: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class Schedule(Base):
    """A cron schedule (UTC) that submits its scene each time it fires."""

    __tablename__ = "schedules"

    name: Mapped[str] = mapped_column(String(128), primary_key=True)
    cron: Mapped[str] = mapped_column(String(128))
    scene: Mapped[dict] = mapped_column(JSON)
    start_rule: Mapped[str] = mapped_column(String(16), default="fire-time")
    start_offset_hours: Mapped[float] = mapped_column(Float, default=0.0)
    created: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    # The scheduled time of the last firing: a restart never fires it again.
    last_fire: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, nullable=True)
    last_job: Mapped[str | None] = mapped_column(String(32), nullable=True)


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite gets WAL and a busy timeout for concurrent processes."""
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": 30, "check_same_thread": False})

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn, _record):
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.close()

    else:
        engine = create_engine(url, pool_pre_ping=True)
    return engine


def init_db(engine: Engine) -> sessionmaker:
    """Create the tables if missing and return a session factory."""
    Base.metadata.create_all(engine)
    return sessionmaker(engine, expire_on_commit=False)
