"""``service/`` must import without the heavy libraries (the API image does not carry them)."""

from __future__ import annotations

import subprocess
import sys

HEAVY = (
    "torch",
    "pinocchio",
    "ompl",
    "open3d",
    "mani_skill",
    "sapien",
    "dockanywhere.worker",
    "dockanywhere.core.augment",
    "dockanywhere.core.robot",
)


def test_service_imports_without_heavy_libraries():
    code = (
        "import sys\n"
        "import dockanywhere.service.main, dockanywhere.service.cli, dockanywhere.service.client\n"
        "app = dockanywhere.service.main.create_app()\n"
        "app.openapi()\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r} or m in {HEAVY!r}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"DOCKANYWHERE_API_TOKENS": "t", "PATH": "/usr/bin:/bin"},
    )
    assert out.stdout.strip() == "[]", out.stdout
