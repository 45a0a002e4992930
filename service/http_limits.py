"""The HTTP server's own bound on request heads, below the application.

httptools (uvicorn's fast parser) has no header size limit: it accumulates a header of any length in
memory before the application sees it, so the ASGI check in ``api/limits.py`` alone would answer a
1 GB ``Authorization`` header with a 431 only after reading all of it. This protocol counts the bytes
a connection receives while a request's head is incomplete and closes it with a 431 once they exceed
the limit by more than one socket read (a read may carry the start of the body after the head).
"""

from __future__ import annotations

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

# asyncio's selector transports read at most 256 KiB at a time
READ_SLACK_BYTES = 256 * 1024


class BoundedHeadProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with a bound on the bytes of a request head (``max_head_bytes``)."""

    max_head_bytes = 16 * 1024
    _head_done = False
    _head_bytes = 0

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._head_done, self._head_bytes = False, 0

    def on_headers_complete(self) -> None:
        self._head_done = True
        super().on_headers_complete()

    def data_received(self, data: bytes) -> None:
        if not self._head_done:
            self._head_bytes += len(data)
            if self._head_bytes > self.max_head_bytes + READ_SLACK_BYTES:
                self._refuse()
                return
        super().data_received(data)

    def _refuse(self) -> None:
        msg = f"request head over {self.max_head_bytes} bytes (DOCKANYWHERE_MAX_HEADER_BYTES)".encode()
        self.transport.write(
            b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-type: text/plain; charset=utf-8\r\n"
            + b"content-length: "
            + str(len(msg)).encode()
            + b"\r\nconnection: close\r\n\r\n"
            + msg
        )
        self.transport.close()


def bounded_head_protocol(max_head_bytes: int) -> type[BoundedHeadProtocol]:
    """The protocol class ``uvicorn.run(http=...)`` takes, refusing heads over ``max_head_bytes``."""
    return type("BoundedHeadProtocol", (BoundedHeadProtocol,), {"max_head_bytes": max_head_bytes})
