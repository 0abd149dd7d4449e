"""``GET /metrics``: the Prometheus text format."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from app.schemas.problem import problems

router = APIRouter(tags=["health"])


@router.get(
    "/metrics",
    summary="Request counts and latencies by route, in the Prometheus text format",
    response_class=Response,
    responses={200: {"content": {"text/plain": {"schema": {"type": "string"}}}}, **problems()},
)
def metrics(request: Request) -> Response:
    """``bodycomp_http_requests_total`` by method, route template and status class;
    ``bodycomp_http_request_duration_seconds`` by method and route template. No subject data;
    with several workers each process answers its own."""
    body = generate_latest(request.app.state.metrics.registry)
    return Response(body, media_type=CONTENT_TYPE_LATEST)
