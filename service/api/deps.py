"""Annotated dependencies: the app's shared state and the caller's identity."""

from __future__ import annotations

import hmac
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from ..queue import FIRST_TASK, Dispatcher
from ..records import JobRecord, Records
from ..settings import Settings
from ..storage import ObjectStore
from ..vocabulary import JobKind

log = logging.getLogger(__name__)


class RecentRequests:
    """Keys asked for within the last ``ttl_s`` (thread-safe): work queued for one is not queued again."""

    def __init__(self, ttl_s: float) -> None:
        self.ttl_s = ttl_s
        self._seen: dict[object, float] = {}
        self._lock = threading.Lock()

    def first(self, key: object) -> bool:
        """True when ``key`` was not asked for within ``ttl_s`` (and it now counts as asked)."""
        now = time.monotonic()
        with self._lock:
            self._seen = {k: t for k, t in self._seen.items() if now - t < self.ttl_s}
            if key in self._seen:
                return False
            self._seen[key] = now
            return True

    def forget(self, key: object) -> None:
        with self._lock:
            self._seen.pop(key, None)


# A viewer a worker is making is asked for again (every Retry-After) until it exists; one task each
# this long, so that a worker that died meanwhile is replaced.
VIEWER_REQUEST_TTL_S = 120.0


@dataclass
class AppState:
    """What every request handler may use; built once in the app's lifespan."""

    settings: Settings
    records: Records
    store: ObjectStore
    dispatcher: Dispatcher
    viewer_requests: RecentRequests = field(default_factory=lambda: RecentRequests(VIEWER_REQUEST_TTL_S))

    def enqueue(self, job: JobRecord) -> bool:
        """Send the job's first task and stamp it; False when the broker is unreachable (the job
        stays queued, and the next start-up redelivers it)."""
        try:
            self.dispatcher.send(FIRST_TASK[JobKind(job.kind)], job.id)
        except Exception as e:
            log.warning("job %s: broker unreachable, it stays queued for redelivery: %s", job.id, e)
            return False
        self.records.mark_enqueued(job.id)
        return True


# async: dependencies that do no I/O run on the event loop instead of a thread-pool hop each.
async def get_state(request: Request) -> AppState:
    return request.app.state.dockanywhere


StateDep = Annotated[AppState, Depends(get_state)]
bearer = HTTPBearer(auto_error=False, description="an API token from DOCKANYWHERE_API_TOKENS")


def token_owner(state: AppState, token: str) -> str | None:
    """The owner of ``token`` when it is one of the configured tokens, else None."""
    given = token.encode()
    # compare with every token so the time taken does not reveal which one nearly matched
    owners = [owner for secret, owner in state.settings.token_owners() if hmac.compare_digest(given, secret.encode())]
    return owners[0] if owners else None


def token_matches(state: AppState, token: str) -> bool:
    """Whether ``token`` is one of the configured tokens."""
    return token_owner(state, token) is not None


async def current_owner(state: StateDep, creds: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> str:
    """The owner id of the bearer token; 401 without a valid one."""
    if creds is None or creds.scheme.lower() != "bearer":
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing bearer token (Authorization: Bearer <token>)",
            headers={"WWW-Authenticate": "Bearer"},
        )
    owner = token_owner(state, creds.credentials)
    if owner is None:
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "invalid API token", headers={"WWW-Authenticate": "Bearer"})
    return owner


OwnerDep = Annotated[str, Depends(current_owner)]
