"""Service configuration, read from `DOCKANYWHERE_*` environment variables.

One `Settings` object describes a deployment: where artifacts live (a local folder or an S3 bucket),
where the job/dataset records live (sqlite by default, PostgreSQL in a multi-machine setup), the broker,
and the limits that protect the service from oversized or hostile uploads.
"""

from __future__ import annotations

import json
import re
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal
from urllib.parse import urlsplit

from pydantic import Field, ValidationError, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from .records.schemas import owner_id

MiB = 1 << 20
GiB = 1 << 30

# S3 refuses parts under 5 MiB (except the last one) and over 5 GiB.
S3_MIN_PART_BYTES = 5 * MiB
S3_MAX_PART_BYTES = 5 * GiB
# SigV4 presigned URLs are valid for at most 7 days.
MAX_PRESIGN_EXPIRY_S = 7 * 24 * 3600

STORAGE_SCHEMES = ("file", "s3")
DATABASE_SCHEMES = ("sqlite", "postgresql", "postgres")
BROKER_SCHEMES = ("redis", "rediss", "sentinel", "memory")

_POSITIVE_FIELDS = (
    "max_upload_bytes",
    "max_unzipped_bytes",
    "max_zip_entries",
    "max_decoded_bytes",
    "max_describe_bytes",
    "max_attribute_bytes",
    "max_summary_bytes",
    "ingest_max_memory_bytes",
    "max_header_bytes",
    "presign_expiry_s",
    "s3_multipart_threshold_bytes",
    "job_soft_time_limit_s",
    "broker_visibility_timeout_s",
    "heartbeat_interval_s",
    "heartbeat_stale_s",
    "reaper_interval_s",
    "max_active_jobs_per_token",
    "max_outputs_per_request",
)
# "id:token" in DOCKANYWHERE_API_TOKENS: data belongs to the id, so the token can be rotated
TOKEN_ID = re.compile(r"^[A-Za-z0-9_.-]{1,32}$")


def _scheme(url: str) -> str:
    # "postgresql+psycopg" -> "postgresql": the driver suffix does not change what kind of server it is.
    return urlsplit(url).scheme.split("+", 1)[0].lower()


class Settings(BaseSettings):
    """All deployment settings; every field maps to `DOCKANYWHERE_<FIELD>` in the environment.

    `api_tokens` is given comma-separated (`DOCKANYWHERE_API_TOKENS=a,b`); an empty list means no request
    can authenticate. `storage_url` and `database_url` default to paths under `data_dir` (see
    `resolved_storage_url()` / `resolved_database_url()`), which is the one-machine set-up.
    """

    model_config = SettingsConfigDict(env_prefix="DOCKANYWHERE_", extra="ignore", validate_default=True)

    api_tokens: Annotated[list[str], NoDecode] = Field(default_factory=list)
    redis_url: str | None = None
    storage_url: str | None = None
    s3_endpoint_url: str | None = None
    # Where clients outside the deployment reach the same S3 server (presigned URLs are signed for it),
    # e.g. http://localhost:9000 when the API reaches it as http://s3:9000 inside a compose network.
    s3_public_endpoint_url: str | None = None
    s3_region: str = "us-east-1"
    database_url: str | None = None
    data_dir: Path = Field(default_factory=lambda: Path.home() / ".dockanywhere")
    max_upload_bytes: int = 2 * GiB
    max_unzipped_bytes: int = 8 * GiB
    max_zip_entries: int = 200_000
    # What an upload may decode to, checked from its arrays' metadata before a chunk is read: the sum of
    # its chunk grids (chunks x chunk bytes: zarr decodes edge chunks whole), and that sum over the bytes
    # its chunk files take (the shipped samples compress 1.6x; a zip of all-zero chunks claiming
    # gigabytes is a decompression bomb).
    max_decoded_bytes: int = 8 * GiB
    max_compression_ratio: float = Field(default=1000.0, gt=1)
    # A description (YAML aliases counted expanded), the `dockanywhere` attribute, and the summary the
    # records keep for each dataset.
    max_describe_bytes: int = 256 * 1024
    max_attribute_bytes: int = 1 * MiB
    max_summary_bytes: int = 1 * MiB
    # The child process that validates an upload (service/ingest.py) is killed past these.
    ingest_max_memory_bytes: int = 2 * GiB
    ingest_timeout_s: float = Field(default=600.0, gt=0)
    # Request headers larger than this, in all, are refused with 431 before any route runs.
    max_header_bytes: int = 16 * 1024
    presign_expiry_s: int = 3600
    s3_multipart_threshold_bytes: int = 8 * MiB
    s3_multipart_chunk_bytes: int = 8 * MiB
    job_soft_time_limit_s: int = 3600
    broker_visibility_timeout_s: int = 3600
    # A worker heartbeats the step it runs every `heartbeat_interval_s`; a step silent for `heartbeat_stale_s`
    # belonged to a worker that died, and the reaper (in the API, every `reaper_interval_s`) re-sends it.
    # The same idle time, with no message of the job left in the broker, means a broker restart lost it.
    heartbeat_interval_s: float = 5.0
    heartbeat_stale_s: float = 30.0
    reaper_interval_s: float = 5.0
    # Per-token quotas, answered with 429: jobs queued or running at once, and output episodes one
    # augment request may ask for (source episodes x docks).
    max_active_jobs_per_token: int = 8
    max_outputs_per_request: int = 2000
    # Finished jobs (records and artifacts) and uploaded datasets older than this are deleted; unset: kept.
    retention_days: float | None = None
    # Set by `dockanywhere serve` for the worker it starts beside the API: the worker creates this file
    # once it consumes (imports done), and /readyz answers "not ready" until then.
    worker_ready_file: Path | None = None
    # An augment job writes an episode viewer (viewer/episode_<i>.html) for this many of its first
    # output episodes; any other episode's viewer is made when it is first asked for.
    viewer_episodes: int = Field(default=3, ge=0)
    # When `serve` dies (even by SIGKILL), the worker it started gets this long to finish its task, then
    # it is killed; the task's step goes stale and is sent again, as after any worker death.
    embedded_worker_grace_s: float = Field(default=10.0, ge=0)
    embedded_worker_priority: Literal["idle", "normal"] = Field(
        default="idle",
        description="CPU priority of the worker `serve` starts: `idle` (SCHED_IDLE) runs it on spare CPU "
        "only, so that its planning never slows the API's answers; `normal` lets it compete, for a machine "
        "kept busy by other work, where an idle worker would wait for good",
    )

    @field_validator("api_tokens", mode="before")
    @classmethod
    def _split_tokens(cls, value: Any) -> list[str]:
        if value is None:
            return []
        if isinstance(value, str) and value.strip().startswith("["):
            value = json.loads(value)  # a JSON list is accepted too, as other list settings take it
        items = value.split(",") if isinstance(value, str) else list(value)
        tokens = [str(t).strip() for t in items]
        return [t for t in tokens if t]

    @field_validator("retention_days")
    @classmethod
    def _retention(cls, value: float | None) -> float | None:
        if value is not None and value <= 0:
            raise ValueError(f"must be a positive number of days, got {value}")
        return value

    @field_validator(*_POSITIVE_FIELDS)
    @classmethod
    def _positive(cls, value: int) -> int:
        if value <= 0:
            raise ValueError(f"must be a positive integer, got {value}")
        return value

    @field_validator("presign_expiry_s")
    @classmethod
    def _presign_cap(cls, value: int) -> int:
        if value > MAX_PRESIGN_EXPIRY_S:
            raise ValueError(f"must be at most {MAX_PRESIGN_EXPIRY_S} s (7 days, the S3 limit), got {value}")
        return value

    @field_validator("s3_multipart_chunk_bytes")
    @classmethod
    def _chunk_range(cls, value: int) -> int:
        if not S3_MIN_PART_BYTES <= value <= S3_MAX_PART_BYTES:
            raise ValueError(f"must be between 5 MiB and 5 GiB (S3 part size limits), got {value}")
        return value

    @field_validator("data_dir")
    @classmethod
    def _absolute_dir(cls, value: Path) -> Path:
        # file:// URLs and sqlite paths derived from it need an absolute path.
        return value.expanduser().absolute()

    @field_validator("storage_url")
    @classmethod
    def _storage_scheme(cls, value: str | None) -> str | None:
        if value is None:
            return None
        parts = urlsplit(value)
        if parts.scheme not in STORAGE_SCHEMES:
            raise ValueError(f"scheme must be file:// or s3://, got {value!r}")
        if parts.scheme == "s3" and not parts.netloc:
            raise ValueError(f"s3 URL needs a bucket (s3://bucket/prefix), got {value!r}")
        if parts.scheme == "file" and not parts.path.startswith("/"):
            raise ValueError(f"file URL needs an absolute path (file:///abs/dir), got {value!r}")
        return value

    @field_validator("database_url")
    @classmethod
    def _database_scheme(cls, value: str | None) -> str | None:
        if value is not None and _scheme(value) not in DATABASE_SCHEMES:
            raise ValueError(f"scheme must be sqlite or postgresql, got {value!r}")
        return value

    @field_validator("redis_url")
    @classmethod
    def _broker_scheme(cls, value: str | None) -> str | None:
        if value is not None and _scheme(value) not in BROKER_SCHEMES:
            raise ValueError(f"scheme must be one of {', '.join(BROKER_SCHEMES)}, got {value!r}")
        return value

    @field_validator("s3_endpoint_url", "s3_public_endpoint_url")
    @classmethod
    def _endpoint_scheme(cls, value: str | None) -> str | None:
        if value is None:
            return None
        parts = urlsplit(value)
        if parts.scheme not in ("http", "https") or not parts.netloc:
            raise ValueError(f"must be an http:// or https:// URL, got {value!r}")
        return value

    @model_validator(mode="after")
    def _stale_after_beats(self) -> Settings:
        if self.heartbeat_stale_s < 2 * self.heartbeat_interval_s:
            raise ValueError(
                f"DOCKANYWHERE_HEARTBEAT_STALE_S ({self.heartbeat_stale_s}) must be at least twice "
                f"DOCKANYWHERE_HEARTBEAT_INTERVAL_S ({self.heartbeat_interval_s}): one late beat is "
                "no death"
            )
        return self

    def token_owners(self) -> list[tuple[str, str]]:
        """(token, owner) for every configured token: ``id:token`` is owned by ``id`` (rotating the token
        keeps the data), a bare token by its SHA-256 hex digest (the database never holds a token)."""
        out = []
        for entry in self.api_tokens:
            tid, sep, secret = entry.partition(":")
            if sep and secret and TOKEN_ID.match(tid):
                out.append((secret, tid))
            else:
                out.append((entry, owner_id(entry)))
        return out

    def resolved_storage_url(self) -> str:
        """The object store URL: `storage_url`, or `file://{data_dir}/store` when unset."""
        return self.storage_url or (self.data_dir / "store").as_uri()

    def resolved_database_url(self) -> str:
        """The SQLAlchemy database URL: `database_url`, or sqlite at `{data_dir}/dockanywhere.db` when unset."""
        return self.database_url or f"sqlite:///{self.data_dir / 'dockanywhere.db'}"


class SettingsError(ValueError):
    """A setting in the environment is invalid; the message names the variable and what is wrong."""


def _explained(exc: ValidationError) -> SettingsError:
    problems = []
    for err in exc.errors():
        field = ".".join(str(x) for x in err.get("loc", ()))
        msg = err.get("msg", "invalid").removeprefix("Value error, ")
        name = f"DOCKANYWHERE_{field.upper()}" if field in Settings.model_fields else field
        problems.append(f"{name}: {msg}" if name else msg)  # a rule over several fields names them itself
    return SettingsError("; ".join(problems))


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read from the environment once (`get_settings.cache_clear()` re-reads).
    Raises SettingsError naming each bad variable."""
    try:
        return Settings()
    except ValidationError as e:
        raise _explained(e) from None
