"""How foreign recordings become contract frames: the import options and the column layout they get."""

from __future__ import annotations

from dataclasses import dataclass, field

from dockanywhere.core.dataset import ActionLayout, ColumnLayout
from dockanywhere.core.dataset.clouds import Workspace
from dockanywhere.core.frames import ROTATION_DIMS


@dataclass(frozen=True)
class ImportConfig:
    """How foreign recordings become contract frames.

    num_points: N per frame; workspace: world crop box (m); rotation: the rotation code of the
    state/action rot columns; rgb: keep colour (C = 6) when the source has it.
    """

    num_points: int = 1024
    workspace: Workspace = field(default_factory=Workspace)
    rotation: str = "rot6d"
    rgb: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.num_points, bool) or not isinstance(self.num_points, int) or self.num_points < 1:
            raise ValueError(f"num_points: need a positive integer, got {self.num_points!r}")
        if self.rotation not in ROTATION_DIMS:
            raise ValueError(f"rotation: unknown code {self.rotation!r} (known: {', '.join(ROTATION_DIMS)})")


def sim_layout(rotation: str) -> tuple[ColumnLayout, ActionLayout]:
    """State ``(3 + k + 2)``: TCP xyz, rotation, gripper command, finger opening; action ``(3 + k + 1)``."""
    k = ROTATION_DIMS[rotation]
    return (
        ColumnLayout(pos=(0, 3), rot=(3, 3 + k), gripper=(3 + k, 5 + k)),
        ActionLayout(pos=(0, 3), rot=(3, 3 + k), gripper=(3 + k, 4 + k), mode="absolute"),
    )
