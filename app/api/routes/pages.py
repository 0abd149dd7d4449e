"""Pages outside the API: ``/`` points to the docs and the dashboard; every problem ``type``
URI (``/problems/validation-error``) is a short page saying what it means and what to do."""

from __future__ import annotations

import html
import json

from fastapi import APIRouter
from fastapi.responses import HTMLResponse, Response

from app.errors import NotFound

router = APIRouter(include_in_schema=False)

# slug -> (title, what it means and what to do)
PROBLEM_PAGES: dict[str, tuple[str, str]] = {
    "validation-error": (
        "Request validation failed",
        "A field of the request is missing, of the wrong type or out of range. `errors` lists "
        "each one: `loc` says where (body, query, path or header, then the field) and `msg` "
        "why. Nothing was stored.",
    ),
    "invalid-plan": (
        "Invalid plan",
        "The plan's trajectory is not monotone or faster than the safe rate (1% of body "
        "weight a week by default). `field` names the plan field to change.",
    ),
    "invalid-parameter": (
        "Invalid parameter",
        "A model parameter derived from the request is outside its physical range; `field` "
        "names it.",
    ),
    "infeasible-allocation": (
        "No allocation satisfies the bounds",
        "No intake and activity within the bounds deliver the plan; widen the bounds.",
    ),
    "solver-failure": (
        "Solver failure",
        "The allocation's solver did not converge. Retry; report the request id if it stays.",
    ),
    "internal-error": (
        "Internal server error",
        "Something unexpected failed; nothing was stored. Report the request id.",
    ),
    "precondition-required": (
        "Precondition required",
        "A plan change needs If-Match with the subject's current ETag (read it with GET first), "
        "so that no one's change is lost.",
    ),
    "cors-refused": (
        "Cross-origin request refused",
        "The browser's origin, method or headers are not among those the service allows "
        "(APP_CORS_ORIGINS).",
    ),
    "out-of-physical-range": (
        "Forecast out of physical range",
        "The forecast would take a compartment to 0 kg or the body above 400 kg on the day "
        "named; shorten the horizon or change the inputs.",
    ),
    "bad-request": (
        "Bad request",
        "The server could not read the request as HTTP (a malformed request line or header); "
        "the connection is closed after this answer.",
    ),
    "request-timeout": (
        "Request timeout",
        "The request's head or body did not arrive within the time limit (the proxy's "
        "timeout http-request, APP_BODY_TIMEOUT_S); send it again at once.",
    ),
    "header-too-large": (
        "Request header fields too large",
        "The request line and headers exceed 16 KiB (APP_MAX_HEADER_BYTES, the proxy's buffer).",
    ),
    "not-found": (
        "Not found",
        "No such resource for this caller (another clinician's subject is not found too).",
    ),
    "webhooks-not-configured": (
        "Webhooks are not configured",
        "This deployment has no APP_WEBHOOK_KEY, the key that encrypts the endpoints' signing "
        "secrets, so no webhook endpoint can be registered. Its operator sets it (decision "
        "0041); nothing else in the service needs it.",
    ),
    "conflict": (
        "Conflict",
        "The request conflicts with stored data: a DXA result for that date, a taken "
        "external id, or a concurrent duplicate. Read the current state and retry.",
    ),
    "request-in-flight": (
        "A request with this Idempotency-Key is still being processed",
        "Wait for the first request to finish, then retry with the same key: you will get "
        "its response.",
    ),
    "secret-already-issued": (
        "The token for this Idempotency-Key was already issued",
        "A token's secret is shown once; create a new token with a new key.",
    ),
    "idempotency-key-reused": (
        "Idempotency-Key reused with a different request",
        "A key stands for one request; use a new key for a different body.",
    ),
    "precondition-failed": (
        "Precondition failed",
        "The subject changed since you read it (If-Match differs from its ETag). Read it "
        "again and retry.",
    ),
    "unauthorized": (
        "Unauthorized",
        "Send `Authorization: Bearer <token>` with a valid, unexpired, unrevoked token.",
    ),
    "forbidden": ("Forbidden for this role", "The caller's role may not use this route."),
    "payload-too-large": (
        "Payload too large",
        "The body is over the service's limit; send fewer days per request.",
    ),
    "unsupported-media-type": (
        "Unsupported media type",
        "Send the body as JSON with `Content-Type: application/json` (FHIR: "
        "`application/fhir+json`).",
    ),
    "method-not-allowed": (
        "Method not allowed",
        "This path does not take that method; the `Allow` header lists those it does.",
    ),
    "not-acceptable": ("Not acceptable", "The service cannot answer in the asked format."),
    "not-ready": (
        "Service not ready",
        "The database is busy or unreachable, or not migrated; retry after `Retry-After`.",
    ),
    "insufficient-storage": (
        "Insufficient storage",
        "The database's disk (or its configured size) is full, so nothing was stored. A "
        "retry fails the same way until an operator frees space; `/readyz` says so too.",
    ),
    "http-error": ("HTTP error", "An HTTP-level error; the status code says which."),
}

_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{title}</title></head>
<body><h1>{title}</h1><p>{text}</p><p>Type: <code>/problems/{slug}</code>. Every error of this
service is an RFC 9457 problem document; the <a href="/docs">API docs</a> list where each
occurs.</p></body></html>
"""


@router.get("/problems/{slug}", response_class=HTMLResponse)
def problem_page(slug: str) -> HTMLResponse:
    """What a problem type means."""
    if slug not in PROBLEM_PAGES:
        raise NotFound("No such problem type.")
    title, text = PROBLEM_PAGES[slug]
    body = _PAGE.format(title=html.escape(title), text=html.escape(text), slug=slug)
    return HTMLResponse(body)


@router.get("/")
def root() -> Response:
    """A redirect to the docs, with the links in the body for clients that do not follow."""
    links = {"docs": "/docs", "dashboard": "/dashboard/", "openapi": "/openapi.json"}
    return Response(
        json.dumps(links), status_code=307, headers={"Location": "/docs"},
        media_type="application/json",
    )  # fmt: skip
