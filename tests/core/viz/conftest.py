"""The mug sample augmented once for the viewer and dock-map tests (real DemoGen data)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def mug_augmented(demogen_augmented):
    return demogen_augmented("mug")
