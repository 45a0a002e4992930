"""The committed OpenAPI document is current and says what the API does; the docker/ files are well formed.

Neither check starts a server: the schema comes from ``app.openapi()`` (no lifespan, no Redis, no database)
and the compose file is only parsed (Docker is not run here).
"""

from __future__ import annotations

import importlib.util
import json
import re
import shlex
from pathlib import Path

import pytest
import yaml
from dockanywhere.service.settings import Settings

ROOT = Path(__file__).resolve().parents[3]
COMMITTED = ROOT / "openapi" / "openapi.json"
EXPORT = ROOT / "scripts" / "export_openapi.py"
DOCKER = ROOT / "docker"
METHODS = ("get", "put", "post", "delete", "patch")


def _export_module():
    spec = importlib.util.spec_from_file_location("export_openapi", EXPORT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def export():
    return _export_module()


@pytest.fixture(scope="module")
def schema(export) -> dict:
    return export.build_schema()


def operations(schema: dict, prefix: str = "/v1"):
    for path, item in schema["paths"].items():
        if path.startswith(prefix):
            for method in METHODS:
                if method in item:
                    yield path, method, item[method]


# ----- the committed document -----


def _subschemas(node):
    if isinstance(node, dict):
        yield node
        for v in node.values():
            yield from _subschemas(v)
    elif isinstance(node, list):
        for v in node:
            yield from _subschemas(v)


def test_bounds_are_json_schema_bounds(schema):
    """Clients read minimum / maximum; pydantic's own ge / le names mean nothing to them."""
    unknown = [s for s in _subschemas(schema["components"]["schemas"]) if {"ge", "le", "gt", "lt"} & set(s)]
    assert not unknown, unknown[:3]
    seed = schema["components"]["schemas"]["AugmentJobCreate"]["properties"]["seed"]
    assert (seed["minimum"], seed["maximum"]) == (0, 2**31 - 1)


def test_committed_openapi_is_current(export):
    fresh = export.render(export.build_schema())
    assert COMMITTED.exists(), "openapi/openapi.json is missing: run .venv/bin/python scripts/export_openapi.py"
    assert COMMITTED.read_text(encoding="utf-8") == fresh, (
        "openapi/openapi.json differs from the app's schema: run .venv/bin/python scripts/export_openapi.py "
        "and commit the result"
    )


def test_export_is_deterministic_and_independent_of_the_environment(export, monkeypatch):
    first = export.render(export.build_schema())
    monkeypatch.setenv("DOCKANYWHERE_API_TOKENS", "x,y")
    monkeypatch.setenv("DOCKANYWHERE_MAX_UPLOAD_BYTES", "12345")
    monkeypatch.setenv("DOCKANYWHERE_REDIS_URL", "redis://127.0.0.1:1/0")  # nothing listens there
    assert export.render(export.build_schema()) == first
    assert first.endswith("}\n") and json.loads(first)["openapi"].startswith("3.")
    keys = list(json.loads(first)["paths"])
    assert keys == sorted(keys)


def test_check_mode_reports_a_stale_file(export, tmp_path, capsys):
    stale = tmp_path / "openapi.json"
    stale.write_text(COMMITTED.read_text(encoding="utf-8").replace('"DockAnywhere"', '"Something else"', 1))
    assert export.main(["--check", "--out", str(stale)]) == 1
    assert "scripts/export_openapi.py" in capsys.readouterr().err
    assert export.main(["--out", str(stale)]) == 0
    assert export.main(["--check", "--out", str(stale)]) == 0


# ----- what the document promises -----


def test_every_v1_route_declares_bearer_security(schema):
    schemes = schema["components"]["securitySchemes"]
    bearer = {name for name, s in schemes.items() if s.get("type") == "http" and s.get("scheme") == "bearer"}
    assert bearer, schemes
    ops = list(operations(schema))
    assert len(ops) >= 10, [f"{m} {p}" for p, m, _ in ops]
    missing = [f"{m.upper()} {p}" for p, m, op in ops if not any(set(req) & bearer for req in op.get("security", []))]
    assert not missing, f"routes without bearer security: {missing}"


def test_public_routes_need_no_token(schema):
    for path in ("/healthz", "/readyz"):
        assert not schema["paths"][path]["get"].get("security"), path
    assert "503" in schema["paths"]["/readyz"]["get"]["responses"]


# Beyond the rules below (401 everywhere, 404 where the path names a resource, 422 where there is input):
# the 4xx each route answers on purpose (see service/api/routes/*.py).
EXTRA_4XX = {
    ("post", "/v1/datasets"): {"413"},  # upload over the size limit
    ("post", "/v1/jobs/augment"): {"404", "429"},  # dataset_id names no dataset of the caller; quotas
    ("post", "/v1/jobs/train"): {"404", "429"},  # likewise
    ("post", "/v1/jobs/evaluate"): {"429"},
    ("delete", "/v1/jobs/{job_id}"): {"409"},  # the job has already finished
    ("delete", "/v1/jobs/{job_id}/artifacts"): {"409"},  # the job is still active
    ("delete", "/v1/datasets/{dataset_id}"): {"409"},  # an active job uses the dataset
}


def expected_4xx(path: str, method: str, op: dict) -> set[str]:
    want = {"401"}  # every /v1 route refuses a missing or unknown token
    if "{" in path:
        want.add("404")
    if op.get("parameters") or op.get("requestBody"):
        want.add("422")
    return want | EXTRA_4XX.get((method, path), set())


def test_every_v1_route_documents_its_4xx(schema):
    missing = {}
    for path, method, op in operations(schema):
        gap = expected_4xx(path, method, op) - set(op["responses"])
        if gap:
            missing[f"{method.upper()} {path}"] = sorted(gap)
    if missing:
        lines = "\n".join(f"  {op}: {', '.join(codes)}" for op, codes in missing.items())
        pytest.fail(f"4xx responses the routes return but do not document:\n{lines}")


def test_documented_responses_have_descriptions(schema):
    bare = [
        f"{m.upper()} {p} {code}"
        for p, m, op in operations(schema, "/")
        for code, r in op["responses"].items()
        if not r.get("description")
    ]
    assert not bare, bare


# ----- docker/ (structure only: images are not built here) -----

COMPOSE = DOCKER / "compose.yaml"
LONG_RUNNING = {"api", "worker", "redis", "s3", "postgres"}


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def _one_shot(service: dict) -> bool:
    return str(service.get("restart", "")) == "no"


def test_compose_services_and_healthchecks(compose):
    services = compose["services"]
    assert set(services) >= LONG_RUNNING, sorted(services)
    assert services["redis"]["image"].startswith("redis:7")
    for name, svc in services.items():
        if _one_shot(svc):
            continue
        check = svc.get("healthcheck") or {}
        assert check.get("test") and not check.get("disable"), f"{name} has no healthcheck"
    api_check = " ".join(services["api"]["healthcheck"]["test"])
    assert "/readyz" in api_check or "/healthz" in api_check


def test_compose_dependencies_wait_for_health(compose):
    services = compose["services"]
    for name, svc in services.items():
        deps = svc.get("depends_on", {})
        assert isinstance(deps, dict), f"{name}: depends_on must name conditions, not a bare list"
        for dep, how in deps.items():
            assert dep in services, f"{name} depends on unknown service {dep}"
            want = "service_completed_successfully" if _one_shot(services[dep]) else "service_healthy"
            assert how.get("condition") == want, f"{name} -> {dep}: condition {how.get('condition')}, want {want}"
    for name in ("api", "worker"):
        assert {"redis", "s3", "postgres"} <= set(services[name]["depends_on"]), name
    # a one-shot step creates the bucket the storage URL names, and the API waits for it
    init = [n for n, s in services.items() if _one_shot(s)]
    assert init and any(services["api"]["depends_on"].get(n) for n in init), init
    assert "mb" in json.dumps(services[init[0]].get("command", "")), "the init step should make the bucket"


_SUBST = re.compile(r"\$\{(\w+)(?::?([-?]))?([^}]*)\}")


def _substitute(value: str) -> str:
    """Compose's ${VAR:-default} / ${VAR:?message} with nothing set: the default, or a placeholder."""
    return _SUBST.sub(lambda m: m.group(3) if m.group(2) == "-" else "placeholder-token", str(value))


def test_compose_environment_is_valid_settings(compose):
    fields = set(Settings.model_fields)
    for name in ("api", "worker"):
        env = {k: _substitute(v) for k, v in compose["services"][name]["environment"].items()}
        ours = {k.removeprefix("DOCKANYWHERE_").lower(): v for k, v in env.items() if k.startswith("DOCKANYWHERE_")}
        assert set(ours) <= fields, f"{name}: unknown settings {set(ours) - fields}"
        for key in ("redis_url", "storage_url", "s3_endpoint_url", "database_url"):
            assert ours.get(key), f"{name}: DOCKANYWHERE_{key.upper()} is not set"
        s = Settings(_env_file=None, **ours)  # the validators accept every value
        assert s.resolved_storage_url().startswith("s3://")
        # the tokens are the API's alone: a worker parses uploads and authenticates nobody
        assert bool(s.api_tokens) == (name == "api"), name
        assert s.resolved_database_url().startswith("postgresql")
        assert env["AWS_ACCESS_KEY_ID"] and env["AWS_SECRET_ACCESS_KEY"]
        bucket = s.resolved_storage_url().split("/")[2]
        init = next(svc for svc in compose["services"].values() if _one_shot(svc))
        assert _substitute(init["environment"]["BUCKET"]) == bucket
    api, worker = (dict(compose["services"][n]["environment"]) for n in ("api", "worker"))
    assert {k: v for k, v in api.items() if k != "DOCKANYWHERE_API_TOKENS"} == worker


def _instructions(dockerfile: Path) -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", dockerfile.read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def _exec_form(rest: str) -> list[str]:
    return json.loads(rest)


@pytest.mark.parametrize("kind", ["api", "worker"])
def test_dockerfiles(kind):
    from dockanywhere.service.cli import worker_command

    path = DOCKER / f"Dockerfile.{kind}"
    ins = _instructions(path)
    words = [w for w, _ in ins]
    assert ins[0] == ("FROM", "python:3.11-slim-bookworm")
    runs = " ".join(r for w, r in ins if w == "RUN")
    assert "libusb-1.0-0" in runs and "pip install ." in runs
    copied = {shlex.split(r)[0] for w, r in ins if w == "COPY"}
    assert {"core", "service", "worker", "pyproject.toml"} <= copied, copied
    users = [r for w, r in ins if w == "USER"]
    assert users and users[-1] not in ("root", "0"), "the image must run as a non-root user"
    assert words.index("USER") < words.index("CMD") and "HEALTHCHECK" in words
    cmd = _exec_form(next(r for w, r in ins if w == "CMD"))
    if kind == "api":
        assert cmd == ["dockanywhere", "serve", "--no-worker", "--host", "0.0.0.0", "--port", "8000"]
    else:
        assert cmd == ["python", *worker_command(1)[1:]]
        # the kernels are compiled at build time, by the user that runs them, into a cache it owns
        after_user = ins[words.index("USER") :]
        assert ("RUN", "python -m dockanywhere.core.compiled") in after_user
        env = next(r for w, r in after_user if w == "ENV" and r.startswith("NUMBA_CACHE_DIR="))
        assert env.split("=", 1)[1].startswith("/home/dockanywhere/")
    ignore = (DOCKER / f"Dockerfile.{kind}.dockerignore").read_text()
    assert "**" in ignore.split() and "!service/**" in ignore.split()
