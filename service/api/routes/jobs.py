"""``/v1/jobs``: queue augment jobs, follow them, cancel them, download their artifacts."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, status
from fastapi.responses import JSONResponse, RedirectResponse, Response, StreamingResponse

from ... import keys
from ...queue import TASK_VIEWER
from ...records import JobRecord
from ...records.store import MAX_OFFSET
from ...schemas.errors import COMMON, Responses, error
from ...schemas.jobs import (
    ArtifactList,
    ArtifactPublic,
    AugmentJobCreate,
    AugmentJobResult,
    EvaluateJobCreate,
    JobAccepted,
    JobList,
    JobPublic,
    TrainJobCreate,
)
from ...vocabulary import JobKind, JobState
from ..deps import AppState, OwnerDep, StateDep

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=COMMON)
STREAM_CHUNK = 1 << 20
_ARTIFACT_TYPES = sorted({*keys.MEDIA_TYPES.values(), keys.HTML, keys.OCTET_STREAM})
VIEWER_RETRY_AFTER_S = 2
NOT_FOUND: Responses = {404: error("no such job (or another token's)")}


def to_public(job: JobRecord) -> JobPublic:
    return JobPublic(
        id=job.id,
        kind=JobKind(job.kind),
        state=JobState(job.state),
        progress=job.progress,
        stage=job.stage,
        error=job.error,
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
        params=job.params,
        result=job.result,
    )


def _job(state: AppState, owner: str, job_id: str) -> JobRecord:
    job = state.records.get_job(owner, job_id)
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"job {job_id} not found")
    return job


QUOTA: Responses = {429: error("over a per-token quota: jobs at once, or outputs per request")}


@router.post(
    "/augment",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobAccepted,
    responses=QUOTA | {404: error("no such dataset")},
)
def create_augment_job(body: AugmentJobCreate, state: StateDep, owner: OwnerDep) -> JobAccepted:
    """Augment a dataset to explicit or sampled docks; poll ``GET /v1/jobs/{id}``."""
    ds = state.records.get_dataset(owner, body.dataset_id)
    if ds is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"dataset {body.dataset_id} not found")
    n = ds.summary["episodes"]
    bad = [e for e in body.episodes or [] if e >= n]
    if bad:
        raise _unprocessable(f"episodes: {bad[0]} is out of range (the dataset has {n} episodes)")
    _check_validation(body, ds.summary)
    parts = len(body.episodes) if body.episodes else n
    outputs = parts * (body.sample.count if body.sample is not None else len(body.docks))
    if outputs > state.settings.max_outputs_per_request:
        raise _too_many(
            f"this request asks for {outputs} output episodes ({parts} source episodes x "
            f"{outputs // parts} docks); the limit per request is {state.settings.max_outputs_per_request}"
        )
    return _accept(state, owner, JobKind.AUGMENT, {"dataset_id": ds.id, "request": body.request_json()}, parts)


@router.post(
    "/train",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobAccepted,
    responses=QUOTA | {404: error("no such dataset or augment job"), 409: error("the augment job has not succeeded")},
)
def create_train_job(body: TrainJobCreate, state: StateDep, owner: OwnerDep) -> JobAccepted:
    """Train DP3 on a dataset (queue ``train``); the checkpoint is an artifact of the job."""
    if body.dataset_id is not None and state.records.get_dataset(owner, body.dataset_id) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"dataset {body.dataset_id} not found")
    if body.augment_job_id is not None:
        _succeeded(state, owner, body.augment_job_id, JobKind.AUGMENT)
    summary = _training_summary(state, owner, body.model_dump())
    n = (summary or {}).get("points_per_frame")
    if body.num_points is not None and n is not None and body.num_points > n:
        raise _unprocessable(f"num_points: {body.num_points} is over the dataset's {n} points per frame")
    return _accept(state, owner, JobKind.TRAIN, body.model_dump(mode="json"))


@router.post(
    "/evaluate",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobAccepted,
    responses=QUOTA | {404: error("no such train job"), 409: error("the train job has not succeeded")},
)
def create_evaluate_job(body: EvaluateJobCreate, state: StateDep, owner: OwnerDep) -> JobAccepted:
    """Evaluate a train job's checkpoint in ManiSkill (queue ``sim``); ``results.json`` is its success table."""
    trained = _succeeded(state, owner, body.checkpoint_job_id, JobKind.TRAIN)
    summary = _training_summary(state, owner, trained.params)
    if summary is not None and summary.get("recorded_in_simulator") is False:
        raise _unprocessable(
            f"checkpoint_job_id: job {trained.id} trained on data not recorded in the simulator "
            "(no meta/env_seed); evaluate a policy trained on `dockanywhere sim record` data"
        )
    return _accept(state, owner, JobKind.EVALUATE, body.model_dump(mode="json"))


def _unprocessable(msg: str) -> HTTPException:
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, msg)


def _check_validation(body: AugmentJobCreate, summary: dict) -> None:
    """``validate: sim`` needs a dataset recorded in the simulator, and a task to replay in."""
    if body.options.validate_mode is None or "recorded_in_simulator" not in summary:
        return  # datasets uploaded before the summary said so are checked by the worker
    if not summary["recorded_in_simulator"]:
        raise _unprocessable(
            "options.validate: 'sim' replays datasets recorded in the simulator (with "
            "meta/env_seed); this dataset was not"
        )
    if body.options.sim_task is None and summary.get("sim_task") is None:
        raise _unprocessable("options.sim_task: the dataset does not say which task it was recorded in; give one")


def _training_summary(state: AppState, owner: str, params: dict) -> dict | None:
    """The summary of the uploaded dataset a train job (its ``params``) learns from, directly or through
    the augment job that augmented it; None when that record is gone."""
    dataset_id = params.get("dataset_id")
    if dataset_id is None and params.get("augment_job_id"):
        augment = state.records.get_job(owner, params["augment_job_id"])
        dataset_id = augment.params.get("dataset_id") if augment else None
    ds = state.records.get_dataset(owner, dataset_id) if dataset_id else None
    return ds.summary if ds else None


def _succeeded(state: AppState, owner: str, job_id: str, kind: str) -> JobRecord:
    """The caller's job ``job_id``, which must be a succeeded ``kind`` job (404 / 409 otherwise)."""
    source = _job(state, owner, job_id)
    if source.kind != kind or source.state != JobState.SUCCEEDED:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            f"job {source.id} is a {source.state} {source.kind} job; this needs a succeeded {kind} job",
        )
    return source


def _too_many(msg: str) -> HTTPException:
    return HTTPException(status.HTTP_429_TOO_MANY_REQUESTS, msg)


def _accept(state: AppState, owner: str, kind: str, params: dict, parts: int = 1) -> JobAccepted:
    limit = state.settings.max_active_jobs_per_token
    if state.records.count_active_jobs(owner) >= limit:
        raise _too_many(
            f"this token has {limit} jobs queued or running, its limit; wait for one to finish or cancel one"
        )
    job = state.records.create_job(owner, kind, params, parts_total=parts)
    state.enqueue(job)
    return JobAccepted(id=job.id, state=JobState(job.state))


@router.get("", response_model=JobList)
def list_jobs(
    state: StateDep,
    owner: OwnerDep,
    job_state: Annotated[JobState | None, Query(alias="state")] = None,
    limit: Annotated[int, Query(ge=1, le=100)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> JobList:
    """The caller's jobs, newest first."""
    items, total = state.records.list_jobs(owner, state=job_state, limit=limit, offset=offset)
    return JobList(items=[to_public(j) for j in items], total=total, limit=limit, offset=offset)


@router.get("/{job_id}", response_model=JobPublic, responses=NOT_FOUND)
async def get_job(job_id: str, state: StateDep, owner: OwnerDep) -> JobPublic:
    # The hot path of every polling client: one indexed row read (well under a millisecond), cheaper
    # on the event loop than a hop to the thread pool and back.
    return to_public(_job(state, owner, job_id))


@router.delete(
    "/{job_id}", response_model=JobPublic, responses=NOT_FOUND | {409: error("the job has already finished")}
)
def cancel_job(job_id: str, state: StateDep, owner: OwnerDep) -> JobPublic:
    """Cancel a queued or running job; its workers stop at their next progress report."""
    job = _job(state, owner, job_id)
    after = state.records.cancel(owner, job_id) if job.is_active else None
    if after is None or after.state != JobState.CANCELLED:
        now = after or job
        raise HTTPException(status.HTTP_409_CONFLICT, f"job {job_id} is already {now.state}")
    # a part a worker uploads after this is removed by that worker when it sees the job stopped
    state.store.delete_prefix(keys.parts_prefix(job_id))
    return to_public(after)


@router.delete(
    "/{job_id}/artifacts",
    status_code=status.HTTP_204_NO_CONTENT,
    responses=NOT_FOUND | {409: error("the job is still queued or running: cancel it first")},
)
def delete_artifacts(job_id: str, state: StateDep, owner: OwnerDep) -> Response:
    """Delete a finished job's artifacts (the job's record stays, with its result)."""
    job = _job(state, owner, job_id)
    if job.is_active:
        raise HTTPException(status.HTTP_409_CONFLICT, f"job {job_id} is {job.state}: cancel it first")
    state.store.delete_prefix(keys.job_prefix(job_id))
    return Response(status_code=status.HTTP_204_NO_CONTENT)


def _artifact_names(state: AppState, job: JobRecord) -> list[str]:
    if job.state != JobState.SUCCEEDED:
        return []
    prefix = keys.artifacts_prefix(job.id)
    return [k[len(prefix) :] for k in state.store.list(prefix)]


@router.get("/{job_id}/artifacts", response_model=ArtifactList, responses=NOT_FOUND)
def list_artifacts(job_id: str, state: StateDep, owner: OwnerDep) -> ArtifactList:
    """The job's artifacts (empty until it succeeded)."""
    job = _job(state, owner, job_id)
    items = [
        ArtifactPublic(
            name=n,
            size_bytes=state.store.size(keys.artifact(job.id, n)),
            media_type=keys.media_type(n),
            href=f"/v1/jobs/{job.id}/artifacts/{n}",
        )
        for n in _artifact_names(state, job)
    ]
    return ArtifactList(items=items)


def _viewer_on_demand(state: AppState, job: JobRecord, name: str) -> JSONResponse | None:
    """202 after queueing the worker step that makes an augment job's missing episode viewer; None
    when ``name`` is not a viewer this job can have."""
    episode = keys.viewer_episode(name)
    if episode is None or job.kind != JobKind.AUGMENT or job.state != JobState.SUCCEEDED or job.result is None:
        return None
    n = AugmentJobResult.model_validate(job.result).episodes
    if episode >= n:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"job {job.id} has {n} episodes, no episode {episode}")
    try:
        if state.viewer_requests.first((job.id, episode)):
            state.dispatcher.send(TASK_VIEWER, job.id, episode)
    except Exception as e:
        state.viewer_requests.forget((job.id, episode))
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, f"broker unreachable: {e}") from None
    return JSONResponse(
        {"detail": f"{name} is being made; ask again shortly"},
        status_code=status.HTTP_202_ACCEPTED,
        headers={"Retry-After": str(VIEWER_RETRY_AFTER_S)},
    )


@router.get(
    "/{job_id}/artifacts/{name:path}",
    response_class=StreamingResponse,
    responses=NOT_FOUND
    | {
        200: {
            "content": {
                t: {"schema": {"type": "object"} if t == "application/json" else {"type": "string", "format": "binary"}}
                for t in _ARTIFACT_TYPES
            },
            "description": "the artifact, streamed with Content-Length",
        },
        202: {
            "description": "an augment job's episode viewer (viewer/episode_<i>.html) that did not exist is being "
            "made; ask again after Retry-After seconds"
        },
        307: {"description": "redirect to a presigned URL (S3 stores)"},
    },
)
def get_artifact(job_id: str, name: str, state: StateDep, owner: OwnerDep):
    """Download an artifact: streamed with Content-Length, or a presigned-URL redirect on S3."""
    job = _job(state, owner, job_id)
    if name not in _artifact_names(state, job):
        queued = _viewer_on_demand(state, job, name)
        if queued is not None:
            return queued
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"job {job_id} has no artifact {name!r}")
    key = keys.artifact(job.id, name)
    url = state.store.presigned_url(key, state.settings.presign_expiry_s, filename=name)
    if url is not None:
        return RedirectResponse(url, status_code=status.HTTP_307_TEMPORARY_REDIRECT)
    size = state.store.size(key)
    stream = state.store.open_read(key)

    def chunks():
        with stream:
            while chunk := stream.read(STREAM_CHUNK):
                yield chunk

    return StreamingResponse(
        chunks(),
        media_type=keys.media_type(name),
        headers={"Content-Length": str(size), "Content-Disposition": f'attachment; filename="{name}"'},
    )
