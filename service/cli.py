"""The service's commands of ``dockanywhere`` (``serve``, ``submit``, ...), added to the core's CLI through
the ``dockanywhere.commands`` entry point.

Nothing heavy is imported until a command runs, so ``--help`` works anywhere.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import functools
import os
import signal
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path

from .vocabulary import JobState

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def register(sub) -> dict:
    """``serve``, ``submit``, ``submit-train``, ``submit-evaluate`` and ``jobs`` (the ``dockanywhere.commands``
    entry point of this package)."""
    from dockanywhere.core.cli import _add_augment_args
    from dockanywhere.core.request.evaluate import EvaluateRequest
    from dockanywhere.core.request.flags import add_model_flags
    from dockanywhere.core.request.train import TrainRequest

    p = sub.add_parser("serve", help="run the HTTP API (and, with no Redis configured, a worker beside it)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument(
        "--worker",
        dest="worker",
        action="store_true",
        default=None,
        help="also start a worker (the default when DOCKANYWHERE_REDIS_URL is unset)",
    )
    p.add_argument("--no-worker", dest="worker", action="store_false")
    p.add_argument("--concurrency", type=int, default=1, help="worker processes")
    p.add_argument("--access-log", action="store_true", help="log every request (off: it costs latency)")
    p = sub.add_parser("submit", help="upload a dataset to a server, augment it there, download the result")
    p.add_argument("source", help="source dataset (zarr directory or zip)")
    _server_args(p)
    p.add_argument("--describe", metavar="SPEC.yaml")
    _add_augment_args(p, export=True)
    _hide_workers(p)
    p.add_argument("--out", help="with --wait: unpack the augmented dataset here")
    p = sub.add_parser("submit-train", help="train DP3 on a server, on an uploaded dataset or an augment job's output")
    _server_args(p)
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--dataset", metavar="DATASET_ID", help="an uploaded dataset")
    source.add_argument("--augment-job", metavar="JOB_ID", help="a succeeded augment job's output")
    p.set_defaults(request_flags=add_model_flags(p, TrainRequest))
    p = sub.add_parser("submit-evaluate", help="evaluate a train job's checkpoint in ManiSkill on a server")
    _server_args(p)
    p.add_argument("train_job", help="a succeeded train job's id")
    p.add_argument(
        "--dock",
        action="append",
        required=True,
        metavar="X,Y,YAW",
        help="a world base pose (m, m, rad); repeat for several docks",
    )
    p.set_defaults(request_flags=add_model_flags(p, EvaluateRequest, exclude=("docks",)))
    p = sub.add_parser("jobs", help="list your jobs on a server")
    _server_args(p, wait=False)
    p.add_argument("--state", choices=[str(s) for s in JobState])
    p.add_argument("--limit", type=int, default=20)
    return {
        "serve": cmd_serve,
        "submit": cmd_submit,
        "submit-train": cmd_submit_train,
        "submit-evaluate": cmd_submit_evaluate,
        "jobs": cmd_jobs,
    }


def _server_args(p, wait: bool = True) -> None:
    p.add_argument("--server", required=True, help="e.g. http://127.0.0.1:8000")
    p.add_argument(
        "--token", default=os.environ.get("DOCKANYWHERE_TOKEN"), help="API token (default: $DOCKANYWHERE_TOKEN)"
    )
    if wait:
        p.add_argument("--wait", action="store_true", help="poll with a progress bar until the job ends")


def _hide_workers(p) -> None:
    """``--workers`` comes with the augment flags, but the server's workers do the work: refuse it."""
    for action in p._actions:  # noqa: SLF001 (argparse has no public way to change an added flag)
        if "--workers" in action.option_strings:
            action.help, action.default = argparse.SUPPRESS, None


def worker_command(concurrency: int = 1) -> list[str]:
    """The command line of a worker process consuming every queue."""
    return [
        sys.executable,
        "-m",
        "celery",
        "-A",
        "dockanywhere.worker.app",
        "worker",
        "-Q",
        "augment,train,sim",
        "--concurrency",
        str(concurrency),
        "--loglevel",
        "INFO",
        "--without-mingle",
        "--without-gossip",
    ]


def embedded_worker_env(environ: Mapping[str, str], ready: Path) -> dict[str, str]:
    """The environment of the worker ``serve`` starts: serve's own, less the API tokens (a worker parses
    uploaded files and needs none), plus where to announce it is ready and whose death ends it."""
    env = {k: v for k, v in environ.items() if k != "DOCKANYWHERE_API_TOKENS"}
    return env | {"DOCKANYWHERE_WORKER_READY_FILE": str(ready), "DOCKANYWHERE_WORKER_PARENT_PID": str(os.getpid())}


def _embedded_worker_setup(idle: bool = True) -> None:
    """In the forked child, before exec: the worker ends with ``serve`` and, if ``idle``, runs on idle
    CPU only.

    Its own process group, so that ending it after ``serve`` died takes its pool processes and nothing else.
    """
    os.setsid()
    _die_with_parent()
    if idle:
        _background_priority()


def _die_with_parent() -> None:
    """Ask the kernel for SIGTERM when ``serve`` dies, even by SIGKILL: an orphaned worker would go
    on taking jobs beside the one the next ``serve`` starts, and never stop (Linux only)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def _background_priority() -> None:
    """Run the worker beside the API on idle CPU only.

    On a small machine its planning would otherwise stall the API's answers to pollers (measured: p99
    65-70 ms at nice 10 while a job ran, against ~20 ms idle). SCHED_IDLE yields to any normal
    process, nice 10 only weighs less; where SCHED_IDLE is refused, nice 19 is the next best.
    """
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        os.nice(19)


def _exit_on_signal(signum, _frame) -> None:
    raise SystemExit(128 + signum)


def cmd_serve(args) -> int:
    import uvicorn

    from .http_limits import bounded_head_protocol
    from .main import create_app
    from .settings import get_settings

    settings = get_settings()
    if not settings.api_tokens:
        raise ValueError("no API tokens: set DOCKANYWHERE_API_TOKENS=token1,token2")
    worker = args.worker if args.worker is not None else settings.redis_url is None
    supervisor = None
    if worker:
        from .supervisor import WorkerSupervisor

        ready = settings.data_dir / "run" / f"worker-{os.getpid()}.ready"
        ready.unlink(missing_ok=True)
        settings = settings.model_copy(update={"worker_ready_file": ready})
        supervisor = WorkerSupervisor(
            worker_command(args.concurrency),
            env=embedded_worker_env(os.environ, ready),
            preexec_fn=functools.partial(_embedded_worker_setup, settings.embedded_worker_priority == "idle"),
            # also when the worker died without its shutdown signal: a stale file would say "ready"
            on_exit=lambda: ready.unlink(missing_ok=True),
        ).start()
    # uvicorn re-raises the SIGTERM/SIGINT it caught once it has shut down; with the default handler
    # that kills this process before `finally` could stop the worker, leaving it orphaned.
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, _exit_on_signal)
    try:
        uvicorn.run(
            create_app(settings),
            host=args.host,
            port=args.port,
            log_level="info",
            access_log=args.access_log,
            http=bounded_head_protocol(settings.max_header_bytes),
        )
    finally:
        if supervisor is not None:
            supervisor.stop()
    return 0


def _docks(texts: list[str]) -> list[list[float]]:
    from dockanywhere.core.docks.proposals import parse_dock

    return [parse_dock(t).tolist() for t in texts]


@contextlib.contextmanager
def _as_user_errors(server: str) -> Iterator[None]:
    """A request the API refused, or a server that cannot be reached, is the user's to fix: a
    ValueError, which the core CLI prints as one line."""
    import httpx

    from .client import ClientError

    try:
        yield
    except ClientError as e:
        raise ValueError(str(e)) from None
    except httpx.HTTPError as e:
        raise ValueError(f"{server}: {type(e).__name__}: {e}") from None


def cmd_submit(args) -> int:
    with _as_user_errors(args.server):
        return _submit(args)


def _need_token(args) -> None:
    if not args.token:
        raise ValueError("no API token: pass --token or set DOCKANYWHERE_TOKEN")


def _wait(c, job_id: str) -> dict:
    """Poll with a progress bar until the job ends; its final record, or ValueError if it did not succeed."""
    from tqdm import tqdm

    with tqdm(total=1.0, unit="job", bar_format="{l_bar}{bar}| {postfix}") as bar:

        def update(j: dict) -> None:
            bar.n = j["progress"]
            bar.set_postfix_str(f"{j['state']}: {j['stage']}")
            bar.refresh()

        final = c.wait(job_id, poll_s=0.5, on_update=update)
    if final["state"] != JobState.SUCCEEDED:
        raise ValueError(f"job {job_id} {final['state']}: {final['error'] or final['stage']}")
    return final


def _remote(args, queue) -> int:
    """Queue one job with ``queue(client)``; print its id, or with --wait its result as JSON."""
    import json

    from .client import Client

    _need_token(args)
    with _as_user_errors(args.server), Client(args.server, args.token) as c:
        job = queue(c)
        print(f"job {job['id']} queued", file=sys.stderr)
        print(json.dumps(_wait(c, job["id"])["result"]) if getattr(args, "wait", False) else job["id"])
    return 0


def cmd_submit_train(args) -> int:
    from dockanywhere.core.request.flags import values_from_args

    settings = values_from_args(args, args.request_flags)
    return _remote(args, lambda c: c.train(args.dataset, args.augment_job, **settings))


def cmd_submit_evaluate(args) -> int:
    from dockanywhere.core.request.flags import values_from_args

    docks = _docks(args.dock)
    return _remote(args, lambda c: c.evaluate(args.train_job, docks, **values_from_args(args, args.request_flags)))


def cmd_jobs(args) -> int:
    from .client import Client

    _need_token(args)
    with _as_user_errors(args.server), Client(args.server, args.token) as c:
        page = c.jobs(state=args.state, limit=args.limit)
    for j in page["items"]:
        print(
            f"{j['id']}  {j['kind']:<8}  {j['state']:<9}  {round(100 * j['progress']):>3}%  {j['error'] or j['stage']}"
        )
    print(f"{len(page['items'])} of {page['total']} jobs", file=sys.stderr)
    return 0


def _submit(args) -> int:
    from dockanywhere.core.cli import augment_request

    from .client import Client

    _need_token(args)
    if args.workers is not None:
        raise ValueError("--workers: not for submit (the server's workers augment; see DOCKANYWHERE_* settings)")
    if args.out and not args.wait:
        raise ValueError("--out needs --wait")
    request = augment_request(args).request_json()
    with Client(args.server, args.token) as c:
        ds = c.upload_dataset(args.source, args.describe)
        job = c.augment(ds["id"], **request)
        print(f"dataset {ds['id']}, job {job['id']} queued", file=sys.stderr)
        if not args.wait:
            print(job["id"])
            return 0
        final = _wait(c, job["id"])
        if args.out:
            c.download_dataset(job["id"], args.out)
            print(f"wrote {args.out}: {final['result']['episodes']} episodes")
    return 0


if __name__ == "__main__":  # python -m dockanywhere.service.cli: the same command as `dockanywhere`
    from dockanywhere.core.cli import main

    sys.exit(main())
