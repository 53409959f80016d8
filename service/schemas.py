"""HTTP schemas (shared CONTRACT.md "HTTP API"), in Base / Create / Public families."""
from __future__ import annotations

import datetime as dt
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

ForecastStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]


class ForecastBase(BaseModel):
    id: str = Field(description="Forecast id.")
    status: ForecastStatus


class ForecastCreated(ForecastBase):
    """The answer to POST /v1/forecasts."""

    links: dict[str, str] = Field(description="URLs of the status and of each product.")


MemberStatus = Literal["queued", "submitted", "running", "done", "failed"]


class MemberPublic(BaseModel):
    """One ensemble member's state."""

    model_config = ConfigDict(from_attributes=True)

    member: int = Field(description="Member number (0 is the control when the ensemble has one).")
    status: MemberStatus = Field(description="queued (not yet sent), submitted (on the cluster, waiting), "
                                             "running (computing on a worker), done or failed.")
    wall_s: float | None = Field(None, description="The member's run time on its worker, s (when done).")
    host: str | None = Field(None, description="The machine that ran it (when done).")
    error: str | None = Field(None, description="Why it failed.")


class EnsembleProgress(BaseModel):
    """Per-member progress of an ensemble forecast."""

    members: int = Field(description="Member count of the ensemble.")
    done: int = Field(description="Members finished.")
    running: int = Field(description="Members computing on a worker now.")
    failed: int = Field(description="Members that failed (one failure stops the ensemble).")
    states: list[MemberPublic] = Field(description="Every member's state, in member order (empty before the "
                                                   "run starts).")


class ForecastPublic(ForecastBase):
    """The status of one forecast."""

    model_config = ConfigDict(from_attributes=True)

    progress: float = Field(ge=0.0, le=1.0, description="Fraction of the run done.")
    error: str | None = Field(None, description="Why the run failed.")
    message: str | None = Field(None, description="The run's latest progress note.")
    created: dt.datetime
    started: dt.datetime | None = None
    finished: dt.datetime | None = None
    name: str = Field(description="The scene's name.")
    schedule: str | None = Field(None, description="The schedule that submitted it; null when requested directly.")
    attempts: int = Field(description="Worker processes started for it (more than one after a crash).")
    ensemble: EnsembleProgress | None = Field(None, description="Per-member progress of an ensemble forecast; "
                                                                "null for a deterministic one.")
    links: dict[str, str]


class ForecastList(BaseModel):
    data: list[ForecastPublic]
    count: int


class ScheduleBase(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=128, pattern=r"^[A-Za-z0-9._-]+$", description="Schedule name.")
    cron: str = Field(max_length=128, description="Cron expression, UTC, e.g. '0 0 * * *'.", examples=["0 0 * * *"])
    start_rule: Literal["fire-time", "scene"] = Field(
        "fire-time", description='"fire-time": each run starts at its scheduled time plus start_offset_hours; '
                                 '"scene": the scene\'s own start is kept.')
    start_offset_hours: float = Field(0.0, ge=-240.0, le=240.0, allow_inf_nan=False,
                                      description="Added to the fire time to give the run's start, h.")


class ScheduleCreate(ScheduleBase):
    scene: dict[str, Any] = Field(description="The scene (as POST /v1/forecasts); its start may be left out "
                                              'when start_rule is "fire-time".')


class SchedulePublic(ScheduleBase):
    model_config = ConfigDict(from_attributes=True, extra="ignore")

    scene: dict[str, Any]
    created: dt.datetime
    last_fire: dt.datetime | None = Field(None, description="The scheduled time it last fired for.")
    last_job: str | None = Field(None, description="The forecast that firing gave.")
    next_fire: dt.datetime = Field(description="The next scheduled time, UTC.")


class ScheduleList(BaseModel):
    data: list[SchedulePublic]
    count: int


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: str
    workers_running: int
    version: str
