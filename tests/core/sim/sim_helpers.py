"""Helpers shared by the simulator tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from dockanywhere.core.dataset import Episode


def shifted_actions(ep: Episode, shift) -> np.ndarray:
    """``ep``'s ``(T, Da)`` actions with their target positions moved by ``shift`` (world m)."""
    action = ep.action.copy()
    action[:, :3] += np.asarray(shift, dtype=np.float32)
    return action


def record_pick_cube(out: Path, episodes: int = 2, seed: int = 0) -> Path:
    """``dockanywhere sim record --task PickCube-v1 --episodes N --seed S --out OUT`` (the scripted
    expert, rendered: about a minute for two episodes); returns ``out``."""
    from dockanywhere.core.cli import main

    args = ["sim", "record", "--task", "PickCube-v1", "--episodes", str(episodes), "--seed", str(seed)]
    assert main([*args, "--out", str(out)]) == 0
    return out
