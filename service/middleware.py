"""ASGI middleware: the bearer-token gate (401), the request size limit (413), and the
request log and latency metric."""
from __future__ import annotations

import hmac
import json
import logging
import re
import time

log = logging.getLogger("icedrift.http")
_FORECAST_ID = re.compile(r"^/v1/forecasts/([0-9a-f]{32})")


async def _send_json(send, status: int, detail: str, headers=()) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *headers]})
    await send({"type": "http.response.body", "body": body})


class BearerGate:
    """401 for every ``/v1`` request without ``Authorization: Bearer <token>`` (when a token
    is set), before routing and before the body is read: a request that is not allowed in
    learns nothing about its body (422), its size (413) or the routes (404). The routers'
    ``require_token`` dependency stays, for the API description."""

    def __init__(self, app, token: str | None):
        self.app = app
        self.expected = None if token is None else token.encode()

    async def __call__(self, scope, receive, send):
        if self.expected is None or scope["type"] != "http" or not (
                scope["path"] == "/v1" or scope["path"].startswith("/v1/")):
            return await self.app(scope, receive, send)
        given = b""
        for name, value in scope.get("headers", []):
            if name == b"authorization":
                given = value
                break
        scheme, _, credentials = given.partition(b" ")
        # compare_digest runs on every request, so the time taken does not tell the scheme
        allowed = hmac.compare_digest(credentials.strip(), self.expected)
        if scheme.lower() != b"bearer" or not allowed:
            return await _send_json(send, 401, "missing or wrong bearer token (Authorization: Bearer <token>)",
                                    [(b"www-authenticate", b"Bearer")])
        return await self.app(scope, receive, send)


class RequestSizeLimit:
    """Refuse bodies over ``max_bytes`` with 413: by Content-Length before reading, and
    for a body without one (chunked) by reading it up to the limit first and replaying it."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = self.max_bytes
        too_large = f"request body is over the limit ICEDRIFT_MAX_REQUEST_BYTES = {limit} bytes"
        declared = None
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    return await _send_json(send, 400, "Content-Length is not a number")
        if declared is not None:
            if declared > limit:
                return await _send_json(send, 413, f"{too_large} (Content-Length {declared})")
            return await self.app(scope, receive, send)
        if scope["method"] in ("GET", "HEAD", "DELETE", "OPTIONS"):
            return await self.app(scope, receive, send)
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > limit:
                return await _send_json(send, 413, too_large)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        replayed = False

        async def replay():
            nonlocal replayed
            if replayed:
                return await receive()
            replayed = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)


class RequestLog:
    """One JSON log line per request (method, path, status, duration, forecast id) and
    the latency histogram. Query strings and headers are not logged."""

    def __init__(self, app, metrics):
        self.app, self.metrics = app, metrics

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        t0 = time.perf_counter()
        code = 500

        async def record(message):
            nonlocal code
            if message["type"] == "http.response.start":
                code = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, record)
        finally:
            elapsed = time.perf_counter() - t0
            # The route template with its router prefix (FastAPI keeps it in the effective route
            # context); the matched route alone has the path inside its router.
            context = (scope.get("fastapi") or {}).get("effective_route_context")
            template = (getattr(context, "path", None)
                        or getattr(scope.get("route"), "path", None) or "unmatched")
            self.metrics.request_latency.labels(scope["method"], template, str(code)).observe(elapsed)
            match = _FORECAST_ID.match(scope["path"])
            log.info("request", extra={"method": scope["method"], "path": scope["path"][:200], "status_code": code,
                                       "duration_ms": round(elapsed * 1000, 2),
                                       "forecast_id": match.group(1) if match else None})
