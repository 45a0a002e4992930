"""Object storage for uploads and artifacts: one `ObjectStore` interface, a local-folder and an S3 backend.

`open_store(settings)` picks the backend from the storage URL's scheme (`file://` or `s3://`).
"""

from __future__ import annotations

from typing import Any
from urllib.parse import urlsplit

from ..settings import Settings
from .base import ObjectNotFound, ObjectStore, StorageError, TransientStorageError, validate_key, validate_prefix
from .local import LocalObjectStore
from .s3 import S3ObjectStore, content_disposition

__all__ = [
    "LocalObjectStore",
    "ObjectNotFound",
    "ObjectStore",
    "S3ObjectStore",
    "StorageError",
    "TransientStorageError",
    "content_disposition",
    "open_store",
    "validate_key",
    "validate_prefix",
]


def open_store(settings_or_url: Settings | str, **s3_options: Any) -> ObjectStore:
    """Open the object store named by a Settings object (its resolved storage URL) or by a URL.

    With Settings, the S3 endpoint, region and multipart sizes come from it; `s3_options` (any keyword
    of `S3ObjectStore`, e.g. `session=` or `connect_timeout_s=`) override them and are ignored for
    `file://` stores. Raises ValueError for an unknown scheme.
    """
    if isinstance(settings_or_url, Settings):
        s = settings_or_url
        url = s.resolved_storage_url()
        options: dict[str, Any] = {
            "endpoint_url": s.s3_endpoint_url,
            "public_endpoint_url": s.s3_public_endpoint_url,
            "region": s.s3_region,
            "multipart_threshold_bytes": s.s3_multipart_threshold_bytes,
            "multipart_chunk_bytes": s.s3_multipart_chunk_bytes,
        }
    else:
        url = settings_or_url
        options = {}
    options.update(s3_options)
    scheme = urlsplit(url).scheme
    if scheme == "file":
        return LocalObjectStore.from_url(url)
    if scheme == "s3":
        return S3ObjectStore.from_url(url, **options)
    raise ValueError(f"unsupported storage URL {url!r}: use file:///abs/dir or s3://bucket/prefix")
