"""``dockanywhere submit``, ``submit-train``, ``submit-evaluate`` and ``jobs`` against a live one-machine
stack, as a user runs them (separate processes, the token in the environment)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import MUG, SPECS, TOKEN

pytestmark = pytest.mark.service


def _cli(stack, *args: str, timeout_s: float = 300) -> subprocess.CompletedProcess:
    env = stack.env | {"DOCKANYWHERE_TOKEN": TOKEN}
    return subprocess.run(
        [sys.executable, "-m", "dockanywhere.service.cli", *args, "--server", stack.url],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )


def test_submit_train_list_and_a_refused_evaluate(tmp_path, local_stack):
    # a stack of its own (not shared_stack): `jobs` must list this test's jobs and no other's
    out = tmp_path / "aug.zarr"
    r = _cli(
        local_stack,
        "submit",
        str(MUG),
        "--describe",
        str(SPECS / "mug.yaml"),
        "--docks",
        "1",
        "--episodes",
        "0,2",
        "--wait",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    augment_id = r.stderr.split("job ")[1].split()[0]
    assert out.is_dir() and "2 episodes" in r.stdout

    r = _cli(
        local_stack,
        "submit-train",
        "--augment-job",
        augment_id,
        "--epochs",
        "1",
        "--batch-size",
        "16",
        "--num-points",
        "256",
        "--wait",
    )
    assert r.returncode == 0, r.stderr
    assert '"epochs": 1' in r.stdout and "final_train_loss" in r.stdout
    train_id = r.stderr.split("job ")[1].split()[0]

    r = _cli(local_stack, "jobs", "--state", "succeeded")
    assert r.returncode == 0, r.stderr
    listed = {line.split()[0]: line.split()[1] for line in r.stdout.splitlines()}
    assert listed == {augment_id: "augment", train_id: "train"}

    # mug was not recorded in the simulator: refused at submit, in one line, exit 2
    r = _cli(local_stack, "submit-evaluate", train_id, "--dock=-0.6,0.05,0.1", "--episodes", "1")
    assert r.returncode == 2 and r.stderr.startswith("dockanywhere: error: HTTP 422: checkpoint_job_id"), r.stderr
