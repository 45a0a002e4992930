"""Helpers shared by the simulator tests."""

from __future__ import annotations

import numpy as np
from dockanywhere.core.dataset import Episode


def shifted_actions(ep: Episode, shift) -> np.ndarray:
    """``ep``'s ``(T, Da)`` actions with their target positions moved by ``shift`` (world m)."""
    action = ep.action.copy()
    action[:, :3] += np.asarray(shift, dtype=np.float32)
    return action
