"""The ``dockanywhere_sim`` attribute: how a dataset's episodes came from the simulator.

``sim record`` and the ManiSkill importer write it beside the contract's ``dockanywhere``
attribute (``task``, ``env_id``, the ``workspace`` crop box ``{low, high}`` world m, ``num_points``,
``rgb``, ...); replay, ``validate: sim`` and the augmentation's rendered robot points read it.
Augmented outputs do not carry it: they were not simulated.
"""

from __future__ import annotations

import os

import numpy as np
import zarr

SIM_ATTR = "dockanywhere_sim"


def sim_attrs(path: str | os.PathLike[str]) -> dict | None:
    """The ``dockanywhere_sim`` attribute of the dataset at ``path``, or None (none, or unreadable)."""
    try:
        return dict(zarr.open_group(str(path), mode="r").attrs.get(SIM_ATTR) or {}) or None
    except Exception:
        return None


def recorded_crop(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """The workspace box ``(low (3,), high (3,))`` world m a simulator recording was cropped with,
    or None when the dataset does not say (its episodes' points then bound the crop)."""
    ws = (sim_attrs(path) or {}).get("workspace")
    return None if ws is None else (np.asarray(ws["low"], dtype=np.float64), np.asarray(ws["high"], dtype=np.float64))
