"""Object store in an S3 bucket (`s3://bucket/prefix`), for AWS or any S3-compatible server.

Large uploads go multipart through boto3's transfer manager; S3 itself makes every put all-or-nothing
(an object appears only when its upload completes). boto/botocore errors are mapped onto the
`StorageError` family so callers can tell "retry later" from "give up".
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, BinaryIO
from urllib.parse import quote, urlsplit

import boto3
import urllib3.exceptions
from boto3.exceptions import Boto3Error, RetriesExceededError, S3TransferFailedError, S3UploadFailedError
from boto3.s3.transfer import TransferConfig
from botocore.config import Config
from botocore.exceptions import (
    BotoCoreError,
    ClientError,
    HTTPClientError,
    IncompleteReadError,
    SSLError,
)
from botocore.exceptions import ConnectionError as BotoConnectionError
from dockanywhere.core.atomic import atomic_path

from .base import ObjectNotFound, ObjectStore, StorageError, TransientStorageError, validate_key, validate_prefix

MiB = 1 << 20
READ_CHUNK_BYTES = MiB
MAX_PRESIGN_EXPIRY_S = 7 * 24 * 3600
_NOT_FOUND_CODES = {"NoSuchKey", "404", "NotFound"}
_TRANSIENT_CODES = {
    "SlowDown",
    "Throttling",
    "ThrottlingException",
    "RequestThrottled",
    "RequestLimitExceeded",
    "TooManyRequests",
    "RequestTimeout",
    "InternalError",
    "ServiceUnavailable",
    "503",
    "500",
}
_TRANSIENT_ERRORS = (
    BotoConnectionError,
    HTTPClientError,
    IncompleteReadError,
    RetriesExceededError,
    urllib3.exceptions.HTTPError,
    ConnectionResetError,
    ConnectionRefusedError,
    TimeoutError,
)
# Everything the S3 calls can raise about the store (not about the caller's own stream or files).
_TRANSPORT_ERRORS = (
    BotoCoreError,
    ClientError,
    Boto3Error,
    urllib3.exceptions.HTTPError,
    ConnectionResetError,
    ConnectionRefusedError,
    TimeoutError,
)


def parse_s3_url(url: str) -> tuple[str, str]:
    """Split `s3://bucket/some/prefix` into ("bucket", "some/prefix") (ValueError if malformed)."""
    parts = urlsplit(url)
    if parts.scheme != "s3" or not parts.netloc:
        raise ValueError(f"not an S3 URL (s3://bucket/prefix): {url!r}")
    prefix = parts.path.strip("/")
    if prefix:
        validate_key(prefix)
    return parts.netloc, prefix


def _translate(exc: BaseException, what: str, key: str) -> StorageError:
    """Map a boto3/botocore/urllib3 exception onto the storage error family."""
    if isinstance(exc, S3UploadFailedError | S3TransferFailedError) and isinstance(exc.__context__, ClientError):
        exc = exc.__context__  # boto3 wraps the real ClientError in a message-only exception
    if isinstance(exc, ClientError):
        err = exc.response.get("Error", {})
        code = str(err.get("Code", ""))
        status = int(exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode") or 0)
        if code in _NOT_FOUND_CODES:
            return ObjectNotFound(key)
        message = f"{what} {key!r}: S3 error {code or status}: {err.get('Message') or exc}"
        if code in _TRANSIENT_CODES or status >= 500 or status == 429:
            return TransientStorageError(message)
        return StorageError(message)
    message = f"{what} {key!r}: {exc}"
    if isinstance(exc, SSLError):
        return StorageError(message)  # a certificate problem does not heal by itself
    if isinstance(exc, _TRANSIENT_ERRORS):
        return TransientStorageError(message)
    return StorageError(message)


@contextmanager
def _s3_errors(what: str, key: str) -> Iterator[None]:
    try:
        yield
    except _TRANSPORT_ERRORS as exc:
        raise _translate(exc, what, key) from exc


def content_disposition(filename: str) -> str:
    """An RFC 6266 `attachment` header value: ASCII fallback plus the exact UTF-8 name."""
    fallback = "".join(c if 32 <= ord(c) < 127 and c not in '"\\' else "_" for c in filename) or "download"
    return f"attachment; filename=\"{fallback}\"; filename*=UTF-8''{quote(filename, safe='')}"


class _FullReads:
    """A non-seekable view of a stream whose read(n) returns n bytes until the end.

    s3transfer reads a non-seekable source with single read(n) calls and takes a short read for the end of
    the data: a short first read makes it read the rest in one go into memory, and short part reads make
    parts under S3's 5 MiB minimum. Pipes, sockets and raw streams return short reads all the time.
    """

    def __init__(self, fileobj: BinaryIO):
        self._fileobj = fileobj

    def read(self, amount: int | None = -1) -> bytes:
        if amount is None or amount < 0:
            return b"".join(iter(lambda: self.read(READ_CHUNK_BYTES), b""))
        pieces: list[bytes] = []
        remaining = amount
        while remaining > 0:
            piece = self._fileobj.read(remaining)
            if not piece:
                break
            pieces.append(piece)
            remaining -= len(piece)
        return b"".join(pieces)


class _BodyReader(io.RawIOBase):
    """Raw reader over a botocore StreamingBody that maps mid-stream network failures."""

    def __init__(self, body: Any, key: str):
        self._body = body
        self._key = key

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        with _s3_errors("read", self._key):
            data = self._body.read(len(buffer))
        buffer[: len(data)] = data
        return len(data)

    def close(self) -> None:
        if not self.closed:
            self._body.close()
        super().close()


class S3ObjectStore(ObjectStore):
    """Objects in `bucket` under an optional key `prefix`; key `a/b` is the S3 key `<prefix>/a/b`.

    Credentials come from the usual AWS chain (environment, config files, instance role) or from
    the given boto3 `session`. Timeouts and retries are kept small so a dead endpoint fails in seconds.
    """

    def __init__(
        self,
        bucket: str,
        prefix: str = "",
        *,
        endpoint_url: str | None = None,
        public_endpoint_url: str | None = None,
        region: str = "us-east-1",
        multipart_threshold_bytes: int = 8 * MiB,
        multipart_chunk_bytes: int = 8 * MiB,
        session: boto3.session.Session | None = None,
        connect_timeout_s: float = 3.0,
        read_timeout_s: float = 20.0,
        max_attempts: int = 3,
    ):
        self.bucket = bucket
        self.prefix = prefix.strip("/")
        if self.prefix:
            validate_key(self.prefix)
        self.endpoint_url = endpoint_url
        self._session = session or boto3.session.Session()
        self._region = region
        self.client = self._make_client(endpoint_url, connect_timeout_s, read_timeout_s, max_attempts)
        # /readyz wants a quick yes/no, not three patient attempts.
        self._ping_client = self._make_client(endpoint_url, min(connect_timeout_s, 2.0), min(read_timeout_s, 3.0), 1)
        # Presigning is offline; the URL must name the host that the downloading client can reach.
        self._presign_client = (
            self._make_client(public_endpoint_url, connect_timeout_s, read_timeout_s, 1)
            if public_endpoint_url
            else self.client
        )
        self.transfer_config = TransferConfig(
            multipart_threshold=multipart_threshold_bytes,
            multipart_chunksize=multipart_chunk_bytes,
            max_concurrency=4,
            preferred_transfer_client="classic",
        )
        # A streamed upload buffers at most this many parts (s3transfer's default is 10).
        self.transfer_config.max_in_memory_upload_chunks = 4

    @classmethod
    def from_url(cls, url: str, **kwargs: Any) -> S3ObjectStore:
        """Open the store named by `s3://bucket/prefix`; keyword arguments as for the constructor."""
        bucket, prefix = parse_s3_url(url)
        return cls(bucket, prefix, **kwargs)

    def __repr__(self) -> str:
        return f"S3ObjectStore(bucket={self.bucket!r}, prefix={self.prefix!r}, endpoint_url={self.endpoint_url!r})"

    def _make_client(self, endpoint_url: str | None, connect_timeout: float, read_timeout: float, attempts: int) -> Any:
        config = Config(
            region_name=self._region,
            signature_version="s3v4",
            connect_timeout=connect_timeout,
            read_timeout=read_timeout,
            retries={"mode": "standard", "total_max_attempts": attempts},
            # Custom endpoints (MinIO, Ceph, moto) rarely resolve bucket-name subdomains.
            s3={"addressing_style": "path"} if endpoint_url else {},
            # Flexible checksums on every request break older S3-compatible servers; send them when required.
            request_checksum_calculation="when_required",
            response_checksum_validation="when_required",
        )
        return self._session.client("s3", endpoint_url=endpoint_url, config=config)

    def _full(self, key: str) -> str:
        validate_key(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    def _full_prefix(self, prefix: str) -> str:
        validate_prefix(prefix)
        return f"{self.prefix}/{prefix}" if self.prefix else prefix

    def put_file(self, key: str, path: str | Path) -> None:
        """Upload a local file, multipart above the configured threshold."""
        full = self._full(key)
        os.stat(path)  # a missing source is the caller's error, raised as FileNotFoundError
        with _s3_errors("write", key):
            self.client.upload_file(os.fspath(path), self.bucket, full, Config=self.transfer_config)

    def put_stream(self, key: str, fileobj: BinaryIO) -> None:
        """Upload from a stream in chunk-sized parts (at most a few chunks buffered at once)."""
        full = self._full(key)
        with _s3_errors("write", key):
            self.client.upload_fileobj(_FullReads(fileobj), self.bucket, full, Config=self.transfer_config)

    def open_read(self, key: str) -> BinaryIO:
        """GET the object and return its body as a buffered, streamed reader."""
        full = self._full(key)
        with _s3_errors("read", key):
            body = self.client.get_object(Bucket=self.bucket, Key=full)["Body"]
        return io.BufferedReader(_BodyReader(body, key), READ_CHUNK_BYTES)

    def download_file(self, key: str, path: str | Path) -> None:
        """Download (ranged, in parallel for large objects) through a temp file beside `path`."""
        full = self._full(key)
        with atomic_path(path) as tmp, _s3_errors("read", key):
            self.client.download_file(self.bucket, full, os.fspath(tmp), Config=self.transfer_config)

    def _head(self, key: str) -> dict[str, Any]:
        full = self._full(key)
        with _s3_errors("stat", key):
            return self.client.head_object(Bucket=self.bucket, Key=full)

    def exists(self, key: str) -> bool:
        """HEAD the object."""
        try:
            self._head(key)
        except ObjectNotFound:
            return False
        return True

    def size(self, key: str) -> int:
        """The object's ContentLength."""
        return int(self._head(key)["ContentLength"])

    def _list_full(self, prefix: str) -> list[str]:
        full_prefix = self._full_prefix(prefix)
        keys: list[str] = []
        with _s3_errors("list", prefix):
            for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=full_prefix):
                keys.extend(obj["Key"] for obj in page.get("Contents", []))
        return keys

    def list(self, prefix: str = "") -> list[str]:
        """Keys under the store prefix that start with `prefix`, sorted, relative to the store prefix."""
        cut = len(self.prefix) + 1 if self.prefix else 0
        return sorted(k[cut:] for k in self._list_full(prefix))

    def delete(self, key: str) -> None:
        """DELETE the object (S3 treats absent keys as deleted)."""
        full = self._full(key)
        with _s3_errors("delete", key):
            self.client.delete_object(Bucket=self.bucket, Key=full)

    def delete_prefix(self, prefix: str) -> int:
        """Delete in batches of 1000 (the DeleteObjects limit)."""
        keys = self._list_full(self._check_delete_prefix(prefix))
        for start in range(0, len(keys), 1000):
            batch = [{"Key": k} for k in keys[start : start + 1000]]
            with _s3_errors("delete", prefix):
                resp = self.client.delete_objects(Bucket=self.bucket, Delete={"Objects": batch, "Quiet": True})
            if errors := resp.get("Errors"):
                first = errors[0]
                raise StorageError(f"delete {first.get('Key')!r}: S3 error {first.get('Code')}: {first.get('Message')}")
        return len(keys)

    def presigned_url(self, key: str, expires_s: int, filename: str | None = None) -> str | None:
        """A SigV4 GET URL valid for `expires_s`; with `filename`, the download is saved under that name."""
        full = self._full(key)
        if not 1 <= expires_s <= MAX_PRESIGN_EXPIRY_S:
            raise ValueError(f"expires_s must be between 1 and {MAX_PRESIGN_EXPIRY_S}, got {expires_s}")
        params: dict[str, str] = {"Bucket": self.bucket, "Key": full}
        if filename:
            params["ResponseContentDisposition"] = content_disposition(filename)
        with _s3_errors("presign", key):
            return self._presign_client.generate_presigned_url("get_object", Params=params, ExpiresIn=expires_s)

    def ping(self) -> None:
        """HEAD the bucket with one short attempt."""
        try:
            with _s3_errors("ping", f"s3://{self.bucket}"):
                self._ping_client.head_bucket(Bucket=self.bucket)
        except ObjectNotFound as exc:
            raise StorageError(f"S3 bucket {self.bucket!r} does not exist") from exc
