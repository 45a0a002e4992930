"""``/``: a status page for people (jobs, progress bars, a job's report and dock map)."""

from __future__ import annotations

from importlib.resources import files

from fastapi import APIRouter
from fastapi.responses import HTMLResponse

router = APIRouter(include_in_schema=False)


@router.get("/", response_class=HTMLResponse)
def status_page() -> HTMLResponse:
    # The page holds no data: its script calls the API with the token the user gives it.
    return HTMLResponse(files("dockanywhere.service").joinpath("static/index.html").read_text())
