"""Paths of the real DemoGen sample data and their YAML descriptions (shared by the dataset tests)."""

from __future__ import annotations

from pathlib import Path

DEMOGEN = Path("/work/shared/data/demogen")
SPECS = Path(__file__).resolve().parents[2] / "data" / "demogen"
NAMES = ("mug", "flower", "egg")


def source(name: str) -> Path:
    return DEMOGEN / f"{name}.zarr"


def spec(name: str) -> Path:
    return SPECS / f"{name}.yaml"
