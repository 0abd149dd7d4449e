"""Prometheus metrics of the HTTP service: requests counted and timed by route template
(``/v1/subjects/{subject_id}/days``, never the raw path: ids would make a series per subject),
method and status class. Each application has its own registry (``app.state.metrics``); with
several worker processes each serves its own counts at ``/metrics``."""

from __future__ import annotations

import time
from dataclasses import dataclass

from prometheus_client import CollectorRegistry, Counter, Histogram
from starlette.types import ASGIApp, Message, Receive, Scope, Send

UNMATCHED = "unmatched"  # a path no route serves (404s): one series, whatever was asked
# seconds; the service's requests run from under a millisecond (reads) to about a second
# (a long history replayed)
BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)


@dataclass(frozen=True)
class Metrics:
    registry: CollectorRegistry
    requests: Counter
    latency: Histogram


def build_metrics() -> Metrics:
    registry = CollectorRegistry()
    labels = ("method", "route", "status")
    requests = Counter(
        "bodycomp_http_requests", "HTTP requests answered", labels, registry=registry
    )
    latency = Histogram(
        "bodycomp_http_request_duration_seconds",
        "Time from a request's arrival to its response's end",
        ("method", "route"),
        buckets=BUCKETS,
        registry=registry,
    )
    return Metrics(registry, requests, latency)


def route_template(scope: Scope) -> str:
    """The matched route's path template, or ``unmatched``."""
    route = scope.get("route")
    path = getattr(route, "path_format", None) or getattr(route, "path", None)
    return path if isinstance(path, str) else UNMATCHED


class MetricsMiddleware:
    """Counts and times every HTTP request once its response has been sent (or failed)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def recording_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, recording_send)
        finally:
            method = str(scope.get("method", ""))
            route = route_template(scope)
            self.metrics.requests.labels(method, route, f"{status // 100}xx").inc()
            self.metrics.latency.labels(method, route).observe(time.perf_counter() - started)
