"""The object store interface shared by the local-folder and S3 backends, its errors and key rules.

Keys are '/'-separated relative paths such as `datasets/<id>/source.zip`. Prefix operations (`list`,
`delete_prefix`) use plain string-prefix semantics, as S3 does: pass a trailing '/' to mean "this folder".
"""

from __future__ import annotations

import abc
from pathlib import Path
from typing import BinaryIO


class StorageError(Exception):
    """An object store operation failed (base of all storage errors)."""


class ObjectNotFound(StorageError):
    """No object is stored under `key`."""

    def __init__(self, key: str):
        super().__init__(key)
        self.key = key

    def __str__(self) -> str:
        return f"no object stored under {self.key!r}"


class TransientStorageError(StorageError):
    """A failure worth retrying: connection refused/reset, timeout, S3 5xx or throttling."""


def validate_key(key: str) -> str:
    """Return `key` unchanged if it is a safe relative key, else raise ValueError."""
    if not isinstance(key, str) or not key:
        raise ValueError("object key must be a non-empty string")
    if key.startswith("/"):
        raise ValueError(f"object key must be relative, got {key!r}")
    if "\\" in key or "\x00" in key:
        raise ValueError(f"object key must not contain backslashes or NUL, got {key!r}")
    parts = key.split("/")
    if any(p in ("", ".", "..") for p in parts):
        raise ValueError(f"object key must not have empty, '.' or '..' parts, got {key!r}")
    return key


def validate_prefix(prefix: str) -> str:
    """Return `prefix` unchanged if it is '' or a safe key with an optional trailing '/', else ValueError."""
    if prefix == "":
        return prefix
    validate_key(prefix[:-1] if prefix.endswith("/") else prefix)
    return prefix


class ObjectStore(abc.ABC):
    """A flat namespace of immutable-once-written binary objects.

    Writes are all-or-nothing: a reader sees either the previous object or the complete new one, never
    a partial write. Errors about the store are `StorageError`s (`ObjectNotFound`, `TransientStorageError`);
    errors about the caller's local source file (for example a missing `path` in `put_file`) and
    exceptions raised by the caller's own stream propagate unchanged.
    """

    @abc.abstractmethod
    def put_file(self, key: str, path: str | Path) -> None:
        """Store the local file at `path` under `key` (replacing any previous object)."""

    @abc.abstractmethod
    def put_stream(self, key: str, fileobj: BinaryIO) -> None:
        """Store everything read from `fileobj` under `key`, streamed in bounded chunks."""

    @abc.abstractmethod
    def open_read(self, key: str) -> BinaryIO:
        """Open the object for streamed reading (close it, or use it as a context manager)."""

    @abc.abstractmethod
    def download_file(self, key: str, path: str | Path) -> None:
        """Copy the object to the local `path`, which appears only once complete."""

    @abc.abstractmethod
    def exists(self, key: str) -> bool:
        """Whether an object is stored under `key`."""

    @abc.abstractmethod
    def size(self, key: str) -> int:
        """The object's size in bytes (ObjectNotFound if absent)."""

    @abc.abstractmethod
    def list(self, prefix: str = "") -> list[str]:
        """All keys starting with `prefix`, sorted."""

    @abc.abstractmethod
    def delete(self, key: str) -> None:
        """Delete the object; deleting an absent key is not an error."""

    @abc.abstractmethod
    def delete_prefix(self, prefix: str) -> int:
        """Delete every key starting with `prefix` (which must not be empty); return how many went."""

    @abc.abstractmethod
    def presigned_url(self, key: str, expires_s: int, filename: str | None = None) -> str | None:
        """A time-limited direct GET URL, or None where the backend has none (local folders)."""

    @abc.abstractmethod
    def ping(self) -> None:
        """Raise a StorageError if the store cannot be reached or used."""

    def _check_delete_prefix(self, prefix: str) -> str:
        # An empty prefix would wipe the whole store; no caller should ever mean that.
        if not prefix:
            raise ValueError("delete_prefix needs a non-empty prefix")
        return validate_prefix(prefix)
