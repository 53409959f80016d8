"""/v1/schedules: cron schedules (UTC) that submit a scene each time they fire."""
from __future__ import annotations

import datetime as dt

from croniter import CroniterBadDateError, croniter
from fastapi import APIRouter, HTTPException, Response, status
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from service.db import Schedule, utcnow
from service.deps import SessionDep, SettingsDep
from service.scenes import build_ensemble, check_ensemble_limits, check_limits
from service.scheduler import scene_for, start_rule
from service.schemas import ScheduleCreate, ScheduleList, SchedulePublic

router = APIRouter(prefix="/schedules", tags=["schedules"])


def checked_cron(expression: str, now: dt.datetime) -> dt.datetime:
    """The next fire time of a five-field cron expression (minute hour day month weekday,
    UTC), or a 422 that says what is wrong: not five fields (croniter would read a sixth
    as seconds, firing a run every scheduler tick, and a seventh as years), not a valid
    expression, or one that never fires (such as 30 February)."""
    fields = expression.split()
    if len(fields) != 5:
        raise HTTPException(422, detail=f"key 'cron': {expression!r} has {len(fields)} fields; give the five "
                                        "fields minute hour day month weekday, e.g. '0 0 * * *'")
    if not croniter.is_valid(expression):
        raise HTTPException(422, detail=f"key 'cron': not a valid cron expression: {expression!r}")
    try:
        return croniter(expression, now).get_next(dt.datetime)
    except CroniterBadDateError:
        raise HTTPException(422, detail=f"key 'cron': {expression!r} never fires (no such date)") from None


def public(schedule: Schedule) -> SchedulePublic:
    base = schedule.last_fire or schedule.created
    rule, offset_hours = start_rule(schedule)   # the scene's [schedule] table, when it has one
    return SchedulePublic(name=schedule.name, cron=schedule.cron, start_rule=rule,
                          start_offset_hours=offset_hours, scene=schedule.scene,
                          created=schedule.created, last_fire=schedule.last_fire, last_job=schedule.last_job,
                          next_fire=croniter(schedule.cron, base).get_next(dt.datetime))


@router.post("", status_code=status.HTTP_201_CREATED, response_model=SchedulePublic,
             responses={409: {"description": "A schedule of that name exists."},
                        403: {"description": "An input path leaves the data directory."},
                        422: {"description": "Bad cron expression or scene; the detail names it."}})
def create_schedule(body: ScheduleCreate, sf: SessionDep, settings: SettingsDep) -> SchedulePublic:
    """Create a schedule. Its scene is checked now (keys, paths, limits) for the next fire time."""
    now = utcnow()
    next_fire = checked_cron(body.cron, now)
    schedule = Schedule(name=body.name, cron=body.cron, scene=body.scene, start_rule=body.start_rule,
                        start_offset_hours=body.start_offset_hours, created=now)
    if "schedule" in body.scene:      # the scene's rule is the rule: a body key must not say otherwise
        for key, value in zip(("start_rule", "start_offset_hours"), start_rule(schedule)):
            given = getattr(body, key)
            if key in body.model_fields_set and given != value:
                raise HTTPException(422, detail=f"key '{key}': {given!r} contradicts the scene's "
                                                f"schedule.{key} = {value!r}; give the rule in one place")
    scene, ensemble = build_ensemble(scene_for(schedule, next_fire), settings.data_dir)
    check_limits(scene, settings)
    if ensemble is not None:
        check_ensemble_limits(ensemble, settings)
    with sf() as s:
        s.add(schedule)
        try:
            s.commit()
        except IntegrityError:
            raise HTTPException(409, detail=f"schedule '{body.name}' exists already") from None
        return public(schedule)


@router.get("", response_model=ScheduleList)
def list_schedules(sf: SessionDep) -> ScheduleList:
    with sf() as s:
        found = list(s.scalars(select(Schedule).order_by(Schedule.name)))
    return ScheduleList(data=[public(x) for x in found], count=len(found))


@router.get("/{name}", response_model=SchedulePublic, responses={404: {"description": "No such schedule."}})
def get_schedule(name: str, sf: SessionDep) -> SchedulePublic:
    with sf() as s:
        schedule = s.get(Schedule, name)
    if schedule is None:
        raise HTTPException(404, detail=f"schedule '{name}' not found")
    return public(schedule)


@router.delete("/{name}", status_code=status.HTTP_204_NO_CONTENT, responses={404: {"description": "No such schedule."}})
def delete_schedule(name: str, sf: SessionDep) -> Response:
    """Delete a schedule; the forecasts it submitted stay."""
    with sf() as s:
        schedule = s.get(Schedule, name)
        if schedule is None:
            raise HTTPException(404, detail=f"schedule '{name}' not found")
        s.delete(schedule)
        s.commit()
    return Response(status_code=204)
