"""The worker ``serve`` starts ends with it: SIGKILL of ``serve`` leaves the running task its grace
period, then the worker and its pool processes are killed, even when a task ignores SIGTERM."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from pathlib import Path

# A "serve" that starts a "worker" in its own session, as `serve` does: the worker runs the watchdog,
# and a pool process that ignores SIGTERM stands for a task that would take an hour to finish.
SCRIPT = textwrap.dedent(
    """
    import os, signal, subprocess, sys, time
    if sys.argv[1] == "serve":
        worker = subprocess.Popen([sys.executable, __file__, "worker", str(os.getpid())], start_new_session=True)
        print(worker.pid, flush=True)
        time.sleep(1000)
    else:
        from dockanywhere.worker.app import _end_with_parent
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        pool = subprocess.Popen([sys.executable, "-c", "import signal, time; "
                                 "signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(1000)"])
        print(pool.pid, flush=True)
        _end_with_parent(int(sys.argv[2]), grace_s=1.0)
    """
)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_the_worker_dies_after_its_grace_when_serve_is_killed(tmp_path):
    script = tmp_path / "serve.py"
    script.write_text(SCRIPT)
    serve = subprocess.Popen([sys.executable, str(script), "serve"], stdout=subprocess.PIPE, text=True)
    assert serve.stdout is not None
    worker = int(serve.stdout.readline())
    pool = int(serve.stdout.readline())  # printed once the worker imported the app: its watchdog runs next
    time.sleep(1)
    assert _alive(worker) and _alive(pool)
    serve.kill()
    serve.wait()
    killed_at = time.monotonic()
    while (_alive(worker) or _alive(pool)) and time.monotonic() - killed_at < 30:
        time.sleep(0.1)
    assert not _alive(worker), "the worker outlived serve"
    assert not _alive(pool), "the worker's pool process outlived serve"
    assert time.monotonic() - killed_at >= 1.0, "the worker did not wait for its grace period"
