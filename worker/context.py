"""Per-process worker state: settings, records, object store and a local cache.

Built lazily on first use, so importing the tasks module costs nothing and a
forked pool process opens its own database connections.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from dockanywhere.service import keys
from dockanywhere.service.ingest import IngestLimits
from dockanywhere.service.records import Records
from dockanywhere.service.settings import Settings, get_settings
from dockanywhere.service.storage import ObjectStore, open_store
from dockanywhere.service.uploads import extract_zarr_zip, extract_zip

_lock = threading.Lock()
_context: WorkerContext | None = None


PROGRESS_EVERY_S = 0.5


class JobCancelled(Exception):
    """The job was cancelled (or finished elsewhere) while this task worked on it."""


class DatasetGone(JobCancelled):
    """The dataset was deleted: work queued or redelivered for it stops, and its cache entry goes."""


def active_job(ctx: WorkerContext, job_id: str):
    """The job's record; JobCancelled when it does not exist or has ended."""
    job = ctx.records.get_job_any(job_id)
    if job is None:
        raise JobCancelled(f"job {job_id} does not exist")
    if job.is_terminal:
        raise JobCancelled(f"job {job_id} is {job.state}")
    return job


def claim(ctx: WorkerContext, job_id: str) -> None:
    """queued/running -> running (one more attempt); JobCancelled when the job stopped meanwhile."""
    if not ctx.records.mark_running(job_id):
        raise JobCancelled(f"job {job_id} is no longer active")


class Throttle:
    """Passes progress on at most every PROGRESS_EVERY_S; raises JobCancelled when the
    records say the job stopped (``report`` returned False). With a ``lease`` (a :class:`.steps.Lease`),
    a lost lease stops the step at once (``report`` sets the fraction its heartbeat carries)."""

    def __init__(self, report: Callable[[float, str], bool], job_id: str, lease=None) -> None:
        self.report, self.job_id, self.lease, self.last = report, job_id, lease, 0.0

    def __call__(self, fraction: float, stage: str) -> None:
        if self.lease is not None:
            self.lease.check()
        now = time.monotonic()
        if now - self.last < PROGRESS_EVERY_S and fraction < 1.0:
            return
        self.last = now
        if not self.report(fraction, stage):
            raise JobCancelled(f"job {self.job_id} stopped")


@dataclass
class WorkerContext:
    settings: Settings

    @cached_property
    def records(self) -> Records:
        return Records(self.settings.resolved_database_url())

    @cached_property
    def store(self) -> ObjectStore:
        return open_store(self.settings)

    @property
    def cache_dir(self) -> Path:
        d = self.settings.data_dir / "worker-cache"
        d.mkdir(parents=True, exist_ok=True)
        return d

    def scratch(self) -> tempfile.TemporaryDirectory:
        """A private temporary folder on the cache's disk (renames into the cache stay cheap)."""
        return tempfile.TemporaryDirectory(dir=self.cache_dir, prefix="scratch-")

    def cached(self, name: str, build: Callable[[Path], None]) -> Path:
        """The cache folder ``name``, built once: ``build(stage)`` fills a private folder that is
        then renamed into place whole, so concurrent tasks in several processes either find the
        complete folder or make their own (the first rename wins, the others are dropped)."""
        final = self.cache_dir / name
        if not final.exists():
            final.parent.mkdir(parents=True, exist_ok=True)
            with self.scratch() as tmp:
                stage = Path(tmp) / "stage"
                build(stage)
                with contextlib.suppress(OSError):
                    stage.rename(final)
        return final

    def download_zip(self, key: str, dest: Path, *, zarr_group: bool) -> Path:
        """Download the zip stored at ``key`` and unpack it at ``dest`` with the upload limits;
        ``zarr_group``: ``dest`` becomes the zarr group's root. Returns ``dest``."""
        limits = {"max_unzipped_bytes": self.settings.max_unzipped_bytes, "max_entries": self.settings.max_zip_entries}
        with self.scratch() as tmp:
            self.store.download_file(key, Path(tmp) / "a.zip")
            if not zarr_group:
                return extract_zip(Path(tmp) / "a.zip", dest, **limits)
            extract_zarr_zip(Path(tmp) / "a.zip", Path(tmp) / "x", **limits).rename(dest)
        return dest

    @property
    def dataset_limits(self) -> dict[str, Any]:
        """The upload's decoded-size bounds, as ``open_dataset`` takes them (the API validated under the same)."""
        return IngestLimits.from_settings(self.settings).open_limits()

    def source_dataset(self, dataset_id: str) -> tuple[Path, Path | None]:
        """The uploaded dataset's zarr folder and its description file (or None), cached locally.

        DatasetGone when its record was deleted (this worker's copy is removed first)."""
        if not self.records.dataset_exists(dataset_id):
            shutil.rmtree(self.cache_dir / "datasets" / dataset_id, ignore_errors=True)
            raise DatasetGone(f"dataset {dataset_id} was deleted")

        def build(stage: Path) -> None:
            stage.mkdir()
            self.download_zip(keys.dataset_zip(dataset_id), stage / "source.zarr", zarr_group=True)
            if self.store.exists(keys.dataset_describe(dataset_id)):
                self.store.download_file(keys.dataset_describe(dataset_id), stage / "describe.yaml")

        final = self.cached(f"datasets/{dataset_id}", build)
        desc = final / "describe.yaml"
        return final / "source.zarr", desc if desc.exists() else None


def get_context() -> WorkerContext:
    """This process's context (settings read from the environment once)."""
    global _context
    with _lock:
        if _context is None:
            _context = WorkerContext(get_settings())
        return _context
