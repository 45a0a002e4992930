"""Property-based checks of the live API with Schemathesis, driven by the schema the running stack serves at
``/openapi.json``: no input, valid or not, may make the service answer 5xx, and every response must match
what the schema documents.

The stack is the one-machine default (embedded broker, local store, sqlite) holding one real dataset and one
succeeded augment job, so that generated requests also reach existing resources: each path parameter is
either generated or one of those real ids. The worker is stopped before fuzzing, so generated augment jobs
stay queued (and may be cancelled) instead of competing for the two CPUs.

Schemathesis's pytest loader (``schemathesis.pytest.from_fixture``) does not run under pytest 9.2 (it sets
``item._nodeid``), so each operation is driven here with ``operation.as_strategy()`` and Hypothesis's
``@given``. Generation is deterministic (``derandomize``, no example database) and bounded by
``MAX_EXAMPLES`` per operation and mode, which keeps this file well under two minutes on two cores.
"""

from __future__ import annotations

from collections import Counter

import pytest
import requests
import schemathesis
from conftest import MUG, TOKEN, Stack, stack_env, upload, wait_job, zip_dataset
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.core.failures import FailureGroup
from schemathesis.specs.openapi.checks import positive_data_acceptance

pytestmark = pytest.mark.service

MAX_EXAMPLES = 30
AUTH = {"Authorization": f"Bearer {TOKEN}"}
FUZZ = settings(
    max_examples=MAX_EXAMPLES,
    deadline=None,
    database=None,
    derandomize=True,
    print_blob=False,
    phases=(Phase.explicit, Phase.generate),
    suppress_health_check=list(HealthCheck),
)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    root = tmp_path_factory.mktemp("schemathesis")
    # generated jobs stay queued: no quota may turn valid requests into 429s
    stack = Stack(
        root / "stack",
        stack_env(
            root / "stack",
            None,
            DOCKANYWHERE_MAX_ACTIVE_JOBS_PER_TOKEN="1000000",
            DOCKANYWHERE_MAX_OUTPUTS_PER_REQUEST="1000000",
        ),
    )
    try:
        stack.start_api()
        worker = stack.start_worker()
        with stack.client() as c:
            ds = upload(c, zip_dataset(MUG, root / "mug.zip")).json()
            r = c.post("/v1/jobs/augment", json={"dataset_id": ds["id"], "docks": [[0.03, 0.02, 0.05]], "seed": 1})
            assert r.status_code == 202, r.text
            job = wait_job(c, r.json()["id"])
            assert job["state"] == "succeeded", (job, stack.log_tail())
            artifacts = [a["name"] for a in c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]]
        stack.kill_worker(worker)
        yield {"stack": stack, "real": {"dataset_id": [ds["id"]], "job_id": [job["id"]], "name": artifacts}}
    finally:
        stack.stop()


def load_schema(live: dict):
    config = schemathesis.Config.from_dict({"headers": AUTH, "generation": {"database": "none"}})
    schema = schemathesis.openapi.from_url(f"{live['stack'].url}/openapi.json", config=config)
    real = live["real"]

    @schema.hook
    def flatmap_path_parameters(ctx, path_parameters):  # noqa: ARG001
        # a path parameter is either the generated value or a resource that exists (or one of its artifacts)
        if not path_parameters:
            return st.just(path_parameters)
        return st.fixed_dictionaries({k: st.sampled_from([v, *real.get(k, [])]) for k, v in path_parameters.items()})

    return schema


# Placeholders that answer 501 on purpose until their job kinds exist (documented in the schema).
NOT_YET = {"POST /v1/jobs/train", "POST /v1/jobs/evaluate"}
TAKES_INPUT = {"POST /v1/datasets", "GET /v1/datasets", "POST /v1/jobs/augment", *NOT_YET, "GET /v1/jobs"}
HUGE = [2**63, 2**64 + 1, -(2**63) - 1, 10**40]
DEEP = 20_000


def server_error(case, response) -> str | None:
    """A 5xx, except the documented 501 of a placeholder route; the message says how to send it again."""
    if response.status_code < 500 or (response.status_code == 501 and case.operation.label in NOT_YET):
        return None
    return f"{response.status_code} {response.text[:500]}\nReproduce with:\n  {case.as_curl_command(headers=AUTH)}"


def fuzz(schema, mode: GenerationMode, checks: list | None, excluded: list | None = None):
    """Run every operation under ``mode``: the status codes seen, per operation its first failure, and the
    operations that have no input of that kind (nothing to negate)."""
    seen: Counter = Counter()
    failures: dict[str, str] = {}
    impossible: list[str] = []
    with requests.Session() as session:
        for result in schema.get_all_operations():
            operation = result.ok()
            try:
                _fuzz_operation(operation, mode, session, seen, checks, excluded)
            except Unsatisfiable:
                impossible.append(operation.label)
            except (AssertionError, FailureGroup) as e:  # a schemathesis failure's message has a curl command
                failures[operation.label] = str(e)
    return seen, failures, impossible


def _fuzz_operation(operation, mode, session, seen: Counter, checks, excluded) -> None:
    @FUZZ
    @given(case=operation.as_strategy(generation_mode=mode))
    def run(case):
        response = case.call(headers=AUTH, session=session, timeout=30)
        seen[(operation.label, response.status_code)] += 1
        error = server_error(case, response)
        assert error is None, error
        if checks is None or checks:
            case.validate_response(response, checks=checks, excluded_checks=excluded, headers=AUTH)

    run()


def _report(failures: dict, live: dict) -> str:
    body = "\n\n".join(f"== {label}\n{text[:3000]}" for label, text in failures.items())
    return f"{body}\n\nAPI log tail:\n{live['stack'].log_tail(3000)}"


def test_no_input_makes_the_api_answer_5xx(live):
    schema = load_schema(live)
    labels = {r.ok().label for r in schema.get_all_operations()}
    assert len(labels) >= 13 and labels >= NOT_YET, labels
    seen, failures, impossible = fuzz(schema, GenerationMode.POSITIVE, checks=[])
    assert not failures, f"positive input: server errors\n{_report(failures, live)}"
    assert not impossible, impossible
    negative, failures, impossible = fuzz(schema, GenerationMode.NEGATIVE, checks=[])
    assert not failures, f"negative input: server errors\n{_report(failures, live)}"
    # every route with a query or a body got invalid input (a string path parameter has no invalid value)
    assert not set(impossible) & TAKES_INPUT, impossible
    statuses = Counter()
    for (_, code), n in (seen + negative).items():
        statuses[code] += n
    # the runs reached real resources and refused bad input, not only met 404s
    assert statuses[200] > 0 and statuses[422] > 0 and statuses[404] > 0, statuses
    assert all(code < 500 or code == 501 for code in statuses), statuses


def test_responses_conform_to_the_schema(live):
    """All of Schemathesis's default checks (status codes, content types, headers and bodies as documented;
    valid input accepted, invalid input refused), besides the 5xx check above.

    Exceptions to ``positive_data_acceptance`` (a schema-valid request may still be refused with 422), where
    a rule is not expressible in JSON Schema: an upload's bytes must be a zip of a valid dataset, an
    augment request's ranges must have lo <= hi, train's num_points must not exceed the dataset's N, and
    an evaluation's docks x episodes must fit a CPU worker.
    """
    schema = load_schema(live)
    problems = {}
    cross_field = [
        ("/v1/datasets", "POST"),
        ("/v1/jobs/augment", "POST"),
        ("/v1/jobs/train", "POST"),
        ("/v1/jobs/evaluate", "POST"),
    ]
    rest = schema
    for path, method in cross_field:
        rest = rest.exclude(path=path, method=method)
    parts = [(rest, [not_a_server_error])] + [
        (schema.include(path=path, method=method), [not_a_server_error, positive_data_acceptance])
        for path, method in cross_field
    ]
    for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
        for part, excluded in parts:
            _, failures, _ = fuzz(part, mode, checks=None, excluded=excluded)
            problems |= {f"{mode.value} {label}": text for label, text in failures.items()}
    assert not problems, f"responses that differ from the schema\n{_report(problems, live)}"


def _explicit_cases(operation) -> list:
    """Hand-made hostile cases for one operation: every integer query parameter at sizes no database
    column holds, and (for JSON bodies) an array nested DEEP levels."""
    cases = []
    params = operation.definition.raw.get("parameters", [])
    ints = [p["name"] for p in params if p.get("in") == "query" and p.get("schema", {}).get("type") == "integer"]
    for value in HUGE:
        if ints:
            cases.append(operation.Case(query={name: value for name in ints}))
    if "application/json" in (operation.definition.raw.get("requestBody") or {}).get("content", {}):
        cases.append(operation.Case(body=None, media_type="application/json"))
    return cases


def test_huge_integers_and_deep_nesting_make_no_5xx(live):
    schema = load_schema(live)
    seen, errors = Counter(), []
    deep = "[" * DEEP + "]" * DEEP
    with requests.Session() as session:
        for result in schema.get_all_operations():
            operation = result.ok()
            for case in _explicit_cases(operation):
                if case.body is None:  # the deep body is sent as raw bytes: no generator builds one
                    url = f"{live['stack'].url}{operation.path}"
                    if "{" in operation.path:
                        continue
                    response = session.request(
                        operation.method.upper(),
                        url,
                        data=deep,
                        timeout=30,
                        headers=AUTH | {"Content-Type": "application/json"},
                    )
                else:
                    response = case.call(headers=AUTH, session=session, timeout=30)
                seen[response.status_code] += 1
                if response.status_code >= 500:
                    errors.append(f"{operation.label} {response.status_code} {response.text[:200]}")
    assert not errors, errors
    assert seen[422] + seen[400] >= 4, seen  # the huge offsets and deep bodies were refused, not ignored
