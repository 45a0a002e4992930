"""The wheel installs under one package name and its CLI runs in a fresh venv."""

from __future__ import annotations

import re
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_wheel_in_fresh_venv(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist), str(ROOT)],
        check=True,
        capture_output=True,
    )
    wheel = next(dist.glob("dockanywhere-*.whl"))
    tops = {n.split("/")[0] for n in zipfile.ZipFile(wheel).namelist()}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"dockanywhere"}, tops
    env = tmp_path / "venv"
    venv.create(env, with_pip=True)
    py = env / "bin" / "python"
    # --no-deps: the point is the package layout and the entry point, not re-downloading pinocchio
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)], check=True)
    _link_parser_dependencies(env)
    res = subprocess.run([str(env / "bin" / "dockanywhere"), "--help"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "augment" in res.stdout and "inspect" in res.stdout
    commands = _every_help(env / "bin" / "dockanywhere", [])
    assert {"augment", "serve", "submit", "sim record", "experiment merge"} <= set(commands), commands
    res = subprocess.run([str(py), "-c", "import core"], capture_output=True, text=True, cwd=tmp_path)
    assert res.returncode != 0  # no generic top-level name claimed


#: what building the parser needs: the request models' library (its flags are built from their fields)
PARSER_DEPENDENCIES = ("pydantic", "pydantic_core", "typing_extensions", "annotated_types", "typing_inspection")


def _link_parser_dependencies(env: Path) -> None:
    """Make this interpreter's copies of :data:`PARSER_DEPENDENCIES` importable in ``env`` (a .pth file
    naming a folder of links to them), instead of downloading them."""
    import importlib.util

    links = env / "parser-deps"
    links.mkdir()
    for name in PARSER_DEPENDENCIES:
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin, name
        origin = Path(spec.origin)
        target = origin.parent if origin.name == "__init__.py" else origin
        (links / target.name).symlink_to(target)
    site = next((env / "lib").glob("python3*/site-packages"))
    (site / "parser-deps.pth").write_text(f"{links}\n")


def _every_help(exe: Path, path: list[str]) -> list[str]:
    """Run ``--help`` of the command ``path`` and of every subcommand under it (a venv with none of the
    dependencies but the parser's: building the parser must import nothing heavy); the command paths seen."""
    res = subprocess.run([str(exe), *path, "--help"], capture_output=True, text=True)
    assert res.returncode == 0, (path, res.stderr[-2000:])
    usage = res.stdout.split("\n\n", 1)[0]
    subs = re.search(r"\{([\w,-]+)\}\s+\.\.\.", usage)  # a subcommand group, not an option's choices
    seen = [" ".join(path)]
    for name in subs.group(1).split(",") if subs else ():
        seen += _every_help(exe, [*path, name])
    return seen
