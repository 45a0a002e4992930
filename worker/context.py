"""Per-process worker state: settings, records, object store and a local cache.

Built lazily on first use, so importing the tasks module costs nothing and a
forked pool process opens its own database connections.
"""

from __future__ import annotations

import shutil
import tempfile
import threading
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

from dockanywhere.service import keys
from dockanywhere.service.records import Records
from dockanywhere.service.settings import Settings, get_settings
from dockanywhere.service.storage import ObjectStore, open_store
from dockanywhere.service.uploads import extract_zarr_zip

_lock = threading.Lock()
_context: WorkerContext | None = None


class JobCancelled(Exception):
    """The job was cancelled (or finished elsewhere) while this task worked on it."""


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

    def source_dataset(self, dataset_id: str) -> tuple[Path, Path | None]:
        """The uploaded dataset's zarr folder and its description file (or None), cached locally.

        Downloaded and extracted under a temporary name, then renamed: concurrent
        tasks in several processes either find the complete folder or make their own.
        """
        final = self.cache_dir / "datasets" / dataset_id
        if not (final / "ready").exists():
            final.parent.mkdir(parents=True, exist_ok=True)
            with self.scratch() as tmp:
                tmp = Path(tmp)
                self.store.download_file(keys.dataset_zip(dataset_id), tmp / "source.zip")
                stage = tmp / "stage"
                stage.mkdir()
                root = extract_zarr_zip(tmp / "source.zip", stage / "x", max_entries=self.settings.max_zip_entries,
                                        max_unzipped_bytes=self.settings.max_unzipped_bytes)
                root.rename(stage / "source.zarr")
                if self.store.exists(keys.dataset_describe(dataset_id)):
                    self.store.download_file(keys.dataset_describe(dataset_id), stage / "describe.yaml")
                (stage / "ready").write_text("ok")
                try:
                    stage.rename(final)
                except OSError:  # another process finished first: use theirs
                    shutil.rmtree(stage, ignore_errors=True)
        desc = final / "describe.yaml"
        return final / "source.zarr", desc if desc.exists() else None


def get_context() -> WorkerContext:
    """This process's context (settings read from the environment once)."""
    global _context
    with _lock:
        if _context is None:
            _context = WorkerContext(get_settings())
        return _context
