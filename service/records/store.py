"""Durable dataset and job records on sqlite (one machine) or PostgreSQL (several).

Every state change is one UPDATE whose WHERE clause names the states it may leave, so an API process
and any number of workers can race on the same job without a lost update: whoever commits first wins
and the loser sees `False`. On sqlite, write transactions start with BEGIN IMMEDIATE (they take the
write lock before reading), WAL lets readers go on meanwhile, and a busy timeout makes writers queue.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import fields
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, cast

from sqlalchemy import (
    Connection,
    Engine,
    Table,
    bindparam,
    case,
    create_engine,
    event,
    func,
    literal,
    select,
    text,
    update,
)
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.engine import make_url
from sqlalchemy.pool import StaticPool

from ..vocabulary import ACTIVE_STATES, JobState
from .models import (
    INSPECT_STATES,
    JOB_KINDS,
    JOB_STATES,
    Base,
    DatasetRow,
    JobPartRow,
    JobRow,
    JobStepRow,
    UTCDateTime,
)
from .schemas import DatasetRecord, JobRecord, new_id

# the ORM types __table__ as a FromClause; these are Tables
DATASETS = cast(Table, DatasetRow.__table__)
JOBS = cast(Table, JobRow.__table__)
# Built once: the status poll is the hot path, and building a select per call costs as much as running it.
_JOB_BY_ID = select(JOBS).where(JOBS.c.id == bindparam("id"))
_JOB_OF_OWNER = _JOB_BY_ID.where(JOBS.c.owner == bindparam("owner"))
PARTS = cast(Table, JobPartRow.__table__)
STEPS = cast(Table, JobStepRow.__table__)
MAX_PAGE = 1000
# the databases count rows in signed 64 bits; no listing is anywhere near this long
MAX_OFFSET = 2**31 - 1
MAX_ERROR_CHARS = 4000
MAX_STAGE_CHARS = 64
_WRITE = "dockanywhere_write"
# Serialises table creation when several processes start against one fresh PostgreSQL database.
_CREATE_LOCK_KEY = 0x646F636B


def normalise_database_url(url: str) -> str:
    """Map `postgres://` and `postgresql://` onto the installed psycopg 3 driver; others unchanged."""
    for plain in ("postgres://", "postgresql://"):
        if url.startswith(plain):
            return "postgresql+psycopg://" + url[len(plain) :]
    return url


def _now() -> datetime:
    return datetime.now(UTC)


def _json(value: Any, what: str) -> Any:
    # Fail here with a clear message rather than deep in a driver (PostgreSQL JSON has no NaN).
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be JSON-serialisable without NaN/inf: {exc}") from exc
    return value


def _page(limit: int, offset: int) -> None:
    if not 1 <= limit <= MAX_PAGE:
        raise ValueError(f"limit must be between 1 and {MAX_PAGE}, got {limit}")
    if not 0 <= offset <= MAX_OFFSET:
        raise ValueError(f"offset must be between 0 and {MAX_OFFSET}, got {offset}")


def _sqlite_engine(url: str, busy_timeout_s: float, echo: bool) -> Engine:
    database = make_url(url).database
    in_memory = database in (None, "", ":memory:")
    if database and not in_memory:
        Path(database).parent.mkdir(parents=True, exist_ok=True)
    engine = create_engine(
        url,
        echo=echo,
        # a local file never drops a connection: no pre-ping round trip on every checkout
        pool_pre_ping=False,
        # one connection per API thread (anyio's pool has 40), so checkouts never reopen files
        **({} if in_memory else {"pool_size": 40, "max_overflow": 8}),
        # One in-memory database must be one shared connection, or each checkout would see an empty one.
        poolclass=StaticPool if in_memory else None,
        connect_args={"check_same_thread": False, "timeout": busy_timeout_s},
    )

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn: Any, _record: Any) -> None:
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves, see _on_begin
        cursor = dbapi_conn.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA busy_timeout={int(busy_timeout_s * 1000)}")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn: Connection) -> None:
        # A deferred transaction that reads and then writes can fail at once with SQLITE_BUSY
        # (the busy timeout does not apply to the lock upgrade); IMMEDIATE takes the lock up front.
        mode = "IMMEDIATE" if conn.get_execution_options().get(_WRITE) else "DEFERRED"
        conn.exec_driver_sql(f"BEGIN {mode}")

    return engine


class Records:
    """Dataset and job records behind one SQLAlchemy engine; creates its tables if they are missing.

    `url` is any SQLAlchemy URL for sqlite or PostgreSQL (`postgresql://` uses psycopg 3). All methods
    are safe to call from several threads and processes at once; returned records are detached copies.
    Pooled connections must not cross a fork: create the Records in the process that uses it, or call
    `dispose()` in a forked child before its first call.
    """

    def __init__(self, url: str, *, busy_timeout_s: float = 30.0, echo: bool = False):
        self.url = normalise_database_url(url)
        backend = make_url(self.url).get_backend_name()
        if backend == "sqlite":
            self.engine = _sqlite_engine(self.url, busy_timeout_s, echo)
        elif backend == "postgresql":
            self.engine = create_engine(self.url, echo=echo, pool_pre_ping=True, connect_args={"connect_timeout": 5})
        else:
            raise ValueError(f"unsupported database {backend!r}: use sqlite or postgresql")
        self.dialect = backend
        self._create_tables()

    def __repr__(self) -> str:
        return f"Records({self.engine.url.render_as_string(hide_password=True)!r})"

    @contextmanager
    def _tx(self, write: bool = False) -> Iterator[Connection]:
        with self.engine.connect() as conn:
            conn.execution_options(**{_WRITE: write})
            with conn.begin():
                yield conn

    def _create_tables(self) -> None:
        with self._tx(write=True) as conn:
            if self.dialect == "postgresql":
                conn.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": _CREATE_LOCK_KEY})
            Base.metadata.create_all(conn)

    def ping(self) -> None:
        """Run `SELECT 1`; raises (sqlalchemy.exc.OperationalError) if the database is unreachable."""
        with self.engine.connect() as conn:
            conn.execute(text("SELECT 1"))

    def dispose(self) -> None:
        """Close pooled connections (call before the process exits or forks)."""
        self.engine.dispose()

    # ----- datasets -----

    def create_dataset(
        self,
        owner: str,
        name: str,
        storage_key: str,
        size_bytes: int,
        summary: dict[str, Any],
        *,
        dataset_id: str | None = None,
        inspect: dict[str, Any] | None = None,
        inspect_state: str = "pending",
    ) -> DatasetRecord:
        """Insert a dataset record (give `dataset_id` when the storage key was derived from it)."""
        if not name or len(name) > 255:
            raise ValueError("dataset name must be 1 to 255 characters")
        if inspect_state not in INSPECT_STATES:
            raise ValueError(f"inspect_state must be one of {', '.join(INSPECT_STATES)}, got {inspect_state!r}")
        record = DatasetRecord(
            id=dataset_id or new_id(),
            owner=owner,
            name=name,
            created_at=_now(),
            size_bytes=int(size_bytes),
            storage_key=storage_key,
            summary=_json(summary, "summary"),
            inspect=_json(inspect, "inspect"),
            inspect_state=inspect_state,
        )
        with self._tx(write=True) as conn:
            conn.execute(DATASETS.insert().values(**_fields(record)))
        return record

    def get_dataset(self, owner: str, dataset_id: str) -> DatasetRecord | None:
        """The dataset, or None when it does not exist or belongs to another owner."""
        query = select(DATASETS).where(DATASETS.c.id == dataset_id, DATASETS.c.owner == owner)
        with self._tx() as conn:
            row = conn.execute(query).mappings().first()
        return DatasetRecord(**row) if row else None

    def dataset_exists(self, dataset_id: str) -> bool:
        """Whether the dataset's record is there (a worker asks before it works on an upload)."""
        with self._tx() as conn:
            return conn.execute(select(DATASETS.c.id).where(DATASETS.c.id == dataset_id)).first() is not None

    def list_datasets(self, owner: str, limit: int = 50, offset: int = 0) -> tuple[list[DatasetRecord], int]:
        """The owner's datasets, newest first, and how many there are in all."""
        _page(limit, offset)
        where = DATASETS.c.owner == owner
        query = (
            select(DATASETS)
            .where(where)
            .order_by(DATASETS.c.created_at.desc(), DATASETS.c.id.desc())
            .limit(limit)
            .offset(offset)
        )
        with self._tx() as conn:
            rows = conn.execute(query).mappings().all()
            total = conn.execute(select(func.count()).select_from(DATASETS).where(where)).scalar_one()
        return [DatasetRecord(**r) for r in rows], total

    def set_dataset_inspect(self, dataset_id: str, inspect: dict[str, Any] | None, state: str) -> bool:
        """Store the inspection result and its state; False if there is no such dataset."""
        if state not in INSPECT_STATES:
            raise ValueError(f"inspect state must be one of {', '.join(INSPECT_STATES)}, got {state!r}")
        stmt = (
            update(DATASETS)
            .where(DATASETS.c.id == dataset_id)
            .values(inspect=_json(inspect, "inspect"), inspect_state=state)
        )
        with self._tx(write=True) as conn:
            return conn.execute(stmt).rowcount == 1

    def delete_dataset(self, owner: str, dataset_id: str) -> DatasetRecord | None:
        """Delete the owner's dataset record and return it (its stored objects are the caller's to delete)."""
        where = (DATASETS.c.id == dataset_id, DATASETS.c.owner == owner)
        with self._tx(write=True) as conn:
            row = conn.execute(select(DATASETS).where(*where)).mappings().first()
            if row is not None:
                conn.execute(DATASETS.delete().where(*where))
        return DatasetRecord(**row) if row else None

    # ----- jobs: creation and reading -----

    def create_job(
        self, owner: str, kind: str, params: dict[str, Any], parts_total: int = 1, *, job_id: str | None = None
    ) -> JobRecord:
        """Insert a queued job."""
        if kind not in JOB_KINDS:
            raise ValueError(f"job kind must be one of {', '.join(JOB_KINDS)}, got {kind!r}")
        if parts_total < 1:
            raise ValueError(f"parts_total must be >= 1, got {parts_total}")
        record = JobRecord(
            id=job_id or new_id(),
            owner=owner,
            kind=kind,
            state=JobState.QUEUED,
            progress=0.0,
            stage="queued",
            error=None,
            params=_json(params, "params"),
            result=None,
            created_at=_now(),
            started_at=None,
            finished_at=None,
            enqueued_at=None,
            attempts=0,
            parts_total=parts_total,
            heartbeat_at=None,
        )
        with self._tx(write=True) as conn:
            conn.execute(JOBS.insert().values(**_fields(record)))
        return record

    def get_job(self, owner: str, job_id: str) -> JobRecord | None:
        """The job, or None when it does not exist or belongs to another owner."""
        return self._one_job(_JOB_OF_OWNER, {"id": job_id, "owner": owner})

    def get_job_any(self, job_id: str) -> JobRecord | None:
        """The job whoever owns it (for workers, which act on behalf of every owner)."""
        return self._one_job(_JOB_BY_ID, {"id": job_id})

    def _one_job(self, query, params: dict[str, str]) -> JobRecord | None:
        # a single-row read needs no explicit transaction: one statement is atomic on its own
        with self.engine.connect() as conn:
            row = conn.execute(query, params).mappings().first()
        return JobRecord(**row) if row else None

    def list_jobs(
        self, owner: str, state: str | None = None, limit: int = 50, offset: int = 0
    ) -> tuple[list[JobRecord], int]:
        """The owner's jobs (optionally in one state), newest first, and how many match in all."""
        _page(limit, offset)
        where = [JOBS.c.owner == owner]
        if state is not None:
            if state not in JOB_STATES:
                raise ValueError(f"job state must be one of {', '.join(JOB_STATES)}, got {state!r}")
            where.append(JOBS.c.state == state)
        query = (
            select(JOBS).where(*where).order_by(JOBS.c.created_at.desc(), JOBS.c.id.desc()).limit(limit).offset(offset)
        )
        with self._tx() as conn:
            rows = conn.execute(query).mappings().all()
            total = conn.execute(select(func.count()).select_from(JOBS).where(*where)).scalar_one()
        return [JobRecord(**r) for r in rows], total

    def count_active_jobs(self, owner: str) -> int:
        """How many of the owner's jobs are queued or running (for the per-token quota)."""
        query = select(func.count()).select_from(JOBS).where(JOBS.c.owner == owner, JOBS.c.state.in_(ACTIVE_STATES))
        with self._tx() as conn:
            return int(conn.execute(query).scalar_one())

    def active_jobs(self, owner: str) -> list[JobRecord]:
        """The owner's queued and running jobs."""
        query = select(JOBS).where(JOBS.c.owner == owner, JOBS.c.state.in_(ACTIVE_STATES))
        with self._tx() as conn:
            return [JobRecord(**r) for r in conn.execute(query).mappings().all()]

    def expired(self, older_than_s: float, limit: int = MAX_PAGE) -> tuple[list[JobRecord], list[DatasetRecord]]:
        """Finished jobs and datasets older than `older_than_s` (by finish and upload time), for retention."""
        cutoff = literal(_now() - timedelta(seconds=older_than_s), UTCDateTime())
        jobs = select(JOBS).where(JOBS.c.state.not_in(ACTIVE_STATES), JOBS.c.finished_at < cutoff).limit(limit)
        datasets = select(DATASETS).where(DATASETS.c.created_at < cutoff).limit(limit)
        with self._tx() as conn:
            return (
                [JobRecord(**r) for r in conn.execute(jobs).mappings().all()],
                [DatasetRecord(**r) for r in conn.execute(datasets).mappings().all()],
            )

    def delete_job(self, job_id: str) -> bool:
        """Delete a finished job's record (its parts and leases go with it); False if none or still active."""
        with self._tx(write=True) as conn:
            return (
                conn.execute(JOBS.delete().where(JOBS.c.id == job_id, JOBS.c.state.not_in(ACTIVE_STATES))).rowcount == 1
            )

    # ----- jobs: guarded transitions -----

    def _transition(self, job_id: str, from_states: tuple[str, ...], **values: Any) -> bool:
        stmt = update(JOBS).where(JOBS.c.id == job_id, JOBS.c.state.in_(from_states)).values(**values)
        with self._tx(write=True) as conn:
            return conn.execute(stmt).rowcount == 1

    def mark_running(self, job_id: str) -> bool:
        """queued/running -> running: count an attempt, set started_at the first time. False otherwise."""
        now = _now()
        return self._transition(
            job_id,
            ACTIVE_STATES,
            state=JobState.RUNNING,
            stage="starting",
            attempts=JOBS.c.attempts + 1,
            heartbeat_at=now,
            started_at=func.coalesce(JOBS.c.started_at, literal(now, UTCDateTime())),
        )

    def update_progress(self, job_id: str, progress: float, stage: str) -> bool:
        """Record progress (clamped to [0, 1], kept if lower than what is recorded) while the job is active;
        False means stop: cancelled or over."""
        if math.isnan(progress):
            raise ValueError("progress must be a number, got NaN")
        value = literal(min(max(float(progress), 0.0), 1.0))
        # never backwards: parts report out of order, and a retried step starts its own count at 0
        return self._transition(
            job_id,
            ACTIVE_STATES,
            progress=case((JOBS.c.progress < value, value), else_=JOBS.c.progress),
            stage=stage[:MAX_STAGE_CHARS],
            heartbeat_at=_now(),
        )

    def heartbeat(self, job_id: str) -> bool:
        """Note that a worker is still on the job; False if the job is no longer active."""
        return self._transition(job_id, ACTIVE_STATES, heartbeat_at=_now())

    def mark_succeeded(self, job_id: str, result: dict[str, Any]) -> bool:
        """Active -> succeeded with its result; False if it was cancelled or had already finished."""
        now = _now()
        return self._transition(
            job_id,
            ACTIVE_STATES,
            state=JobState.SUCCEEDED,
            progress=1.0,
            stage="done",
            error=None,
            result=_json(result, "result"),
            finished_at=now,
            heartbeat_at=now,
        )

    def mark_failed(self, job_id: str, error: str) -> bool:
        """Active -> failed with a (truncated) error message; False if it had already finished."""
        now = _now()
        return self._transition(
            job_id,
            ACTIVE_STATES,
            state=JobState.FAILED,
            error=error[:MAX_ERROR_CHARS],
            finished_at=now,
            heartbeat_at=now,
        )

    def cancel(self, owner: str, job_id: str) -> JobRecord | None:
        """Cancel the owner's active job; return the job as it is now (terminal jobs stay unchanged).

        None when the job does not exist or belongs to another owner.
        """
        mine = (JOBS.c.id == job_id, JOBS.c.owner == owner)
        stmt = (
            update(JOBS)
            .where(*mine, JOBS.c.state.in_(ACTIVE_STATES))
            .values(state=JobState.CANCELLED, finished_at=_now())
        )
        with self._tx(write=True) as conn:
            conn.execute(stmt)
            row = conn.execute(select(JOBS).where(*mine)).mappings().first()
        return JobRecord(**row) if row else None

    def mark_enqueued(self, job_id: str) -> bool:
        """Stamp the time the job was (re)sent to the broker; False if it is no longer active."""
        return self._transition(job_id, ACTIVE_STATES, enqueued_at=_now())

    def jobs_to_redeliver(self, older_than_s: float, limit: int = MAX_PAGE) -> list[JobRecord]:
        """Queued jobs last enqueued more than `older_than_s` ago, oldest first.

        A queued job never stamped by `mark_enqueued` counts from its creation: the process that created
        it may have died before reaching the broker.
        """
        cutoff = _now() - timedelta(seconds=older_than_s)
        sent = func.coalesce(JOBS.c.enqueued_at, JOBS.c.created_at)
        query = (
            select(JOBS)
            .where(JOBS.c.state == JobState.QUEUED, sent < literal(cutoff, UTCDateTime()))
            .order_by(JOBS.c.created_at, JOBS.c.id)
            .limit(limit)
        )
        with self._tx() as conn:
            return [JobRecord(**r) for r in conn.execute(query).mappings().all()]

    # ----- jobs: fan-in of parts -----

    def complete_part(self, job_id: str, part: int) -> int:
        """Record part `part` (0-based) of the job as done, idempotently; return how many distinct parts are.

        The job row is locked first, so of two workers finishing the last two parts at once exactly one
        sees the full count (a re-delivered part completing again also sees it: fan-in must be idempotent).
        """
        with self._tx(write=True) as conn:
            total = conn.execute(select(JOBS.c.parts_total).where(JOBS.c.id == job_id).with_for_update()).scalar()
            if total is None:
                raise LookupError(f"no job {job_id!r}")
            if not 0 <= part < total:
                raise ValueError(f"part must be in [0, {total}), got {part}")
            insert = pg_insert(PARTS) if self.dialect == "postgresql" else sqlite_insert(PARTS)
            conn.execute(insert.values(job_id=job_id, part=part, finished_at=_now()).on_conflict_do_nothing())
            count = select(func.count()).select_from(PARTS).where(PARTS.c.job_id == job_id)
            return int(conn.execute(count).scalar_one())

    def parts_done(self, job_id: str) -> set[int]:
        """The parts of the job recorded as done."""
        with self._tx() as conn:
            return set(conn.execute(select(PARTS.c.part).where(PARTS.c.job_id == job_id)).scalars())

    # ----- jobs: steps a worker is on (leases with heartbeats) -----

    def claim_step(self, job_id: str, step: str, holder: str, stale_s: float) -> bool:
        """Take the lease of the job's step for `holder`: free, already `holder`'s, or its heartbeat older than
        `stale_s` (its worker died). False while another worker's lease is live, or the job is not active."""
        now = _now()
        cutoff = now - timedelta(seconds=stale_s)
        with self._tx(write=True) as conn:
            state = conn.execute(select(JOBS.c.state).where(JOBS.c.id == job_id).with_for_update()).scalar()
            if state not in ACTIVE_STATES:
                return False
            row = conn.execute(select(STEPS).where(STEPS.c.job_id == job_id, STEPS.c.step == step)).mappings().first()
            if row is None:
                conn.execute(
                    STEPS.insert().values(job_id=job_id, step=step, holder=holder, heartbeat_at=now, progress=0.0)
                )
            elif row["holder"] == holder or row["heartbeat_at"] < cutoff:
                conn.execute(
                    update(STEPS)
                    .where(STEPS.c.job_id == job_id, STEPS.c.step == step)
                    .values(holder=holder, heartbeat_at=now)
                )
            else:
                return False
            conn.execute(update(JOBS).where(JOBS.c.id == job_id).values(heartbeat_at=now))
        return True

    def beat_step(self, job_id: str, step: str, holder: str, progress: float | None = None) -> bool:
        """Heartbeat the step `holder` leases (and the job); False when the job is no longer active or the
        lease was handed to another worker meanwhile."""
        now = _now()
        values: dict[str, Any] = {"heartbeat_at": now}
        if progress is not None:
            values["progress"] = min(max(float(progress), 0.0), 1.0)
        mine = (STEPS.c.job_id == job_id, STEPS.c.step == step, STEPS.c.holder == holder)
        with self._tx(write=True) as conn:
            held = conn.execute(update(STEPS).where(*mine).values(**values)).rowcount == 1
            active = (
                conn.execute(
                    update(JOBS).where(JOBS.c.id == job_id, JOBS.c.state.in_(ACTIVE_STATES)).values(heartbeat_at=now)
                ).rowcount
                == 1
            )
        return held and active

    def release_step(self, job_id: str, step: str, holder: str) -> None:
        """Drop `holder`'s lease of the step (done, or given up)."""
        with self._tx(write=True) as conn:
            conn.execute(STEPS.delete().where(STEPS.c.job_id == job_id, STEPS.c.step == step, STEPS.c.holder == holder))

    def live_steps(self, job_id: str, stale_s: float) -> dict[str, float]:
        """The job's leased steps whose heartbeat is fresher than `stale_s`, with their own progress."""
        cutoff = _now() - timedelta(seconds=stale_s)
        query = select(STEPS.c.step, STEPS.c.progress).where(
            STEPS.c.job_id == job_id, STEPS.c.heartbeat_at >= literal(cutoff, UTCDateTime())
        )
        with self._tx() as conn:
            return {r.step: r.progress for r in conn.execute(query)}

    def take_stale_steps(self, stale_s: float, limit: int = MAX_PAGE) -> list[tuple[str, str]]:
        """Remove and return (job id, step) of every lease whose heartbeat is older than `stale_s` on an
        active job; leases of finished jobs are dropped too. Of several reapers, each lease goes to one."""
        cutoff = literal(_now() - timedelta(seconds=stale_s), UTCDateTime())
        taken: list[tuple[str, str]] = []
        with self._tx(write=True) as conn:
            ended = select(JOBS.c.id).where(JOBS.c.state.not_in(ACTIVE_STATES))
            conn.execute(STEPS.delete().where(STEPS.c.job_id.in_(ended)))
            rows = conn.execute(
                select(STEPS.c.job_id, STEPS.c.step).where(STEPS.c.heartbeat_at < cutoff).limit(limit).with_for_update()
            ).all()
            for job_id, step in rows:
                gone = conn.execute(
                    STEPS.delete().where(STEPS.c.job_id == job_id, STEPS.c.step == step, STEPS.c.heartbeat_at < cutoff)
                ).rowcount
                if gone:
                    taken.append((job_id, step))
        return taken

    def idle_jobs(self, idle_s: float, limit: int = MAX_PAGE) -> list[JobRecord]:
        """Active jobs nobody has touched for `idle_s`: no heartbeat and no (re)send since, oldest first."""
        cutoff = literal(_now() - timedelta(seconds=idle_s), UTCDateTime())
        sent = func.coalesce(JOBS.c.enqueued_at, JOBS.c.created_at)
        query = (
            select(JOBS)
            .where(JOBS.c.state.in_(ACTIVE_STATES), sent < cutoff, func.coalesce(JOBS.c.heartbeat_at, sent) < cutoff)
            .order_by(JOBS.c.created_at, JOBS.c.id)
            .limit(limit)
        )
        with self._tx() as conn:
            return [JobRecord(**r) for r in conn.execute(query).mappings().all()]

    def take_idle_job(self, job_id: str, idle_s: float) -> bool:
        """Stamp the job as re-sent now if it is still idle; True for the one caller (of several reapers)
        whose stamp landed, which then re-sends its steps."""
        cutoff = literal(_now() - timedelta(seconds=idle_s), UTCDateTime())
        sent = func.coalesce(JOBS.c.enqueued_at, JOBS.c.created_at)
        stmt = (
            update(JOBS)
            .where(
                JOBS.c.id == job_id,
                JOBS.c.state.in_(ACTIVE_STATES),
                sent < cutoff,
                func.coalesce(JOBS.c.heartbeat_at, sent) < cutoff,
            )
            .values(enqueued_at=_now())
        )
        with self._tx(write=True) as conn:
            return conn.execute(stmt).rowcount == 1


def _fields(record: DatasetRecord | JobRecord) -> dict[str, Any]:
    return {f.name: getattr(record, f.name) for f in fields(record)}
