"""The upload-validation child (``python -m dockanywhere.service.ingest_child``, see :mod:`.ingest`).

Never imported by the API process.

Import a foreign file, unpack the zip with the upload limits, read the description with its expanded
size bounded, open the dataset with the decoded-size limits, and summarise it. Every refusal is one
line in which the server's folders are replaced by the uploaded file's name.
"""

from __future__ import annotations

import json
import shutil
import sys
import traceback
from pathlib import Path
from typing import Any

import yaml
from dockanywhere.core.dataset import DatasetError, open_dataset
from dockanywhere.core.dataset.audit import check_expanded_size
from dockanywhere.core.dataset.simulated import sim_attrs

from .formats import convert_upload
from .ingest import DESCRIBE_FILE, METADATA_FILE, RESULT_FILE, UPLOAD_FILE, ZIP_NAME, IngestLimits, IngestRequest
from .uploads import UploadError, extract_zarr_zip


def _description(text: bytes, limit: int) -> dict:
    """The YAML description as a mapping; its size is counted with aliases expanded, never expanding them."""
    try:
        desc = yaml.safe_load(text.decode("utf-8"))
    except (UnicodeDecodeError, yaml.YAMLError) as e:
        raise DatasetError(f"describe: not a YAML document ({str(e).splitlines()[0]})") from None
    except RecursionError:
        raise DatasetError("describe: nested too deeply (a description is a flat mapping)") from None
    if not isinstance(desc, dict):
        raise DatasetError("describe: expected a YAML mapping (see tests/data/demogen/*.yaml)")
    check_expanded_size(desc, limit, "describe")
    return desc


def summarise(source: Any, root: Path) -> dict[str, Any]:
    """What the API checks requests against later without opening the dataset again."""
    ends = [int(e) for e in source.episode_ends]
    return {
        "episodes": source.num_episodes,
        "frames": ends[-1],
        "points_per_frame": source.num_points,
        "channels": source.channels,
        "episode_lengths": [b - a for a, b in zip([0, *ends[:-1]], ends, strict=True)],
        "has_joint_pos": source.has_joint_pos,
        "has_point_label": source.has_point_label,
        "attrs": source.attrs.to_dict(),
        # `validate: sim` and evaluation need scenes the simulator can rebuild (meta/env_seed)
        "recorded_in_simulator": source.env_seeds is not None,
        "sim_task": (sim_attrs(root) or {}).get("task"),
    }


def _validate(request: IngestRequest, folder: Path) -> dict[str, Any]:
    lim: IngestLimits = request.limits
    upload = folder / UPLOAD_FILE
    if request.fmt != "zarr":  # a foreign file: imported, then stored as the zipped zarr it becomes
        meta = folder / METADATA_FILE if request.has_metadata else None
        convert_upload(request.fmt, upload, meta, folder).rename(folder / ZIP_NAME)
        upload.unlink()
    else:
        upload.rename(folder / ZIP_NAME)
    desc = _description((folder / DESCRIBE_FILE).read_bytes(), lim.max_describe_bytes) if request.has_describe else None
    root = extract_zarr_zip(
        folder / ZIP_NAME, folder / "x", max_unzipped_bytes=lim.max_unzipped_bytes, max_entries=lim.max_zip_entries
    )
    source = open_dataset(root, desc, **lim.open_limits())
    summary = summarise(source, root)
    size = len(json.dumps(summary))
    if size > lim.max_summary_bytes:
        raise DatasetError(
            f"the dataset's summary takes {size} bytes, over the limit of {lim.max_summary_bytes} "
            "(DOCKANYWHERE_MAX_SUMMARY_BYTES): too many episodes or a large attribute"
        )
    shutil.rmtree(folder / "x", ignore_errors=True)
    return summary


def _without_paths(message: str, folder: Path, name: str) -> str:
    """The message with this server's folders replaced by the uploaded file's name."""
    for own in (folder / "x", folder / UPLOAD_FILE, folder / ZIP_NAME):
        message = message.replace(str(own), name)
    message = message.replace(f"{folder}/", "").replace(str(folder), name)
    # importers name the file they read by its base name
    return name + message[len(UPLOAD_FILE) :] if message.startswith(f"{UPLOAD_FILE}:") else message


def run_request(request: IngestRequest) -> dict[str, Any]:
    """``{"summary": ...}``, ``{"refused": one line}`` or ``{"internal": traceback}``."""
    folder = Path(request.folder)
    try:
        return {"summary": _validate(request, folder)}
    except (UploadError, DatasetError) as e:
        line = str(e).splitlines()[0] if str(e) else type(e).__name__
        return {"refused": _without_paths(line, folder, request.upload_name)}
    except Exception:
        return {"internal": traceback.format_exc()[-4000:]}


def main(argv: list[str] | None = None) -> int:
    """Validate the request file's upload; write the result file beside it (renamed into place whole)."""
    args = sys.argv[1:] if argv is None else argv
    request_path = Path(args[0])
    raw = json.loads(request_path.read_text())
    request = IngestRequest(**{**raw, "limits": IngestLimits(**raw["limits"])})
    answer = run_request(request)
    tmp = request_path.with_name(RESULT_FILE + ".tmp")
    tmp.write_text(json.dumps(answer))
    tmp.rename(request_path.with_name(RESULT_FILE))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
