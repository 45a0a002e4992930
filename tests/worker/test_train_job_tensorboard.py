"""A train job publishes its run's TensorBoard event files as ``tensorboard.zip``, read back with
TensorBoard's own reader (a real worker context, local store and records; the DemoGen mug as data)."""

from __future__ import annotations

import zipfile
from pathlib import Path

from dockanywhere.core.dataset import copy_dataset, open_dataset
from dockanywhere.core.training.scalars import SCALAR_TAGS, TENSORBOARD_DIR
from dockanywhere.service import keys
from dockanywhere.service.settings import Settings
from dockanywhere.service.uploads import zip_directory
from dockanywhere.worker.context import WorkerContext
from dockanywhere.worker.jobs import train as train_job
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

ROOT = Path(__file__).resolve().parents[2]
MUG, MUG_SPEC = ROOT / "data" / "demogen" / "mug.zarr", ROOT / "tests" / "data" / "demogen" / "mug.yaml"


def test_train_job_uploads_the_event_files(tmp_path: Path) -> None:
    ctx = WorkerContext(Settings(data_dir=tmp_path / "data"))
    copy_dataset(open_dataset(MUG, MUG_SPEC), tmp_path / "mug.zarr")
    augment = ctx.records.create_job("o", "augment", {}, parts_total=1)  # stands for the job whose output it is
    zip_directory(tmp_path / "mug.zarr", tmp_path / "mug.zip")
    ctx.store.put_file(keys.artifact(augment.id, keys.ARTIFACT_DATASET), tmp_path / "mug.zip")
    params = {"augment_job_id": augment.id, "preset": "simple_dp3", "epochs": 1, "batch_size": 64}
    job = ctx.records.create_job("o", "train", params | {"seed": 0, "num_points": 32}, parts_total=1)
    result = train_job.run(ctx, job.id)
    assert result["artifacts"] == list(keys.TRAIN_ARTIFACTS) and keys.ARTIFACT_TENSORBOARD in result["artifacts"]
    ctx.store.download_file(keys.artifact(job.id, keys.ARTIFACT_TENSORBOARD), tmp_path / "tb.zip")
    with zipfile.ZipFile(tmp_path / "tb.zip") as z:
        names = [n for n in z.namelist() if not n.endswith("/")]
        z.extractall(tmp_path / "tb")
    assert names and all(n.startswith(f"{TENSORBOARD_DIR}/events.out.tfevents.") for n in names), names
    acc = EventAccumulator(str(tmp_path / "tb" / TENSORBOARD_DIR))
    acc.Reload()
    assert set(acc.Tags()["scalars"]) == set(SCALAR_TAGS) - {"epoch/val_loss"}  # no validation split
    assert acc.Scalars("train/loss")[-1].step == result["steps"]
