"""An ASGI middleware that refuses request bodies over a size: by their ``Content-Length`` before reading, and
by the bytes actually streamed (a chunked body, or one longer than it said) while reading. The body, once under
the limit, is handed on whole to the application."""

from __future__ import annotations

import json

MAX_BODY_BYTES = 64 * 1024


async def _reply(send, status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})


class BodyLimit:
    """Wrap ``app``: bodies over ``limit`` bytes answer 413 and never reach it."""

    def __init__(self, app, limit: int = MAX_BODY_BYTES):
        self.app, self.limit = app, int(limit)

    def _too_large(self) -> str:
        return f"request body over {self.limit} bytes ({self.limit / 1024:g} KiB)"

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared < 0:
                    return await _reply(send, 400, f"Content-Length {value.decode(errors='replace')!r} is not a size")
                if declared > self.limit:
                    return await _reply(send, 413, self._too_large())
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] == "http.disconnect":
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.limit:
                return await _reply(send, 413, self._too_large())
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        sent = False

        async def replay():
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)
