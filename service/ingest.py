"""Validating an upload in a child process that holds no secret and has a memory and time bound.

An upload is hostile until proven otherwise, and parsing it means running HDF5, zarr and the
codecs over attacker-chosen bytes. None of that happens in the API process: the API copies the
upload to a private folder and starts ``python -m dockanywhere.service.ingest_child`` on it, with an
environment that carries no ``DOCKANYWHERE_*`` setting (no API token, no database URL), no cloud
credential, and nothing else outside :data:`KEPT_ENV`. The child imports a foreign format, unpacks
the zip with the upload limits, opens the dataset with the decoded-size limits and writes the
summary the API stores (or the one-line reason it is refused) to a file in that folder. The parent
watches the child's resident memory and kills it past ``ingest_max_memory_bytes`` or after
``ingest_timeout_s``: either is the upload's fault and answers 422.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)
REQUEST_FILE = "ingest-request.json"
RESULT_FILE = "ingest-result.json"
# the files of one upload's folder: what the API copies in, and the zipped zarr the child leaves
UPLOAD_FILE = "upload.bin"
DESCRIBE_FILE = "describe.yaml"
METADATA_FILE = "metadata.json"
ZIP_NAME = "upload.zip"
POLL_S = 0.02
# Environment variables the child keeps: what Python, the numeric libraries, the simulator (ManiSkill
# imports build an environment to name segmentation ids) and the locale need. Everything else is dropped.
KEPT_ENV = ("PATH", "HOME", "USER", "LOGNAME", "LANG", "TZ", "TMPDIR", "VIRTUAL_ENV", "LD_LIBRARY_PATH", "DISPLAY")
KEPT_ENV_PREFIXES = (
    *("LC_", "PYTHON", "NUMBA_", "OMP_", "MKL_", "OPENBLAS_", "MPLCONFIGDIR", "XDG_"),
    *("VK_", "MESA_", "SAPIEN_", "MS_", "HDF5_"),
)
# The child reads these, never the API's settings: the limits travel in the request file.
_SECRET_WORDS = ("TOKEN", "SECRET", "PASSWORD", "CREDENTIAL")


class IngestRefused(ValueError):
    """The upload is not an acceptable dataset; the message says why, in one line."""


@dataclass(frozen=True)
class IngestLimits:
    """The bounds one upload is validated under (from the service's settings)."""

    max_unzipped_bytes: int
    max_zip_entries: int
    max_decoded_bytes: int
    max_compression_ratio: float
    max_describe_bytes: int
    max_attribute_bytes: int
    max_summary_bytes: int

    @classmethod
    def from_settings(cls, s: Any) -> IngestLimits:
        """The limits of a deployment's :class:`~.settings.Settings`."""
        return cls(**{f: getattr(s, f) for f in cls.__dataclass_fields__})

    def open_limits(self) -> dict[str, Any]:
        """The decoded-size bounds as ``open_dataset`` takes them (the API and the workers apply the same)."""
        return {
            "max_decoded_bytes": self.max_decoded_bytes,
            "max_compression_ratio": self.max_compression_ratio,
            "max_attribute_bytes": self.max_attribute_bytes,
        }


@dataclass(frozen=True)
class IngestRequest:
    """What the child validates: files inside ``folder``; ``fmt`` as the upload's ``format`` field."""

    folder: str
    fmt: str
    upload_name: str
    has_describe: bool
    has_metadata: bool
    limits: IngestLimits


def child_env(environ: dict[str, str] | None = None) -> dict[str, str]:
    """The child's environment: the allow-listed variables of ``environ``, none that names a secret."""
    env = dict(os.environ if environ is None else environ)
    kept = {k: v for k, v in env.items() if k in KEPT_ENV or k.startswith(KEPT_ENV_PREFIXES)}
    return {k: v for k, v in kept.items() if not any(w in k.upper() for w in _SECRET_WORDS)}


def _rss_bytes(pid: int) -> int:
    """Resident memory of ``pid`` (0 once it is gone)."""
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return 0


def _watch(proc: subprocess.Popen, max_memory: int, timeout_s: float) -> tuple[str | None, int]:
    """Wait for the child; kill it past the memory or time bound. (why it was killed or None, peak RSS)."""
    deadline = time.monotonic() + timeout_s
    peak = 0
    while proc.poll() is None:
        peak = max(peak, _rss_bytes(proc.pid))
        if peak > max_memory:
            proc.kill()
            proc.wait()
            why = f"validating it needs more than {max_memory} bytes of memory (DOCKANYWHERE_INGEST_MAX_MEMORY_BYTES)"
            return why, peak
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            return f"validating it took longer than {timeout_s:g} s (DOCKANYWHERE_INGEST_TIMEOUT_S)", peak
        time.sleep(POLL_S)
    return None, peak


def validate_upload(request: IngestRequest, *, max_memory_bytes: int, timeout_s: float) -> dict[str, Any]:
    """Validate the upload in ``request.folder`` in a child process; the dataset's summary.

    On success ``folder/upload.zip`` is the zipped zarr to store (a foreign format has been imported
    into it). Raises IngestRefused with one line for anything the upload did wrong, RuntimeError
    when the child failed for another reason (a bug: its stderr is in the message for the logs).
    """
    folder = Path(request.folder)
    (folder / REQUEST_FILE).write_text(json.dumps(asdict(request)))
    result = folder / RESULT_FILE
    result.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "dockanywhere.service.ingest_child", str(folder / REQUEST_FILE)]
    with open(folder / "ingest-stderr.txt", "w+b") as err:
        proc = subprocess.Popen(cmd, env=child_env(), stdin=subprocess.DEVNULL, stdout=err, stderr=err, cwd=folder)
        t0 = time.monotonic()
        killed, peak = _watch(proc, max_memory_bytes, timeout_s)
        log.info(
            "upload %s: validated in %.1f s, peak %.0f MB", request.upload_name, time.monotonic() - t0, peak / 2**20
        )
        if killed is not None:
            raise IngestRefused(killed)
        err.seek(0)
        stderr = err.read()[-4000:].decode(errors="replace")
    if not result.is_file():
        raise RuntimeError(f"upload validation exited with {proc.returncode} and no result: {stderr}")
    answer = json.loads(result.read_text())
    if "refused" in answer:
        raise IngestRefused(answer["refused"])
    if "internal" in answer:
        raise RuntimeError(f"upload validation failed: {answer['internal']}")
    return answer["summary"]
