"""/v1/forecasts: submit, list, status, cancel, products and platform reports.

A scene with an ``[ensemble]`` table is an ensemble forecast: the same endpoints, with
per-member progress under ``ensemble`` in the status and the ensemble products
(forecast.ensemble.runner.PRODUCT_TYPES) as its products (docs/service.md)."""
from __future__ import annotations

import json
import logging
from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Query, Request, Response, status
from fastapi.responses import FileResponse, JSONResponse

from forecast.ensemble.runner import PRODUCT_TYPES as ENSEMBLE_PRODUCTS
from forecast.products import FIGURES, PRODUCTS
from forecast.scene import Scene
from service import jobs, members
from service.db import Job
from service.deps import PoolDep, SessionDep, SettingsDep
from service.scenes import ENSEMBLE, accept, check_inputs, is_ensemble
from service.schemas import (EnsembleProgress, ForecastCreated, ForecastList, ForecastPublic, ForecastStatus,
                             MemberPublic)

router = APIRouter(prefix="/forecasts", tags=["forecasts"])
log = logging.getLogger("icedrift.api")

#: products up to this size are answered from memory; larger ones are streamed from the file
SMALL_PRODUCT_BYTES = 1 << 20
#: media types of every product, deterministic and ensemble
MEDIA_TYPES = sorted(set(PRODUCTS.values()) | set(ENSEMBLE_PRODUCTS.values()))


def scene_schemas() -> dict[str, dict]:
    """The scene's JSON schema as OpenAPI components (the request body of POST)."""
    schema = Scene.model_json_schema(ref_template="#/components/schemas/{model}")
    components = schema.pop("$defs", {})
    components["Scene"] = schema
    return components


def links(job: Job) -> dict[str, str]:
    """URLs of the status and of each product the scene asked for (all of them when the
    stored scene does not say, as for a schedule firing that failed before validation);
    an ensemble forecast's products are the ensemble products."""
    base = f"/v1/forecasts/{job.id}"
    if is_ensemble(job.scene):
        return {"self": base, **{product: f"{base}/{product}" for product in ENSEMBLE_PRODUCTS}}
    output = job.scene.get("output") if isinstance(job.scene, dict) else None
    wanted = output.get("products") if isinstance(output, dict) else None
    names = [p for p in PRODUCTS if wanted is None or p in wanted or (p in FIGURES and "report.html" in wanted)]
    return {"self": base, **{product: f"{base}/{product}" for product in names}}


def ensemble_progress(job: Job, rows: list | None) -> EnsembleProgress | None:
    """The per-member progress of an ensemble job (None for a deterministic one)."""
    if not is_ensemble(job.scene):
        return None
    table = job.scene.get(ENSEMBLE)
    rows = rows or []
    count = table.get("members") if isinstance(table, dict) and isinstance(table.get("members"), int) else len(rows)
    states = [MemberPublic.model_validate(row) for row in rows]
    return EnsembleProgress(members=count, done=sum(m.status == "done" for m in states),
                            running=sum(m.status == "running" for m in states),
                            failed=sum(m.status == "failed" for m in states), states=states)


def public(job: Job, member_rows: list | None = None) -> ForecastPublic:
    """The status object of ``job``; ``member_rows``: its service.db.EnsembleMember rows."""
    return ForecastPublic(id=job.id, status=job.status, progress=job.progress, error=job.error,
                          message=job.message, created=job.created, started=job.started, finished=job.finished,
                          name=job.scene_name, schedule=job.schedule, attempts=job.attempts,
                          ensemble=ensemble_progress(job, member_rows), links=links(job))


def public_with_members(sf, job: Job) -> ForecastPublic:
    rows = members.of_jobs(sf, [job.id]).get(job.id) if is_ensemble(job.scene) else None
    return public(job, rows)


def _job(sf, forecast_id: str) -> Job:
    try:
        return jobs.get(sf, forecast_id)
    except jobs.JobNotFound as exc:
        raise HTTPException(404, detail=str(exc)) from None


@router.post("", status_code=status.HTTP_202_ACCEPTED, response_model=ForecastCreated,
             responses={200: {"model": ForecastCreated, "description": "An identical forecast exists already."},
                        403: {"description": "An input path leaves the data directory."},
                        413: {"description": "The request is too large."},
                        422: {"description": "The scene is invalid, over a size limit, or its inputs cannot run "
                                              "it (a missing variable, forcing that does not cover the run); "
                                              "the detail names it."}},
             openapi_extra={"requestBody": {"required": True, "content": {"application/json": {
                 "schema": {"$ref": "#/components/schemas/Scene"}}}}})
def submit_forecast(scene: Annotated[dict[str, Any], Body(description="A scene, as in the scene file.")],
                    settings: SettingsDep, sf: SessionDep, pool: PoolDep) -> Response:
    """Queue a forecast. Its inputs are opened first, as the run's ingest does, so bad
    input is a 422 now rather than a failed forecast later. An identical scene (same
    canonical JSON and input digests) answers 200 with the existing forecast instead."""
    parsed, canonical, digest = accept(scene, settings)
    if not jobs.known(sf, digest):
        # a scene already queued, running or done was checked when it first came
        check_inputs(parsed)
    job, created = jobs.submit(sf, canonical, digest, canonical["name"])
    log.info("forecast %s", "queued" if created else "already known",
             extra={"forecast_id": job.id, "status": job.status, "event": "submit"})
    if created:
        pool.wake()
    body = ForecastCreated(id=job.id, status=job.status, links=links(job))
    return JSONResponse(body.model_dump(), status_code=202 if created else 200,
                        headers={"Location": f"/v1/forecasts/{job.id}"})


LIST_PARAMETERS = ("schedule", "status", "limit")


@router.get("", response_model=ForecastList, responses={422: {"description": "A bad or unknown query parameter."}})
def list_forecasts(request: Request, sf: SessionDep, settings: SettingsDep,
                   schedule: Annotated[str | None, Query(max_length=128)] = None,
                   status_: Annotated[ForecastStatus | None, Query(alias="status")] = None,
                   limit: Annotated[int | None, Query(ge=1, le=10_000)] = None) -> ForecastList:
    """The forecasts, newest first. An unknown query parameter is a 422: a misspelt filter
    (``?statu=failed``) would otherwise list every forecast as if it had matched."""
    unknown = sorted(set(request.query_params) - set(LIST_PARAMETERS))
    if unknown:
        raise HTTPException(422, detail=f"unknown query parameter {unknown[0]!r}; "
                                        f"GET /v1/forecasts takes {', '.join(LIST_PARAMETERS)}")
    found = jobs.list_jobs(sf, schedule, status_, min(limit or settings.list_limit, settings.list_limit))
    rows = members.of_jobs(sf, [j.id for j in found if is_ensemble(j.scene)])
    return ForecastList(data=[public(j, rows.get(j.id)) for j in found], count=len(found))


@router.get("/{forecast_id}", response_model=ForecastPublic, responses={404: {"description": "No such forecast."}})
def get_forecast(forecast_id: str, sf: SessionDep) -> ForecastPublic:
    """The status; an ensemble forecast's has each member's state under ``ensemble``."""
    return public_with_members(sf, _job(sf, forecast_id))


@router.delete("/{forecast_id}", response_model=ForecastPublic,
               responses={404: {"description": "No such forecast."},
                          409: {"description": "The forecast has finished already."}})
def cancel_forecast(forecast_id: str, sf: SessionDep, pool: PoolDep) -> ForecastPublic:
    """Cancel a queued or running forecast."""
    try:
        job = jobs.cancel(sf, forecast_id)
    except jobs.JobNotFound as exc:
        raise HTTPException(404, detail=str(exc)) from None
    except jobs.JobFinished as exc:
        raise HTTPException(409, detail=str(exc)) from None
    log.info("forecast cancelled", extra={"forecast_id": job.id, "status": job.status, "event": "cancel"})
    pool.wake()
    return public_with_members(sf, job)


@router.get("/{forecast_id}/platforms/{name}", responses={404: {"description": "No such forecast, report or platform."}})
def get_platform(forecast_id: str, name: str, sf: SessionDep, pool: PoolDep) -> dict:
    """One platform's entry of report.json (of ensemble_report.json for an ensemble)."""
    job = _job(sf, forecast_id)
    report_name = "ensemble_report.json" if is_ensemble(job.scene) else "report.json"
    report_path = pool.run_dir(job.id) / report_name
    if not report_path.is_file():
        raise HTTPException(404, detail=f"forecast '{job.id}' has no {report_name} yet (status {job.status})")
    report = json.loads(report_path.read_text())
    platforms = report.get("platforms", [])
    entries = platforms.values() if isinstance(platforms, dict) else platforms
    if isinstance(platforms, dict) and name in platforms:
        return platforms[name]
    for entry in entries:
        if isinstance(entry, dict) and entry.get("name") == name:
            return entry
    known = sorted(platforms) if isinstance(platforms, dict) else [e.get("name") for e in entries if isinstance(e, dict)]
    raise HTTPException(404, detail=f"platform '{name}' is not in this forecast; known: {known}")


@router.get("/{forecast_id}/{product}",
            responses={200: {"content": {t: {} for t in MEDIA_TYPES},
                             "description": "The product file."},
                       404: {"description": "No such forecast or product, or the product does not exist yet."}})
def get_product(forecast_id: str, product: str, sf: SessionDep, pool: PoolDep) -> Response:
    """A product file; 404 until the run has written it. An ensemble forecast has the
    ensemble products (ensemble_fields.nc, ensemble_report.json, ensemble.json)."""
    job = _job(sf, forecast_id)
    known = ENSEMBLE_PRODUCTS if is_ensemble(job.scene) else PRODUCTS
    if product not in known:
        kind = "an ensemble" if known is ENSEMBLE_PRODUCTS else "a deterministic"
        raise HTTPException(404, detail=f"unknown product '{product}' for {kind} forecast; known: {sorted(known)}")
    path = pool.run_dir(job.id) / product
    if not path.is_file():
        raise HTTPException(404, detail=f"product '{product}' of forecast '{job.id}' does not exist "
                                        f"(status {job.status})")
    if path.stat().st_size <= SMALL_PRODUCT_BYTES:
        # Read here, in the request's worker thread: one thread hop instead of one per file operation.
        return Response(path.read_bytes(), media_type=known[product],
                        headers={"Content-Disposition": f'attachment; filename="{product}"'})
    return FileResponse(path, media_type=known[product], filename=product)
