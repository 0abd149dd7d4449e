"""``GET /metrics``: the Prometheus text format."""

from __future__ import annotations

import hmac

from fastapi import APIRouter, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from app.errors import NotFound, Unauthorized
from app.schemas.problem import problems
from app.settings import Settings

router = APIRouter(tags=["health"])


@router.get(
    "/metrics",
    summary="Request counts and latencies by route, replay and solve times, recommendations by "
    "status, in the Prometheus text format",
    response_class=Response,
    responses={
        200: {"content": {"text/plain": {"schema": {"type": "string"}}}},
        **problems(401, 404),
    },
)
def metrics(request: Request) -> Response:
    """``bodycomp_http_requests_total`` by method, route template and status class;
    ``bodycomp_http_request_duration_seconds`` by method and route template;
    ``bodycomp_observer_replay_duration_seconds``, one observation per replay of a subject's
    history (each write that re-estimates); ``bodycomp_allocator_solve_duration_seconds``,
    one per allocator solve (advice and plan forecasts); and
    ``bodycomp_recommendations_issued_total`` by status (ok, saturated, insufficient_data, stale),
    counting each new version issued. No subject data; with several workers each process
    answers its own.

    Needs ``Authorization: Bearer <APP_METRICS_TOKEN>`` (401 without it; API tokens are not
    it); 404 when that setting is unset."""
    settings: Settings = request.app.state.settings
    if settings.metrics_token is None:
        raise NotFound("Metrics are off: set APP_METRICS_TOKEN to serve them.")
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    expected = settings.metrics_token.get_secret_value().encode()
    if scheme.lower() != "bearer" or not hmac.compare_digest(given.strip().encode(), expected):
        raise Unauthorized(
            "The metrics token is required.", error=None if not given else "invalid_token"
        )
    body = generate_latest(request.app.state.metrics.registry)
    return Response(body, media_type=CONTENT_TYPE_LATEST)
