"""Where each object lives in the store (one place, used by the API and the workers)."""

from __future__ import annotations

import re

from .vocabulary import JobKind

ZIP, JSON, PNG, HTML = "application/zip", "application/json", "image/png", "text/html"
# The artifact catalogue: every file a job publishes, its name and media type.
ARTIFACT_DATASET = "dataset.zarr.zip"
ARTIFACT_REPORT = "report.json"
ARTIFACT_DOCK_MAP = "dock_map.png"
ARTIFACT_LEROBOT = "lerobot.zip"  # with options.export "lerobot"
ARTIFACT_CHECKPOINT = "checkpoint.zip"
ARTIFACT_LOSS = "loss.png"
ARTIFACT_TENSORBOARD = "tensorboard.zip"  # the run's TensorBoard event files
ARTIFACT_RUN = "run.json"
ARTIFACT_RESULTS = "results.json"
MEDIA_TYPES = {
    ARTIFACT_DATASET: ZIP,
    ARTIFACT_REPORT: JSON,
    ARTIFACT_DOCK_MAP: PNG,
    ARTIFACT_LEROBOT: ZIP,
    ARTIFACT_CHECKPOINT: ZIP,
    ARTIFACT_LOSS: PNG,
    ARTIFACT_TENSORBOARD: ZIP,
    ARTIFACT_RUN: JSON,
    ARTIFACT_RESULTS: JSON,
}
OCTET_STREAM = "application/octet-stream"
# Each kind's artifacts in upload order: the last one is written last, so its presence means the set is complete.
AUGMENT_ARTIFACTS = (ARTIFACT_DATASET, ARTIFACT_DOCK_MAP, ARTIFACT_REPORT)
TRAIN_ARTIFACTS = (ARTIFACT_CHECKPOINT, ARTIFACT_LOSS, ARTIFACT_TENSORBOARD, ARTIFACT_RUN)
EVALUATE_ARTIFACTS = (ARTIFACT_RESULTS,)
ARTIFACTS = {JobKind.AUGMENT: AUGMENT_ARTIFACTS, JobKind.TRAIN: TRAIN_ARTIFACTS, JobKind.EVALUATE: EVALUATE_ARTIFACTS}
_VIEWER_NAME = re.compile(r"viewer/episode_(0|[1-9][0-9]{0,8})\.html")

# Episode viewers (one self-contained HTML page each) live under this artifact folder.
VIEWER_DIR = "viewer/"
# an evaluate job's viewer of its first rollout
VIEWER_ROLLOUT = f"{VIEWER_DIR}rollout.html"


def viewer_artifact(episode: int) -> str:
    """Artifact name of an augment job's viewer of output episode ``episode``."""
    return f"{VIEWER_DIR}episode_{episode}.html"


def viewer_episode(name: str) -> int | None:
    """The episode an artifact name ``viewer/episode_<i>.html`` views, or None for any other name."""
    m = _VIEWER_NAME.fullmatch(name)
    return int(m.group(1)) if m else None


def media_type(name: str) -> str:
    """Content type of an artifact by name."""
    if name in MEDIA_TYPES:
        return MEDIA_TYPES[name]
    return HTML if name.endswith(".html") else OCTET_STREAM


def dataset_zip(dataset_id: str) -> str:
    return f"{dataset_prefix(dataset_id)}source.zarr.zip"


def dataset_describe(dataset_id: str) -> str:
    return f"{dataset_prefix(dataset_id)}describe.yaml"


def dataset_prefix(dataset_id: str) -> str:
    return f"datasets/{dataset_id}/"


def job_prefix(job_id: str) -> str:
    return f"jobs/{job_id}/"


def parts_prefix(job_id: str) -> str:
    return f"{job_prefix(job_id)}parts/"


def part_dataset(job_id: str, part: int) -> str:
    return f"{parts_prefix(job_id)}{part:05d}.zarr.zip"


def part_report(job_id: str, part: int) -> str:
    return f"{parts_prefix(job_id)}{part:05d}.report.json"


def artifacts_prefix(job_id: str) -> str:
    return f"{job_prefix(job_id)}artifacts/"


def artifact(job_id: str, name: str) -> str:
    return f"{artifacts_prefix(job_id)}{name}"
