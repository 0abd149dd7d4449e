"""``GET /metrics``: the Prometheus text format."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from app.schemas.problem import problems

router = APIRouter(tags=["health"])


@router.get(
    "/metrics",
    summary="Request counts and latencies by route, replay and solve times, recommendations by "
    "status, in the Prometheus text format",
    response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}, **problems()},
)
def metrics(request: Request) -> Response:
    """``bodycomp_http_requests_total`` by method, route template and status class;
    ``bodycomp_http_request_duration_seconds`` by method and route template;
    ``bodycomp_observer_replay_duration_seconds``, one observation per replay of a subject's
    history (each write that re-estimates); ``bodycomp_allocator_solve_duration_seconds``,
    one per allocator solve (advice and plan forecasts); and
    ``bodycomp_recommendations_issued_total`` by status (ok, saturated, insufficient_data),
    counting each new version issued. No subject data; with several workers each process
    answers its own."""
    body = generate_latest(request.app.state.metrics.registry)
    return Response(body, media_type=CONTENT_TYPE_LATEST)
