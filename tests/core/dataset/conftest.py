"""Shared fixtures for the dataset I/O tests (real DemoGen sample data, read-only)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from dataset_paths import source


@pytest.fixture
def mug_copy(tmp_path: Path) -> Path:
    """A writable copy of mug.zarr (the shared original stays untouched)."""
    dst = tmp_path / "mug.zarr"
    shutil.copytree(source("mug"), dst)
    for p in [dst, *dst.rglob("*")]:
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dst
