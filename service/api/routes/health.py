"""``/healthz`` (the process answers) and ``/readyz`` (broker, store and records reachable, and the
worker ``dockanywhere serve`` started beside the API has loaded)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from ..deps import StateDep

router = APIRouter(tags=["health"])


@router.get("/healthz")
def healthz() -> dict:
    return {"status": "ok"}


def _checks(state) -> dict[str, str]:
    out = {}
    for name, probe in (("broker", state.dispatcher.ping), ("store", state.store.ping),
                        ("records", state.records.ping)):
        try:
            probe()
            out[name] = "ok"
        except Exception as e:
            out[name] = f"unreachable: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    ready_file = state.settings.worker_ready_file
    if ready_file is not None:
        # Only the embedded worker is this API's to wait for; remote workers scale on their own.
        out["worker"] = "ok" if ready_file.exists() else "starting"
    return out


NOT_READY = {503: {"description": "a dependency is unreachable or the embedded worker is starting"}}


@router.get("/readyz", responses=NOT_READY)
async def readyz(state: StateDep) -> JSONResponse:
    checks = await run_in_threadpool(_checks, state)
    ok = all(v == "ok" for v in checks.values())
    return JSONResponse({"status": "ready" if ok else "not ready", "checks": checks}, status_code=200 if ok else 503)
