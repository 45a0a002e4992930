"""Refuse oversized request headers and bodies (bodies while they stream in), before any parsing."""

from __future__ import annotations

import json

from starlette.types import ASGIApp, Message, Receive, Scope, Send


class BodyTooLarge(Exception):
    pass


def upload_over_limit(limit: int) -> str:
    """The one message of every 413: the same limit, whichever check caught it."""
    return f"upload over the limit of {limit} bytes (DOCKANYWHERE_MAX_UPLOAD_BYTES)"


class BodySizeLimit:
    """ASGI middleware: 413 when ``Content-Length`` or the bytes actually received exceed ``max_bytes``.

    Counting received bytes matters for chunked uploads that declare no length.
    """

    def __init__(self, app: ASGIApp, max_bytes: int, quoted_limit: int | None = None) -> None:
        # quoted_limit: the upload limit a user is told (the body may carry a little framing beyond it)
        self.app, self.max_bytes, self.quoted = app, max_bytes, quoted_limit or max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in ("POST", "PUT", "PATCH"):
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_bytes:
            await self._refuse(send)
            return
        seen = 0
        over = refused = False

        async def counting_receive() -> Message:
            nonlocal seen, over
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    over = True
                    raise BodyTooLarge
            return message

        async def guarded_send(message: Message) -> None:
            # The app may turn our exception into its own error response (FastAPI
            # answers 400 to a body it could not parse): answer 413 instead.
            nonlocal refused
            if not over:
                await send(message)
            elif not refused:
                refused = True
                await self._refuse(send)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except BodyTooLarge:
            if not refused:
                await self._refuse(send)

    async def _refuse(self, send: Send) -> None:
        for message in _json_response(413, upload_over_limit(self.quoted)):
            await send(message)


def _json_response(status: int, detail: str) -> tuple[Message, Message]:
    body = json.dumps({"detail": detail}).encode()
    start: Message = {
        "type": "http.response.start",
        "status": status,
        "headers": [
            (b"content-type", b"application/json"),
            (b"content-length", str(len(body)).encode()),
            (b"connection", b"close"),
        ],
    }
    return start, {"type": "http.response.body", "body": body}


class HeaderLimits:
    """ASGI middleware: 431 when the request's headers take more than ``max_bytes`` in all, and 400 for
    a repeated ``Authorization`` header (which of two credentials is meant is ambiguous: RFC 9110 allows
    no list there, and servers that pick one disagree on which)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            refusal = self._refusal(scope["headers"])
            if refusal is not None:
                for message in _json_response(*refusal):
                    await send(message)
                return
        await self.app(scope, receive, send)

    def _refusal(self, headers: list[tuple[bytes, bytes]]) -> tuple[int, str] | None:
        size = sum(len(k) + len(v) + 4 for k, v in headers)
        if size > self.max_bytes:
            limit = f"the limit of {self.max_bytes} (DOCKANYWHERE_MAX_HEADER_BYTES)"
            return 431, f"request headers take {size} bytes, over {limit}"
        if sum(1 for k, _ in headers if k.lower() == b"authorization") > 1:
            return 400, "more than one Authorization header: send one"
        return None
