"""The FastAPI application: ``create_app(settings)``; ``uvicorn dockanywhere.service.main:app``."""

from __future__ import annotations

import gc
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

from . import __version__
from .api import outages
from .api.deps import AppState
from .api.limits import BodySizeLimit, HeaderLimits
from .api.routes import datasets, health, jobs, pages
from .queue import Dispatcher
from .reaper import Reaper
from .records import Records
from .settings import Settings, get_settings
from .storage import open_store

log = logging.getLogger(__name__)
MULTIPART_OVERHEAD = 1 << 20  # room for the form framing and the describe file beside the zip


def redeliver(state: AppState) -> int:
    """Queue again the jobs accepted but never started: their messages may be lost (a broker restart)."""
    n = 0
    for job in state.records.jobs_to_redeliver(older_than_s=0):
        if not state.enqueue(job):
            break
        n += 1
    if n:
        log.info("re-queued %d job(s) accepted before this start", n)
    return n


def _one_line(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors()[:3]:
        where = ".".join(str(x) for x in err.get("loc", ()) if x != "body") or "body"
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts)


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        state = AppState(
            settings=settings,
            records=Records(settings.resolved_database_url()),
            store=open_store(settings),
            dispatcher=Dispatcher(settings),
        )
        app.state.dockanywhere = state
        redeliver(state)
        reaper = Reaper(state).start()
        # Everything imported so far lives forever: keep it out of the collector, whose full
        # passes over that heap otherwise stall every request for ~140 ms (measured).
        gc.collect()
        gc.freeze()
        yield
        reaper.stop()
        state.records.dispose()

    app = FastAPI(
        title="DockAnywhere",
        version=__version__,
        lifespan=lifespan,
        description=(
            "Upload demonstrations recorded at one docking point, ask for new docking points, poll the job and "
            "download a DP3-compatible dataset of physically consistent demonstrations from those docks."
        ),
    )
    app.add_middleware(
        BodySizeLimit, max_bytes=settings.max_upload_bytes + MULTIPART_OVERHEAD, quoted_limit=settings.max_upload_bytes
    )
    app.add_middleware(HeaderLimits, max_bytes=settings.max_header_bytes)  # added last: runs first

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(
            {"detail": _one_line(exc), "errors": jsonable(list(exc.errors()))},
            status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        )

    outages.install(app)
    for router in (health.router, datasets.router, jobs.router, pages.router):
        app.include_router(router)
    return app


def jsonable(errors: list[dict]) -> list[dict]:
    """Validation errors as loc / msg / type only: the raw input may not be JSON (NaN, bytes)
    and ``ctx`` holds Python objects."""
    return [{k: e[k] for k in ("loc", "msg", "type") if k in e} for e in errors]


def __getattr__(name: str):
    # ``uvicorn dockanywhere.service.main:app`` builds the app from the environment on first access.
    if name == "app":
        return create_app()
    raise AttributeError(name)
