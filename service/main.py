"""The HTTP service: builds the app, adds middleware and includes the routers.

Shared resources (database engine, worker pool, scheduler) start in the lifespan
handler, never at import time.
"""
from __future__ import annotations

import logging
from contextlib import asynccontextmanager

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from sqlalchemy.engine import make_url

from forecast.errors import UserError
from service import logs
from service.db import init_db, make_engine
from service.deps import require_token
from service.metrics import Metrics
from service.middleware import BearerGate, RequestLog, RequestSizeLimit
from service.queue import WorkerPool
from service.routers import forecasts, health, pages, schedules
from service.scenes import PathEscape, public_message
from service.scheduler import Scheduler
from service.settings import Settings, get_settings

log = logging.getLogger("icedrift.service")


def _check_settings(settings: Settings) -> None:
    if not settings.data_dir.is_dir():
        raise UserError(f"ICEDRIFT_DATA_DIR: '{settings.data_dir}' is not a folder")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    _check_settings(settings)
    if settings.api_token is not None:
        logs.redact(settings.api_token.get_secret_value())
    url = make_url(settings.database_url)
    if url.password:
        logs.redact(url.password)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        settings.prepare()
        engine = make_engine(settings.database_url)
        app.state.sessionmaker = init_db(engine)
        app.state.pool = WorkerPool(settings, app.state.sessionmaker, app.state.metrics)
        app.state.scheduler = Scheduler(settings, app.state.sessionmaker, app.state.metrics, app.state.pool)
        app.state.metrics.bind(app.state.sessionmaker)
        app.state.pool.start()
        app.state.scheduler.start()
        log.info("service started", extra={"event": "start"})
        log.info("database %s, data %s, runs %s, %d worker(s)", url.render_as_string(hide_password=True),
                 settings.data_dir, settings.runs_dir, settings.max_workers)
        try:
            yield
        finally:
            app.state.scheduler.stop()
            app.state.pool.stop()
            engine.dispose()
            log.info("service stopped", extra={"event": "stop"})

    app = FastAPI(title="icedrift", summary="Sea-ice drift forecasts over HTTP.", lifespan=lifespan)
    app.state.settings = settings
    app.state.metrics = Metrics()

    auth = [Depends(require_token)]
    app.include_router(forecasts.router, prefix="/v1", dependencies=auth)
    app.include_router(schedules.router, prefix="/v1", dependencies=auth)
    app.include_router(health.router)
    app.include_router(pages.router)
    _add_error_handlers(app, settings)
    # outermost last: the request log sees every answer; the bearer gate answers 401 before
    # the size limit reads a body, and before routing
    app.add_middleware(RequestSizeLimit, max_bytes=settings.max_request_bytes)
    app.add_middleware(BearerGate, token=None if settings.api_token is None else settings.api_token.get_secret_value())
    app.add_middleware(RequestLog, metrics=app.state.metrics)

    def openapi():
        if app.openapi_schema is None:
            schema = get_openapi(title=app.title, version="1", summary=app.summary, routes=app.routes)
            schema.setdefault("components", {}).setdefault("schemas", {}).update(forecasts.scene_schemas())
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi
    return app


def _add_error_handlers(app: FastAPI, settings: Settings) -> None:
    @app.exception_handler(UserError)
    async def user_error(request: Request, exc: UserError):
        return JSONResponse({"detail": public_message(str(exc), settings.data_dir)}, status_code=422)

    @app.exception_handler(PathEscape)
    async def path_escape(request: Request, exc: PathEscape):
        return JSONResponse({"detail": public_message(str(exc), settings.data_dir)}, status_code=403)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError):
        problems = []
        for err in exc.errors():
            where = ".".join(str(p) for p in err.get("loc", ()) if p != "body")
            problems.append(f"{where or 'body'}: {err.get('msg')}")
        return JSONResponse({"detail": "; ".join(problems)[:2000]}, status_code=422)

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception):
        log.error("internal error on %s %s", request.method, request.url.path, exc_info=exc)
        return JSONResponse({"detail": "internal error; the service log has the details"}, status_code=500)


def load_settings() -> Settings:
    """The settings from the environment; a bad value is a UserError naming the variable
    (its value is not repeated: it may be a secret)."""
    try:
        return get_settings()
    except ValidationError as exc:
        problems = [f"ICEDRIFT_{str(err['loc'][0]).upper() if err['loc'] else 'SETTINGS'}: "
                    f"{err['msg'].removeprefix('Value error, ')}" for err in exc.errors()]
        raise UserError("; ".join(problems)) from None


def serve(host: str = "127.0.0.1", port: int = 8000) -> None:
    """Run the service with uvicorn (``icedrift serve``)."""
    import uvicorn

    settings = load_settings()
    logs.configure(settings.log_level)
    app = create_app(settings)
    open_state(settings)
    uvicorn.run(app, host=host, port=port, log_config=None, access_log=False)


def open_state(settings: Settings) -> None:
    """Make the state folders and open the job store once before the server starts, so
    that a folder that cannot be made or a database that cannot be opened stops
    ``icedrift serve`` with a message naming the variable, not a traceback from the
    server's start-up. The password of the URL is never shown."""
    from sqlalchemy.exc import SQLAlchemyError

    settings.prepare()
    url = make_url(settings.database_url)
    try:
        engine = make_engine(settings.database_url)
    except (SQLAlchemyError, ImportError) as exc:
        raise UserError(f"ICEDRIFT_DATABASE_URL: cannot use {url.render_as_string(hide_password=True)}: "
                        f"{_reason(exc, url.password)}") from None
    try:
        init_db(engine)
    except SQLAlchemyError as exc:
        raise UserError(f"ICEDRIFT_DATABASE_URL: cannot open the database "
                        f"{url.render_as_string(hide_password=True)}: {_reason(exc, url.password)}") from None
    finally:
        engine.dispose()


def _reason(exc: BaseException, password: str | None) -> str:
    """The driver's first line of ``exc`` (not SQLAlchemy's SQL and link), without the password."""
    lines = str(getattr(exc, "orig", None) or exc).strip().splitlines()
    text = lines[0] if lines else type(exc).__name__
    return text.replace(password, "***") if password else text
