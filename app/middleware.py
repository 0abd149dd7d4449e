"""Pure ASGI middleware: request id + access log + security headers, CORS with refusals as
problem documents, the body's size and time limits, and HEAD answered as GET without the
body."""

from __future__ import annotations

import asyncio
import json
import logging
import re
import time
import uuid
from typing import Any

from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import Headers, MutableHeaders
from starlette.middleware.cors import CORSMiddleware
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.db.session import DatabaseBusy
from app.errors import (
    PROBLEM_MEDIA_TYPE,
    AppError,
    CorsRefused,
    NotReady,
    PayloadTooLarge,
    RequestTimeout,
    Unauthorized,
    problem_body,
)
from app.services import auth
from app.turns import NoTurn

access_log = logging.getLogger("bodycomp.access")
_REQUEST_ID = re.compile(r"^[A-Za-z0-9._\-]{1,128}$")
_DOCS_PATHS = ("/docs", "/redoc", "/openapi.json", "/static-offline-docs")
# every route under this prefix needs a bearer token (app.deps.get_principal); no other has a body
TOKEN_PATHS = "/v1/"
SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Referrer-Policy": "no-referrer",
    "Cross-Origin-Resource-Policy": "same-origin",
    "Strict-Transport-Security": "max-age=31536000; includeSubDomains",
}
API_CSP = "default-src 'none'; frame-ancestors 'none'"


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key == name:
            return bytes(value).decode("latin-1")
    return None


async def refuse(scope: Scope, send: Send, problem: AppError) -> None:
    """Answer ``problem`` and close the connection: the rest of the body is never read."""
    body = problem_body(
        None,
        type_=problem.type,
        title=problem.title,
        status=problem.status,
        detail=problem.detail,
        path=scope.get("path", ""),
        request_id=scope.get("state", {}).get("request_id"),
    )
    payload = json.dumps(body).encode()
    headers = [(name.lower().encode(), value.encode()) for name, value in problem.headers.items()]
    await send(
        {
            "type": "http.response.start",
            "status": problem.status,
            "headers": [
                (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
                (b"content-length", str(len(payload)).encode()),
                (b"connection", b"close"),
                *headers,
            ],
        }
    )
    await send({"type": "http.response.body", "body": payload})


class RequestContextMiddleware:
    """Assigns the request id (``X-Request-ID`` in or a new one), sets security headers and
    writes one JSON access-log line per request: method, path, status, duration, request id,
    principal id. Never bodies, queries or health values. ``status`` is null for a request
    whose client left before sending all of it."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        given = _header(scope, b"x-request-id")
        request_id = given if given and _REQUEST_ID.match(given) else uuid.uuid4().hex
        state: dict[str, Any] = scope.setdefault("state", {})
        state["request_id"] = request_id
        started = time.perf_counter()
        status: int | None = 500
        answered = False
        path: str = scope.get("path", "")

        async def send_with_headers(message: Message) -> None:
            nonlocal status, answered
            if message["type"] == "http.response.start":
                status = message["status"]
                answered = True
                headers = MutableHeaders(scope=message)
                headers["X-Request-ID"] = request_id
                for name, value in SECURITY_HEADERS.items():
                    headers.setdefault(name, value)
                if not path.startswith(_DOCS_PATHS):
                    headers.setdefault("Content-Security-Policy", API_CSP)
                    headers.setdefault("Cache-Control", "no-store")
            await send(message)

        try:
            await self.app(scope, receive, send_with_headers)
        except asyncio.CancelledError:
            # uvicorn cancels the requests still running when its graceful shutdown ends
            # (timeout_graceful_shutdown): one not yet answered is answered 503, to be retried
            # (elsewhere), rather than uvicorn's plain-text 500; the task then ends
            if answered:
                raise
            stopping = NotReady(
                "The server is stopping; retry the request.", headers={"Retry-After": "1"}
            )
            await refuse(scope, send_with_headers, stopping)
        finally:
            if state.get("client_gone") and not answered:
                status = None  # the client left before its request was complete
            access_log.info(
                json.dumps(
                    {
                        "event": "request",
                        "method": scope.get("method"),
                        "path": path,
                        "status": status,
                        "duration_ms": round((time.perf_counter() - started) * 1000, 3),
                        "request_id": request_id,
                        "principal_id": state.get("principal_id"),
                    }
                )
            )


async def _no_body() -> Message:
    return {"type": "http.request", "body": b"", "more_body": False}


def _closing(send: Send) -> Send:
    """``send`` with ``Connection: close`` on the response."""

    async def send_closing(message: Message) -> None:
        if message["type"] == "http.response.start":
            MutableHeaders(scope=message)["Connection"] = "close"
        await send(message)

    return send_closing


def _authenticate(maker: sessionmaker[Session], secret: str) -> None:
    with maker() as session:
        auth.authenticate(session, secret, touch=False)


class BodyLimitMiddleware:
    """Answers 413 (problem+json) when a request body exceeds ``max_body_bytes``, 408 when it
    has not arrived ``body_timeout_s`` after the application started reading it (a client
    sending slowly holds a connection and a buffer: decision 0021), and 401 when a request to
    a route that needs a token carries a body but no valid bearer token: the token is
    resolved from the head before a byte of the body is read, so an anonymous client cannot
    hold a connection by sending its body slowly (issue 28).

    The declared Content-Length is checked first; otherwise the body is read (at most the
    limit plus one chunk) and replayed to the app, so chunked uploads are limited too. A
    client that disconnects while its body is read gets nothing. The route's own dependency
    authenticates the caller again (and records its use): this check only decides whether
    the body is worth reading. A request outside ``/v1/`` (where no route takes a body) has
    its body left unread and its connection closed after the answer.
    """

    def __init__(
        self, app: ASGIApp, max_body_bytes: int, body_timeout_s: float | None = None
    ) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.body_timeout_s = body_timeout_s

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = _header(scope, b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > self.max_body_bytes:
            await refuse(
                scope,
                send,
                PayloadTooLarge(f"The request body exceeds {self.max_body_bytes} bytes."),
            )
            return
        has_body = _header(scope, b"transfer-encoding") is not None or (
            declared is not None and declared != "0"
        )
        if has_body and not scope.get("path", "").startswith(TOKEN_PATHS):
            # no route here takes a body: it is never read, and the connection closes after
            # the answer (a body sent slowly cannot hold it)
            await self.app(scope, _no_body, _closing(send))
            return
        if has_body:
            refused = await self._caller_refused(scope)
            if refused is not None:
                await refuse(scope, send, refused)
                return
        chunks: list[bytes] = []
        size = 0
        try:
            async with asyncio.timeout(self.body_timeout_s):
                while True:
                    message = await receive()
                    if message["type"] != "http.request":
                        # the client went away before its body was complete: nothing to answer
                        scope.setdefault("state", {})["client_gone"] = True
                        return
                    body = message.get("body", b"")
                    size += len(body)
                    if size > self.max_body_bytes:
                        await refuse(
                            scope,
                            send,
                            PayloadTooLarge(
                                f"The request body exceeds {self.max_body_bytes} bytes."
                            ),
                        )
                        return
                    chunks.append(body)
                    if not message.get("more_body", False):
                        break
        except TimeoutError:
            await refuse(
                scope,
                send,
                RequestTimeout(
                    f"The request body was not complete within {self.body_timeout_s:g} s."
                ),
            )
            return
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if replayed:
                return await receive()
            replayed = True
            return {"type": "http.request", "body": b"".join(chunks), "more_body": False}

        await self.app(scope, replay, send)

    @staticmethod
    async def _caller_refused(scope: Scope) -> AppError | None:
        """None when the head carries a valid bearer token, else the problem to answer."""
        scheme, _, secret = (_header(scope, b"authorization") or "").partition(" ")
        secret = secret.strip()
        if scheme.lower() != "bearer" or not secret:
            return Unauthorized("A bearer token is required.", error=None)
        state = scope["app"].state
        try:
            give_back = await state.database_turns.take()
            try:
                await run_in_threadpool(_authenticate, state.sessionmaker, secret)
            finally:
                give_back()
        except Unauthorized as exc:
            return exc
        except (NoTurn, DatabaseBusy, SQLAlchemyError):
            return NotReady(
                "The database is busy or unreachable; retry shortly.",
                headers={"Retry-After": "1"},
            )
        return None


class HeadAsGetMiddleware:
    """Answers HEAD like GET without the body (RFC 9110, 9.3.2): the routes declare GET only.

    The app sees a GET, so a HEAD is routed and authorised as one and never writes; the status
    and headers, ``Content-Length`` included, are the GET's, and the body is dropped. A path
    without GET answers 405 as a GET would. The access log, outside, still says HEAD."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return

        async def send_without_body(message: Message) -> None:
            if message["type"] == "http.response.body":
                if message.get("more_body", False):
                    return
                message = {"type": "http.response.body", "body": b"", "more_body": False}
            await send(message)

        await self.app({**scope, "method": "GET"}, receive, send_without_body)


class ProblemCORSMiddleware(CORSMiddleware):
    """The framework's CORS middleware, with a refused preflight (origin, method or headers not
    allowed) answered as a problem document instead of plain text; its headers (``Vary``, the
    allowed methods and headers) are kept."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "OPTIONS":
            await super().__call__(scope, receive, send)
            return
        headers = Headers(scope=scope)
        if "origin" not in headers or "access-control-request-method" not in headers:
            await super().__call__(scope, receive, send)
            return
        response = self.preflight_response(request_headers=headers)
        if response.status_code == 400:
            response = self._refusal(scope, response)
        await response(scope, receive, send)

    @staticmethod
    def _refusal(scope: Scope, plain: Response) -> Response:
        refused = bytes(plain.body).decode().removeprefix("Disallowed CORS ")
        body = problem_body(
            None,
            type_=CorsRefused.type,
            title=CorsRefused.title,
            status=CorsRefused.status,
            detail=f"The cross-origin preflight was refused: {refused} not allowed.",
            path=scope.get("path", ""),
            request_id=scope.get("state", {}).get("request_id"),
        )
        kept = {
            name: value
            for name, value in plain.headers.items()
            if name not in ("content-length", "content-type")
        }
        return Response(
            json.dumps(body), status_code=400, headers=kept, media_type=PROBLEM_MEDIA_TYPE
        )
