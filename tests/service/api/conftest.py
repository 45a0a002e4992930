"""A live stack for the API tests: a private redis-server, the API under uvicorn and Celery
worker processes, all real processes on loopback, configured only through environment variables."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest

MUG = Path(__file__).resolve().parents[3] / "data" / "demogen" / "mug.zarr"
SPECS = Path(__file__).resolve().parents[2] / "data" / "demogen"
TOKEN, OTHER_TOKEN = "token-alice", "token-bob"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(check, timeout_s: float, what: str, every_s: float = 0.2):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        value = check()
        if value:
            return value
        time.sleep(every_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Redis:
    """A redis-server of our own (so a test may restart it); like the machine's, it keeps nothing on disk."""

    def __init__(self, workdir: Path) -> None:
        self.port, self.workdir, self.proc = free_port(), workdir, None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [
                "redis-server",
                "--port",
                str(self.port),
                "--bind",
                "127.0.0.1",
                "--save",
                "",
                "--appendonly",
                "no",
                "--dir",
                str(self.workdir),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        wait_until(self._up, 10, "redis-server")

    def _up(self) -> bool:
        try:
            with socket.create_connection(("127.0.0.1", self.port), timeout=0.5) as s:
                s.sendall(b"PING\r\n")
                return s.recv(16).startswith(b"+PONG")
        except OSError:
            return False

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait()
            self.proc = None


class Stack:
    """The API and workers as separate processes sharing one environment."""

    def __init__(self, root: Path, env: dict[str, str]) -> None:
        self.root, self.env = root, env
        self.api_port = free_port()
        self.api: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []
        self.logs = root / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.api_port}"

    def _spawn(self, cmd: list[str], name: str) -> subprocess.Popen:
        log = open(self.logs / f"{name}-{time.monotonic_ns()}.log", "wb")  # noqa: SIM115
        return subprocess.Popen(cmd, env=self.env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    def start_api(self) -> None:
        self.api = self._spawn(
            [sys.executable, "-m", "dockanywhere.service.cli", "serve", "--no-worker", "--port", str(self.api_port)],
            "api",
        )
        wait_until(self._healthy, 30, "the API")

    def _healthy(self) -> bool:
        try:
            return httpx.get(f"{self.url}/healthz", timeout=1).status_code == 200
        except httpx.HTTPError:
            return False

    def stop_api(self) -> None:
        if self.api is not None:
            self.api.terminate()
            self.api.wait(timeout=20)
            self.api = None

    def start_worker(self) -> subprocess.Popen:
        from dockanywhere.service.cli import worker_command

        proc = self._spawn(worker_command(1), "worker")
        self.workers.append(proc)
        return proc

    def kill_worker(self, proc: subprocess.Popen) -> None:
        """SIGKILL the worker and its pool children (a machine that died)."""
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        self.workers.remove(proc)

    def stop(self) -> None:
        for proc in list(self.workers):
            self.kill_worker(proc)
        self.stop_api()

    def client(self, token: str = TOKEN) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers={"Authorization": f"Bearer {token}"}, timeout=60)

    def log_tail(self, n: int = 4000) -> str:
        return "\n".join(p.read_text(errors="replace")[-n:] for p in sorted(self.logs.iterdir()))


# The defaults' heartbeat, stale time and reaper pass (5 s, 30 s, 5 s) in the same proportions at a fifth
# of the time, for the tests that wait for a dead worker's step to go stale or for a lost message to be
# noticed: the recovery is the same, only sooner.
QUICK_RECOVERY = {
    "DOCKANYWHERE_HEARTBEAT_INTERVAL_S": "1",
    "DOCKANYWHERE_HEARTBEAT_STALE_S": "6",
    "DOCKANYWHERE_REAPER_INTERVAL_S": "1",
}


def stack_env(root: Path, redis_url: str | None, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("DOCKANYWHERE_") or k == "DOCKANYWHERE_SHARED"}
    env |= {
        "DOCKANYWHERE_DATA_DIR": str(root / "data"),
        "DOCKANYWHERE_API_TOKENS": f"{TOKEN},{OTHER_TOKEN}",
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
    }
    if redis_url:
        env["DOCKANYWHERE_REDIS_URL"] = redis_url
    return env | extra


@contextmanager
def api_only(root: Path, **extra: str) -> Iterator[Stack]:
    """The API alone (embedded broker, local store, no worker) for a module's requests, stopped after."""
    s = Stack(root, stack_env(root, None, **extra))
    s.start_api()
    try:
        yield s
    finally:
        s.stop()


@pytest.fixture
def redis_server(tmp_path: Path) -> Iterator[Redis]:
    if shutil.which("redis-server") is None:
        pytest.fail("redis-server is not installed (the machine's Debian package provides it)")
    r = Redis(tmp_path)
    r.start()
    yield r
    r.stop()


@pytest.fixture
def make_stack(tmp_path: Path) -> Iterator:
    stacks: list[Stack] = []

    def make(redis_url: str | None, **extra: str) -> Stack:
        s = Stack(tmp_path / f"stack{len(stacks)}", stack_env(tmp_path / f"stack{len(stacks)}", redis_url, **extra))
        stacks.append(s)
        return s

    yield make
    for s in stacks:
        s.stop()


@pytest.fixture
def local_stack(make_stack) -> Stack:
    """The one-machine default, running: no Redis, no S3, the API and one worker."""
    stack = make_stack(None)
    stack.start_api()
    stack.start_worker()
    return stack


@pytest.fixture(scope="session")
def _shared_local_stack(tmp_path_factory) -> Iterator[Stack]:
    root = tmp_path_factory.mktemp("shared-stack")
    stack = Stack(root, stack_env(root, None))
    try:
        stack.start_api()
        stack.start_worker()
        yield stack
    finally:
        stack.stop()


@pytest.fixture
def shared_stack(_shared_local_stack) -> Stack:
    """The one-machine default like ``local_stack``, but started once per test process: a fresh worker
    spends about 15 s of CPU importing the engine and warming up before its first job (half a minute on
    a busy machine). It is for tests that neither stop its processes nor count what other tests left in
    it (their jobs, datasets and log lines); a test that does takes ``local_stack``. A process that died
    in an earlier test is started again."""
    stack = _shared_local_stack
    if stack.api is None or stack.api.poll() is not None:
        stack.api = None
        stack.start_api()
    for proc in [p for p in stack.workers if p.poll() is not None]:
        stack.workers.remove(proc)
    if not stack.workers:
        stack.start_worker()
    return stack


def zip_dataset(src: Path, out: Path) -> Path:
    from dockanywhere.service.uploads import zip_directory

    zip_directory(src, out)
    return out


def upload(client: httpx.Client, zip_path: Path, describe: Path | None = SPECS / "mug.yaml") -> httpx.Response:
    files = {"file": (zip_path.name, zip_path.open("rb"), "application/zip")}
    if describe is not None:
        files["describe"] = (describe.name, describe.read_bytes(), "application/yaml")
    return client.post("/v1/datasets", files=files)


def wait_job(client: httpx.Client, job_id: str, timeout_s: float = 180, states=("succeeded", "failed", "cancelled")):
    return wait_until(
        lambda: (j := client.get(f"/v1/jobs/{job_id}").json())["state"] in states and j,
        timeout_s,
        f"job {job_id} to reach {states}",
        every_s=0.3,
    )
