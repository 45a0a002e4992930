"""The project's own modules import each other without a cycle, counting imports inside functions too
(a deferred import only hides a cycle until the first call)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "service", "worker")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(["dockanywhere", *parts])


def _imports(path: Path, name: str, known: set[str]) -> set[str]:
    """The project modules ``path`` (module ``name``) imports, resolved to modules that exist."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            # the module itself, or the package that holds the imported name
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}
    known = set(files)
    return {name: _imports(path, name, known) for name, path in files.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: finished
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph.get(m, ())):
            # a package's __init__ importing its own submodules is how packages export names
            if m.startswith(n + ".") or n.startswith(m + "."):
                continue
            if state.get(n) == 1:
                return path[path.index(n) :] + [n]
            if n not in state and (found := visit(n)):
                return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (found := visit(m)):
            return found
    return None


def test_the_graph_sees_the_imports():
    graph = _graph()
    assert "dockanywhere.core.parallel" in graph["dockanywhere.core.augment.run"]
    assert "dockanywhere.core.errors" in graph["dockanywhere.core.merge"]


def test_no_import_cycle():
    cycle = _cycle(_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_a_cycle_is_found():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


SIM = "dockanywhere.core.sim"
#: the modules that drive the simulator, each for a reason of its own: the augment job's ``validate:
#: sim`` stage, the experiment and the evaluation job (closed loop), and the ManiSkill importer, which
#: reads the simulator's own recordings and rebuilds their scene in it. Everything else (the dataset,
#: the formats, the method, the requests, the service) reads a task's facts from ``core.tasks`` and the
#: simulator's dataset attribute from ``core.dataset.simulated``.
SIM_USERS = {
    "dockanywhere.core.augment.run": {f"{SIM}.validate"},
    "dockanywhere.core.experiments.docking": {f"{SIM}.dp3_policy", f"{SIM}.envs", f"{SIM}.evaluate", f"{SIM}.record"},
    "dockanywhere.core.experiments.protocol": {f"{SIM}.envs"},
    "dockanywhere.core.formats.maniskill": {f"{SIM}.control", f"{SIM}.envs"},
    "dockanywhere.worker.jobs.evaluate": {f"{SIM}.dp3_policy", f"{SIM}.evaluate"},
}


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def test_only_the_simulators_users_import_it():
    graph = _graph()
    users = {m: {d for d in deps if _in(d, SIM)} for m, deps in graph.items() if not _in(m, SIM)}
    assert {m: d for m, d in users.items() if d} == SIM_USERS


def test_the_simulator_imports_neither_the_jobs_nor_the_formats():
    above = ("dockanywhere.core.augment", "dockanywhere.core.experiments", "dockanywhere.core.formats")
    above += ("dockanywhere.service", "dockanywhere.worker")
    graph = _graph()
    bad = {m: sorted(d for d in deps if any(_in(d, a) for a in above)) for m, deps in graph.items() if _in(m, SIM)}
    assert not {m: d for m, d in bad.items() if d}
