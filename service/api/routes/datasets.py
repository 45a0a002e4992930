"""``/v1/datasets``: upload (validated in a child process, see ``service/ingest.py``) and read back."""

from __future__ import annotations

import io
import logging
import tempfile
from pathlib import Path, PurePath
from typing import Annotated, cast

from fastapi import APIRouter, File, Form, HTTPException, Query, Response, UploadFile, status
from fastapi.concurrency import run_in_threadpool

from ... import keys
from ...formats import UploadFormat
from ...ingest import (
    DESCRIBE_FILE,
    METADATA_FILE,
    UPLOAD_FILE,
    ZIP_NAME,
    IngestLimits,
    IngestRefused,
    IngestRequest,
    validate_upload,
)
from ...queue import TASK_INSPECT
from ...records import DatasetRecord, new_id
from ...records.store import MAX_OFFSET
from ...schemas.datasets import DatasetList, DatasetPublic, DatasetSummary, InspectState
from ...schemas.errors import COMMON, error
from ..deps import AppState, OwnerDep, StateDep
from ..limits import upload_over_limit

log = logging.getLogger(__name__)
router = APIRouter(prefix="/v1/datasets", tags=["datasets"], responses=COMMON)
COPY_CHUNK = 1 << 20
MAX_DESCRIBE_BYTES = 1 << 20


def to_public(rec: DatasetRecord) -> DatasetPublic:
    return DatasetPublic(
        id=rec.id,
        name=rec.name,
        created_at=rec.created_at,
        size_bytes=rec.size_bytes,
        summary=DatasetSummary.model_validate(rec.summary),
        inspect_state=cast(InspectState, rec.inspect_state),
        inspect=rec.inspect,
    )


def _unprocessable(msg: str) -> HTTPException:
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, msg)


def _copy_limited(src, dst: Path, limit: int) -> int:
    """Copy an upload to disk in chunks; 413 past ``limit`` bytes."""
    n = 0
    with open(dst, "wb") as out:
        while chunk := src.read(COPY_CHUNK):
            n += len(chunk)
            if n > limit:
                raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, upload_over_limit(limit))
            out.write(chunk)
    return n


def _upload_name(upload: UploadFile) -> str:
    return PurePath((upload.filename or "dataset.zip").replace("\\", "/")).name[:255] or "dataset.zip"


def _ingest(
    state: AppState,
    owner: str,
    upload: UploadFile,
    describe: bytes | None,
    fmt: str = "zarr",
    metadata: UploadFile | None = None,
) -> DatasetRecord:
    """Copy the upload to a private folder, validate it in the child process, store what it accepted."""
    s = state.settings
    scratch = s.data_dir / "tmp"
    scratch.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=scratch, prefix="upload-") as folder:
        tmp = Path(folder)
        _copy_limited(upload.file, tmp / UPLOAD_FILE, s.max_upload_bytes)
        if metadata is not None:
            _copy_limited(metadata.file, tmp / METADATA_FILE, MAX_DESCRIBE_BYTES)
        if describe is not None:
            (tmp / DESCRIBE_FILE).write_bytes(describe)
        request = IngestRequest(
            folder=str(tmp),
            fmt=fmt,
            upload_name=_upload_name(upload),
            has_describe=describe is not None,
            has_metadata=metadata is not None,
            limits=IngestLimits.from_settings(s),
        )
        try:
            summary = validate_upload(request, max_memory_bytes=s.ingest_max_memory_bytes, timeout_s=s.ingest_timeout_s)
        except IngestRefused as e:
            raise _unprocessable(str(e)) from None
        size = (tmp / ZIP_NAME).stat().st_size
        dataset_id = new_id()
        state.store.put_file(keys.dataset_zip(dataset_id), tmp / ZIP_NAME)
        if describe is not None:
            state.store.put_stream(keys.dataset_describe(dataset_id), io.BytesIO(describe))
    return state.records.create_dataset(
        owner, _upload_name(upload), keys.dataset_zip(dataset_id), size, summary, dataset_id=dataset_id
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=DatasetPublic,
    responses={
        413: error("upload over the size limit"),
        422: error("not a zip, an unsafe zip, or not a valid dataset (names the key)"),
    },
)
async def upload_dataset(
    state: StateDep,
    owner: OwnerDep,
    file: Annotated[UploadFile, File(description="a zip of a .zarr directory (contract v1, or described)")],
    describe: Annotated[UploadFile | None, File(description="the YAML `dockanywhere augment --describe` takes")] = None,
    format: Annotated[
        UploadFormat,
        Form(
            description=(
                "zarr: `file` is a zipped .zarr; maniskill / robomimic: `file` is the HDF5 file to import as "
                "`dockanywhere import` does, stored as the zarr it becomes"
            )
        ),
    ] = "zarr",
    metadata: Annotated[UploadFile | None, File(description="maniskill: the trajectory's .json")] = None,
) -> DatasetPublic:
    """Upload a source dataset (or a ManiSkill / robomimic file to import); it is validated before it is stored."""
    desc = await describe.read(MAX_DESCRIBE_BYTES + 1) if describe is not None else None
    if desc is not None and len(desc) > MAX_DESCRIBE_BYTES:
        raise _unprocessable(f"describe: over {MAX_DESCRIBE_BYTES} bytes (a description is a short YAML file)")
    rec = await run_in_threadpool(_ingest, state, owner, file, desc, format, metadata)
    try:
        state.dispatcher.send(TASK_INSPECT, rec.id)
    except Exception as e:  # the record stands; inspection waits for the broker
        log.warning("dataset %s: could not queue inspection: %s", rec.id, e)
    return to_public(rec)


@router.get("", response_model=DatasetList)
def list_datasets(
    state: StateDep,
    owner: OwnerDep,
    limit: Annotated[int, Query(ge=1, le=100)] = 50,
    offset: Annotated[int, Query(ge=0, le=MAX_OFFSET)] = 0,
) -> DatasetList:
    items, total = state.records.list_datasets(owner, limit=limit, offset=offset)
    return DatasetList(items=[to_public(r) for r in items], total=total, limit=limit, offset=offset)


@router.get("/{dataset_id}", response_model=DatasetPublic, responses={404: error("no such dataset")})
def get_dataset(dataset_id: str, state: StateDep, owner: OwnerDep) -> DatasetPublic:
    """What ``dockanywhere inspect`` shows; ``inspect`` fills in once a worker has parsed it."""
    rec = state.records.get_dataset(owner, dataset_id)
    if rec is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"dataset {dataset_id} not found")
    return to_public(rec)


@router.delete(
    "/{dataset_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    responses={404: error("no such dataset"), 409: error("a queued or running job uses the dataset")},
)
def delete_dataset(dataset_id: str, state: StateDep, owner: OwnerDep) -> Response:
    """Delete an uploaded dataset and its stored files (jobs made from it keep their artifacts)."""
    if state.records.get_dataset(owner, dataset_id) is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, f"dataset {dataset_id} not found")
    users = [j.id for j in state.records.active_jobs(owner) if j.params.get("dataset_id") == dataset_id]
    if users:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            f"dataset {dataset_id} is used by job {users[0]}, which is queued or running: cancel it first",
        )
    state.store.delete_prefix(keys.dataset_prefix(dataset_id))
    state.records.delete_dataset(owner, dataset_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
