"""Every error becomes an RFC 9457 problem document (``application/problem+json``).

``AppError`` subclasses carry a fixed ``type``, ``title`` and ``status``; ``detail`` describes
the occurrence. Core errors know nothing about HTTP: ``CORE_PROBLEMS`` maps each to a type.
"""

from __future__ import annotations

import json
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.core import errors as core_errors
from app.core import units as core_units
from app.db.session import DatabaseBusy, SubjectGone
from app.db.storage import StorageFull, is_storage_full

PROBLEM_MEDIA_TYPE = "application/problem+json"
REQUEST_ID_HEADER = "X-Request-ID"
logger = logging.getLogger("bodycomp.errors")

Loc = Sequence[str | int]


class AppError(Exception):
    """An error the service raises on purpose; the handler renders it as a problem."""

    type: ClassVar[str] = "/problems/internal-error"
    title: ClassVar[str] = "Internal server error"
    status: ClassVar[int] = 500

    def __init__(
        self,
        detail: str,
        *,
        headers: Mapping[str, str] | None = None,
        **extensions: Any,
    ) -> None:
        super().__init__(detail)
        self.detail = detail
        self.headers = dict(headers or {})
        self.extensions = extensions


class NotFound(AppError):
    type = "/problems/not-found"
    title = "Not found"
    status = 404


class Conflict(AppError):
    type = "/problems/conflict"
    title = "Conflict"
    status = 409


class RequestInFlight(AppError):
    type = "/problems/request-in-flight"
    title = "A request with this Idempotency-Key is still being processed"
    status = 409


class SecretAlreadyIssued(AppError):
    type = "/problems/secret-already-issued"
    title = "The token for this Idempotency-Key was already issued"
    status = 409


class PreconditionFailed(AppError):
    type = "/problems/precondition-failed"
    title = "Precondition failed"
    status = 412


class PreconditionRequired(AppError):
    type = "/problems/precondition-required"
    title = "Precondition required"
    status = 428


class Unauthorized(AppError):
    type = "/problems/unauthorized"
    title = "Unauthorized"
    status = 401

    def __init__(self, detail: str, *, error: str | None = "invalid_token") -> None:
        challenge = "Bearer" if error is None else f'Bearer error="{error}"'
        super().__init__(detail, headers={"WWW-Authenticate": challenge})


class Forbidden(AppError):
    type = "/problems/forbidden"
    title = "Forbidden for this role"
    status = 403


class CorsRefused(AppError):
    type = "/problems/cors-refused"
    title = "Cross-origin request refused"
    status = 400


class PayloadTooLarge(AppError):
    type = "/problems/payload-too-large"
    title = "Payload too large"
    status = 413


class BadRequest(AppError):
    """Malformed HTTP, answered by the server before the application sees a request."""

    type = "/problems/bad-request"
    title = "Malformed HTTP request"
    status = 400


class RequestTimeout(AppError):
    """The request head or body did not arrive in time (decision 0021)."""

    type = "/problems/request-timeout"
    title = "Request timeout"
    status = 408


class HeaderTooLarge(AppError):
    """The request line and headers exceed the server's limit (decision 0021)."""

    type = "/problems/header-too-large"
    title = "Request header fields too large"
    status = 431


class ValidationProblem(AppError):
    """422 with ``errors: [{loc, msg}]``; ``loc`` follows FastAPI's ("body", field, ...)."""

    type = "/problems/validation-error"
    title = "Request validation failed"
    status = 422

    def __init__(self, errors: Sequence[tuple[Loc, str]], detail: str | None = None) -> None:
        items = [{"loc": list(loc), "msg": msg} for loc, msg in errors]
        super().__init__(detail or _summarise(items), errors=items)

    @classmethod
    def single(cls, loc: Loc, msg: str) -> ValidationProblem:
        return cls([(loc, msg)])


class InvalidPlan(AppError):
    """A plan the core refuses (not monotone, too fast); ``errors`` names the plan field."""

    type = "/problems/invalid-plan"
    title = "Invalid plan"
    status = 422


class IdempotencyKeyReused(AppError):
    type = "/problems/idempotency-key-reused"
    title = "Idempotency-Key reused with a different request"
    status = 422


class NotReady(AppError):
    type = "/problems/not-ready"
    title = "Service not ready"
    status = 503


class WebhooksOff(AppError):
    """No ``APP_WEBHOOK_KEY``: no endpoint can be registered (its secret cannot be stored)."""

    type = "/problems/webhooks-not-configured"
    title = "Webhooks are not configured"
    status = 503


class InsufficientStorage(AppError):
    type = "/problems/insufficient-storage"
    title = "Insufficient storage"
    status = 507


# core error -> (type, title, status); looked up along the exception's MRO
CORE_PROBLEMS: dict[type[core_errors.CoreError], tuple[str, str, int]] = {
    core_errors.ParameterError: ("/problems/invalid-parameter", "Invalid parameter", 422),
    core_errors.PlanError: ("/problems/invalid-plan", "Invalid plan", 422),
    core_errors.InfeasibleAllocation: (
        "/problems/infeasible-allocation",
        "No allocation satisfies the bounds",
        422,
    ),
    core_errors.SolverFailure: ("/problems/solver-failure", "Solver failure", 500),
    core_errors.OutOfPhysicalRange: (
        "/problems/out-of-physical-range",
        "The forecast leaves the physical ranges",
        422,
    ),
    core_errors.CoreError: ("/problems/internal-error", "Internal server error", 500),
}

HTTP_PROBLEMS: dict[int, tuple[str, str]] = {
    404: ("/problems/not-found", "Not found"),
    405: ("/problems/method-not-allowed", "Method not allowed"),
    406: ("/problems/not-acceptable", "Not acceptable"),
    413: ("/problems/payload-too-large", "Payload too large"),
    415: ("/problems/unsupported-media-type", "Unsupported media type"),
}


def _summarise(items: Sequence[Mapping[str, Any]]) -> str:
    if not items:
        return "The request is invalid."
    first = items[0]
    where = ".".join(str(part) for part in first["loc"])
    more = f" (and {len(items) - 1} more)" if len(items) > 1 else ""
    return f"{where}: {first['msg']}{more}"


def problem_body(
    request: Request | None,
    *,
    type_: str,
    title: str,
    status: int,
    detail: str,
    path: str | None = None,
    request_id: str | None = None,
    **extensions: Any,
) -> dict[str, Any]:
    """The problem document; ``instance`` is the request path, ``request_id`` the request's."""
    if request is not None:
        path = request.url.path
        request_id = getattr(request.state, "request_id", None)
    return {
        "type": type_,
        "title": title,
        "status": status,
        "detail": detail,
        "instance": path or "",
        "request_id": request_id,
        **extensions,
    }


def problem_response(
    request: Request,
    *,
    type_: str,
    title: str,
    status: int,
    detail: str,
    headers: Mapping[str, str] | None = None,
    **extensions: Any,
) -> JSONResponse:
    body = problem_body(
        request, type_=type_, title=title, status=status, detail=detail, **extensions
    )
    all_headers = dict(headers or {})
    if body["request_id"]:
        all_headers[REQUEST_ID_HEADER] = body["request_id"]
    return JSONResponse(
        body, status_code=status, headers=all_headers, media_type=PROBLEM_MEDIA_TYPE
    )


def _safe_loc(loc: Any) -> list[str | int]:
    parts = loc if isinstance(loc, list | tuple) else [loc]
    return [
        part if isinstance(part, int) and not isinstance(part, bool) else str(part)
        for part in parts
    ]


# pydantic's range errors, said again with the limit in the unit the client used
_RANGE_WORDS = {
    "greater_than": ("greater than", "gt", False),
    "greater_than_equal": ("greater than or equal to", "ge", False),
    "less_than": ("less than", "lt", True),
    "less_than_equal": ("less than or equal to", "le", True),
}
_FIGURE = re.compile(r"(-?\d+(?:\.\d+)?) ?(kg|kcal)\b")


@dataclass(frozen=True, slots=True)
class _Sent:
    """Where an error is in the body as the client sent it, and the unit of that figure."""

    loc: list[str | int]
    units: core_units.Units | None
    kind: core_units.Kind | None
    siblings: Mapping[str, str]  # SI name -> the name the client sent it under, in its object


def _as_sent(loc: Sequence[str | int], body: Any) -> _Sent | None:
    """``loc`` (SI names) as the client named it: a figure sent as ``weight_lb`` is located
    at ``weight_lb``, with its unit; members of an object sent in other units (``min`` of
    ``energy_intake_kj``) take that unit. None when nothing was sent in other units."""
    if not loc or loc[0] != "body" or not isinstance(body, dict | list):
        return None
    out: list[str | int] = ["body"]
    node: Any = body
    units: core_units.Units | None = None
    kind: core_units.Kind | None = None
    siblings: dict[str, str] = {}
    renamed = False
    for part in loc[1:]:
        name: str | int = part
        if isinstance(node, dict):
            siblings = {}
            for key in node:
                found = core_units.si_name(key) if isinstance(key, str) else None
                if found is not None:
                    siblings[found[0]] = key
            if isinstance(part, str) and part not in node and part in siblings:
                name = siblings[part]
                found = core_units.si_name(name)
                assert found is not None
                _, kind, units = found
                renamed = True
            node = node.get(name)
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            node = node[part]
        else:
            node = None
        out.append(name)
    if not renamed and not siblings:
        return None
    return _Sent(out, units, kind, siblings)


def _message_as_sent(msg: str, sent: _Sent, error: Mapping[str, Any] | None = None) -> str:
    """``msg`` with the figure's limit in its unit, and SI names of figures the client sent in
    other units (``must be below weight_kg (99 kg)``) named as sent, with their figures."""
    units, kind = sent.units, sent.kind
    words = _RANGE_WORDS.get(str((error or {}).get("type")))
    limit = ((error or {}).get("ctx") or {}).get(words[1]) if words else None
    if words and units is not None and kind is not None and isinstance(limit, int | float):
        shown = core_units.limit_in(float(limit), kind, units, upper=words[2])
        return f"Input should be {words[0]} {shown:g} {units.unit(kind)}"
    for si, name in sent.siblings.items():
        msg = re.sub(rf"\b{re.escape(si)}\b", name, msg)
    others = [core_units.si_name(n) for n in sent.siblings.values()]
    mass = next((u for _, k, u in filter(None, others) if k != "energy"), None)
    energy = next((u for _, k, u in filter(None, others) if k == "energy"), None)
    if units is not None:
        mass, energy = (units, energy) if kind != "energy" else (mass, units)

    def figure(match: re.Match[str]) -> str:
        value, unit = float(match.group(1)), match.group(2)
        target = energy if unit == "kcal" else mass
        if target is None:
            return match.group(0)
        kind_of: core_units.Kind = "energy" if unit == "kcal" else "mass"
        return f"{core_units.shown(value, kind_of, target):g} {target.unit(kind_of)}"

    return _FIGURE.sub(figure, msg)


def errors_as_sent(
    items: Sequence[Mapping[str, Any]], body: Any, raw: Sequence[Mapping[str, Any]] | None = None
) -> list[dict[str, Any]]:
    """Problem ``errors`` naming the fields and units the client sent (``weight_lb``, a limit
    in lb): the body is validated and stored in SI (app.core.units), the client reads its own
    names back. ``raw`` are pydantic's errors behind ``items``, for their range limits."""
    out: list[dict[str, Any]] = []
    for i, item in enumerate(items):
        loc = item.get("loc")
        sent = _as_sent(loc, body) if isinstance(loc, list) else None
        if sent is None:
            out.append(dict(item))
            continue
        error = raw[i] if raw is not None and i < len(raw) else None
        out.append(
            {**item, "loc": sent.loc, "msg": _message_as_sent(str(item["msg"]), sent, error)}
        )
    return out


def _may_name_units(raw: bytes) -> bool:
    return b"_lb" in raw or b"_kj" in raw


async def app_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, AppError)
    extensions = exc.extensions
    detail = exc.detail
    errors = extensions.get("errors")
    if isinstance(errors, list) and errors:
        body = await _json_body(request)
        if body is not None:
            named = errors_as_sent(errors, body)
            if named != errors:
                extensions = {**extensions, "errors": named}
                field = extensions.get("field")
                if isinstance(field, str):
                    extensions["field"] = str(named[0]["loc"][-1])
                if isinstance(exc, ValidationProblem):
                    detail = _summarise(named)
                elif (sent := _as_sent(errors[0].get("loc", []), body)) is not None:
                    detail = _message_as_sent(detail, sent)
    return problem_response(
        request,
        type_=exc.type,
        title=exc.title,
        status=exc.status,
        detail=detail,
        headers=exc.headers,
        **extensions,
    )


async def _json_body(request: Request) -> Any:
    """The request's JSON body when the route read it (Starlette keeps it on the request) and
    it may name figures in other units, else None. Never read from the client here: a body
    nobody read yet could keep the handler waiting on a slow client."""
    raw = getattr(request, "_body", None)
    if not isinstance(raw, bytes) or not _may_name_units(raw):
        return None
    try:
        return json.loads(raw)
    except ValueError:
        return None


def clean_message(msg: str) -> str:
    """A validation message without pydantic's "Value error, " (or "Assertion failed, ")."""
    return msg.removeprefix("Value error, ").removeprefix("Assertion failed, ")


def _is_json(content_type: str) -> bool:
    media = content_type.split(";", 1)[0].strip().lower()
    return media == "application/json" or (
        media.startswith("application/") and media.endswith("+json")
    )


def _json_error(error: Mapping[str, Any], document: Any) -> dict[str, Any]:
    """Malformed JSON, said in words: what the parser expected and where (line and column)."""
    loc = error.get("loc", ())
    pos = loc[1] if len(loc) > 1 and isinstance(loc[1], int) else None
    what = str((error.get("ctx") or {}).get("error", "invalid JSON"))
    if pos is None or not isinstance(document, str | bytes):
        return {"loc": ["body"], "msg": f"the body is not valid JSON: {what}"}
    text = document.decode("utf-8", "replace") if isinstance(document, bytes) else document
    line = text.count("\n", 0, pos) + 1
    column = pos - (text.rfind("\n", 0, pos) + 1) + 1
    return {
        "loc": ["body"],
        "msg": f"the body is not valid JSON: {what} at line {line}, column {column}",
    }


async def validation_error_handler(request: Request, exc: Exception) -> JSONResponse:
    """422 for invalid requests. Never echoes inputs: they may be NaN, huge, or health data.
    A body that is not JSON at all (a form, say) is 415."""
    assert isinstance(exc, RequestValidationError)
    content_type = request.headers.get("content-type")
    body_level = any(tuple(e.get("loc", ())) == ("body",) for e in exc.errors())
    if body_level and content_type and not _is_json(content_type):
        media = content_type.split(";", 1)[0].strip()
        return problem_response(
            request,
            type_="/problems/unsupported-media-type",
            title="Unsupported media type",
            status=415,
            detail=f"Send the body as application/json, not {media}.",
        )
    raw = exc.errors()
    items = [
        _json_error(error, exc.body)
        if error.get("type") == "json_invalid"
        else {
            "loc": _safe_loc(error.get("loc", ())),
            "msg": clean_message(str(error.get("msg", "invalid value"))),
        }
        for error in raw
    ]
    if isinstance(exc.body, dict | list):
        items = errors_as_sent(items, exc.body, raw)
    return problem_response(
        request,
        type_=ValidationProblem.type,
        title=ValidationProblem.title,
        status=422,
        detail=_summarise(items),
        errors=items,
    )


async def core_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, core_errors.CoreError)
    type_, title, status = next(
        CORE_PROBLEMS[cls] for cls in type(exc).__mro__ if cls in CORE_PROBLEMS
    )
    if status >= 500:
        logger.error("core error %s", type(exc).__name__, exc_info=exc)
        return problem_response(
            request, type_=type_, title=title, status=status, detail="The computation failed."
        )
    extensions: dict[str, Any] = {}
    field = getattr(exc, "field", None)
    if isinstance(field, str):
        extensions = {
            "field": field,
            "errors": [{"loc": [field], "msg": getattr(exc, "message", str(exc))}],
        }
    return problem_response(
        request, type_=type_, title=title, status=status, detail=str(exc), **extensions
    )


async def http_error_handler(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 400:
        # the framework's only 400: a body it could not read (not UTF-8, say); like
        # malformed JSON, that is an invalid request body
        items = [{"loc": ["body"], "msg": "the body could not be parsed as JSON"}]
        return problem_response(
            request,
            type_=ValidationProblem.type,
            title=ValidationProblem.title,
            status=422,
            detail=_summarise(items),
            errors=items,
        )
    type_, title = HTTP_PROBLEMS.get(exc.status_code, ("/problems/http-error", "HTTP error"))
    detail = exc.detail if isinstance(exc.detail, str) else title
    headers = dict(exc.headers or {})
    if exc.status_code == 405:
        headers["Allow"] = ", ".join(_allowed_methods(request, headers.get("Allow")))
    return problem_response(
        request, type_=type_, title=title, status=exc.status_code, detail=detail, headers=headers
    )


def _allowed_methods(request: Request, given: str | None) -> list[str]:
    """The methods served at this path: Starlette's ``Allow`` names only the first matching
    route's, so add every documented operation whose path template matches."""
    methods = {m.strip().upper() for m in (given or "").split(",") if m.strip()}
    paths: dict[str, dict[str, Any]] = request.app.openapi().get("paths", {})
    for template, operations in paths.items():
        pattern = re.sub(r"\\{[^/]+?\\}", "[^/]+", re.escape(template))
        if re.fullmatch(pattern, request.url.path):
            methods |= {method.upper() for method in operations if method.isalpha()}
    if "GET" in methods:
        methods.add("HEAD")  # answered as GET without the body (app.middleware)
    return sorted(methods)


async def integrity_error_handler(request: Request, exc: Exception) -> JSONResponse:
    """A constraint caught what the checks before it missed (usually a concurrent duplicate)."""
    logger.warning("integrity error on %s: %s", request.url.path, type(exc).__name__)
    return problem_response(
        request,
        type_=Conflict.type,
        title=Conflict.title,
        status=409,
        detail="The request conflicts with stored data (a concurrent duplicate?); retry.",
    )


async def database_busy_handler(request: Request, exc: Exception) -> JSONResponse:
    """The database is locked past its busy timeout, unreachable, or every pooled connection
    stayed busy past the pool timeout: retry later. Its storage full is not that: 507."""
    if isinstance(exc, StorageFull) or is_storage_full(exc):
        return await storage_full_handler(request, exc)
    logger.error("database unavailable on %s", request.url.path, exc_info=exc)
    return problem_response(
        request,
        type_=NotReady.type,
        title=NotReady.title,
        status=503,
        detail="The database is busy or unreachable; retry shortly.",
        headers={"Retry-After": "1"},
    )


async def storage_full_handler(request: Request, exc: Exception) -> JSONResponse:
    """The database has no room for new data (its disk or its configured size is full): a
    retry fails the same way until an operator makes room. Nothing was stored."""
    logger.error("database storage full on %s", request.url.path, exc_info=exc)
    return problem_response(
        request,
        type_=InsufficientStorage.type,
        title=InsufficientStorage.title,
        status=507,
        detail="The database's storage is full; nothing was stored. Retrying will not help "
        "until an operator frees space.",
    )


async def subject_gone_handler(request: Request, exc: Exception) -> JSONResponse:
    """The subject was deleted while the request waited for its lock."""
    return problem_response(
        request, type_=NotFound.type, title=NotFound.title, status=404, detail="No such subject."
    )


async def unhandled_error_handler(request: Request, exc: Exception) -> JSONResponse:
    """Last resort: log the traceback, return a generic 500 that reveals nothing."""
    logger.error("unhandled %s on %s", type(exc).__name__, request.url.path, exc_info=exc)
    return problem_response(
        request,
        type_=AppError.type,
        title=AppError.title,
        status=500,
        detail="An unexpected error occurred; quote the request id when reporting it.",
    )


class LastResortMiddleware:
    """Renders an unexpected exception as the generic 500 problem *inside* the middleware
    stack. Starlette runs its ``Exception`` handler outside every middleware, so that 500
    would lack the security and CORS headers (a dashboard could not even read it)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        except Exception as exc:
            if started:
                raise  # too late for a problem document; the server closes the connection
            response = await unhandled_error_handler(Request(scope), exc)
            await response(scope, receive, send)


def install_error_handlers(app: FastAPI) -> None:
    """Register the problem handlers on ``app``.

    Call before adding other middleware: ``LastResortMiddleware`` must be the innermost.
    """
    app.add_exception_handler(AppError, app_error_handler)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(core_errors.CoreError, core_error_handler)
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
    app.add_exception_handler(IntegrityError, integrity_error_handler)
    app.add_exception_handler(OperationalError, database_busy_handler)
    app.add_exception_handler(PoolTimeout, database_busy_handler)
    app.add_exception_handler(DatabaseBusy, database_busy_handler)
    app.add_exception_handler(StorageFull, storage_full_handler)
    app.add_exception_handler(SubjectGone, subject_gone_handler)
    app.add_exception_handler(Exception, unhandled_error_handler)  # errors in middleware
    app.add_middleware(LastResortMiddleware)
