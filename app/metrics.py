"""Prometheus metrics of the HTTP service: requests counted and timed by route template
(``/v1/subjects/{subject_id}/days``, never the raw path: ids would make a series per subject),
method and status class; the time of each observer replay and each allocator solve, and the
recommendations issued by status. Each application has its own registry
(``app.state.metrics``); with several worker processes each serves its own counts at
``/metrics``. The use cases report their figures to the request's recorder
(``app.services.instruments``), which :class:`MetricsMiddleware` binds to this registry for
every request."""

from __future__ import annotations

import time
from dataclasses import dataclass

from prometheus_client import CollectorRegistry, Counter, Histogram
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.core import vocabulary
from app.services import instruments

UNMATCHED = "unmatched"  # a path no route serves (404s): one series, whatever was asked
# seconds; the service's requests run from under a millisecond (reads) to about a second
# (a long history replayed)
BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
# seconds; a replay from the day before a write takes well under a millisecond, one from the
# baseline of a long history about a second; a solve about a millisecond
STEP_BUCKETS = (0.0001, 0.00025, 0.0005, *BUCKETS)
# the statuses a recommendation is issued with: each series exists from the start, at 0
STATUSES: tuple[str, ...] = vocabulary.STATUSES


@dataclass(frozen=True)
class Metrics:
    registry: CollectorRegistry
    requests: Counter
    latency: Histogram
    replays: Histogram
    solves: Histogram
    recommendations: Counter

    @property
    def recorder(self) -> MetricsRecorder:
        return MetricsRecorder(self)


@dataclass(frozen=True)
class MetricsRecorder:
    """The use cases' recorder (``app.services.instruments.Recorder``) writing into ``metrics``."""

    metrics: Metrics

    def replayed(self, seconds: float) -> None:
        self.metrics.replays.observe(seconds)

    def solved(self, seconds: float) -> None:
        self.metrics.solves.observe(seconds)

    def issued(self, status: str) -> None:
        self.metrics.recommendations.labels(status).inc()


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
    replays = Histogram(
        "bodycomp_observer_replay_duration_seconds",
        "Time of each observer replay over a subject's history (one per write that re-estimates)",
        buckets=STEP_BUCKETS,
        registry=registry,
    )
    solves = Histogram(
        "bodycomp_allocator_solve_duration_seconds",
        "Time of each allocator solve (advice and plan forecasts), any wait for its lock included",
        buckets=STEP_BUCKETS,
        registry=registry,
    )
    recommendations = Counter(
        "bodycomp_recommendations_issued",
        "Recommendations issued (new versions stored), by status",
        ("status",),
        registry=registry,
    )
    for status in STATUSES:
        recommendations.labels(status)
    return Metrics(registry, requests, latency, replays, solves, recommendations)


def route_template(scope: Scope) -> str:
    """The matched route's path template, or ``unmatched``."""
    route = scope.get("route")
    path = getattr(route, "path_format", None) or getattr(route, "path", None)
    return path if isinstance(path, str) else UNMATCHED


class MetricsMiddleware:
    """Counts and times every HTTP request once its response has been sent (or failed), and
    binds the registry's recorder while the request runs (the use cases' figures)."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics
        self.recorder = metrics.recorder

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
            with instruments.recording(self.recorder):
                await self.app(scope, receive, recording_send)
        finally:
            method = str(scope.get("method", ""))
            route = route_template(scope)
            self.metrics.requests.labels(method, route, f"{status // 100}xx").inc()
            self.metrics.latency.labels(method, route).observe(time.perf_counter() - started)
