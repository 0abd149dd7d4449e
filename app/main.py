"""The FastAPI application: ``create_app(settings)`` wires lifespan, middleware, routers and
problem handlers. Nothing heavy happens at import time."""

from __future__ import annotations

import gc
import logging
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from fastapi_offline import FastAPIOffline

from app import limits
from app.api import openapi
from app.api.routes import (
    alerts,
    dashboard,
    days,
    estimates,
    fhir,
    forecast,
    health,
    measurements,
    metrics,
    pages,
    recommendations,
    subjects,
    tokens,
    webhooks,
)
from app.core import intake_bias, observer
from app.core.allocation import Allocator
from app.db import migrations
from app.db.session import (
    POOL_OVERFLOW,
    POOL_SIZE,
    SLOT_TIMEOUT_S,
    Timeouts,
    build_engine,
    build_sessionmaker,
)
from app.errors import install_error_handlers
from app.metrics import MetricsMiddleware, build_metrics
from app.middleware import (
    BodyLimitMiddleware,
    HeadAsGetMiddleware,
    ProblemCORSMiddleware,
    RequestContextMiddleware,
)
from app.schemas.problem import Problem
from app.settings import Settings, get_settings
from app.turns import Turns

logger = logging.getLogger("bodycomp.webhooks")

API_DESCRIPTION = f"""Decision support for steering body weight and body composition.

Every error is an RFC 9457 problem document (`application/problem+json`) with a stable `type`,
and a `request_id` that is also in the `X-Request-ID` header. Authenticate with
`Authorization: Bearer <token>`.

Limits (each refused with 422 naming the field; the schemas below carry them too): a baseline
date from {limits.EARLIEST_DATE.isoformat()} to today (UTC); a subject's days, measurements
and plan targets at most {limits.MAX_HISTORY_DAYS} days (20 years) after its baseline, days
and measurements no later than tomorrow; forecasts of 1 to {limits.MAX_FORECAST_DAYS} days
(a subject's: 1 to {limits.MAX_SUBJECT_FORECAST_DAYS}); batches of 1 to
{limits.MAX_BATCH_DAYS} days. Names refuse every control character; notes keep tab, line
feed and carriage return and refuse the others. Integers may be written as numbers with a
zero fraction (`30.0`). A day log is stored whatever the plan's bounds: they bound the
recommendations, never the logs."""


def build_allocator() -> Allocator:
    """The allocation QP, compiled once per process (hook: called from the lifespan); it
    reports each solve's time to the request's recorder (``app.services.instruments``)."""
    from app.services.instruments import TimedAllocator

    return TimedAllocator()


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Engine, sessionmaker, the request turns and allocator are built once here and disposed of
    at shutdown; the observer's and the filter's compiled kernels are loaded here too."""
    settings: Settings = app.state.settings
    timeouts = Timeouts(
        connect_s=settings.database_connect_timeout_s,
        statement_ms=settings.database_statement_timeout_ms,
        lock_ms=settings.database_lock_timeout_ms,
        tcp_user_ms=settings.database_tcp_timeout_ms,
        margin_ms=settings.database_wait_margin_ms,
    )
    engine = build_engine(
        settings.database_url,
        echo=settings.database_echo,
        timeouts=timeouts,
        pooler=settings.database_pooler,
    )
    app.state.engine = engine
    app.state.sessionmaker = build_sessionmaker(engine)
    # the turns a request waits for in the event loop (app.deps): a session, a compute slot
    app.state.database_turns = Turns(POOL_SIZE + POOL_OVERFLOW, SLOT_TIMEOUT_S, "database slot")
    app.state.compute_turns = Turns(settings.compute_slots, settings.compute_wait_s, "compute slot")
    app.state.migration_heads = migrations.head_revisions()
    app.state.allocator = build_allocator()
    # every compiled kernel a request runs is compiled, or loaded from its cache, before any
    # request: the observer's replay, the filter's run and the forecast's spread
    observer.warm_up()
    intake_bias.warm_up()
    freeze_startup_heap()
    stop_delivering = start_delivery_worker(settings, app.state.sessionmaker)
    try:
        yield
    finally:
        stop_delivering()
        gc.unfreeze()
        engine.dispose()


def start_delivery_worker(settings: Settings, sessionmaker: Any) -> Callable[[], None]:
    """With ``APP_WEBHOOK_WORKER``, the webhook delivery worker in a thread of this process
    (app.services.delivery); what stops it. Without ``APP_WEBHOOK_KEY`` nothing can be
    signed: a warning, and no worker."""
    if not settings.webhook_worker:
        return lambda: None
    from app.services import delivery
    from app.services import webhooks as webhook_service

    crypt = webhook_service.cipher(settings.webhook_key)
    if crypt is None:
        logger.warning("APP_WEBHOOK_WORKER is on but APP_WEBHOOK_KEY is unset: no deliveries")
        return lambda: None
    policy = delivery.Policy.of(settings)
    deliverer = delivery.Deliverer(sessionmaker, crypt, policy)
    stop = threading.Event()
    thread = threading.Thread(
        target=deliverer.run, args=(stop,), name="webhook-delivery", daemon=True
    )
    thread.start()

    def stop_worker() -> None:
        stop.set()
        thread.join(timeout=3 * policy.timeout_s + 1)
        deliverer.close()

    return stop_worker


def freeze_startup_heap() -> None:
    """Collect, then move every object start-up made (the modules, the compiled allocator, the
    kernel, the app) to the collector's permanent generation, for the life of the process.

    They are about 200,000 objects, and a full collection walks every tracked object with the
    worker's GIL held: 125-180 ms in which none of the worker's requests moves (decision 0011).
    Frozen, a full collection walks only what requests have left behind. The lifespan unfreezes
    them at shutdown."""
    gc.collect()
    gc.freeze()


def _openapi(app: FastAPI) -> dict[str, Any]:
    if app.openapi_schema is None:
        schema = get_openapi(
            title=app.title,
            version=app.version,
            description=app.description,
            routes=app.routes,
            tags=app.openapi_tags,
        )
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        problem = Problem.model_json_schema(ref_template="#/components/schemas/{model}")
        components.update(problem.pop("$defs", {}))
        components["Problem"] = problem
        app.openapi_schema = openapi.refine(schema)
    return app.openapi_schema


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the application; tests pass explicit settings."""
    settings = settings or get_settings()
    # FastAPIOffline: /docs and /redoc serve Swagger UI / ReDoc from the package, no CDN
    app = FastAPIOffline(
        title="bodycomp",
        version="0.1.0",
        description=API_DESCRIPTION,
        lifespan=lifespan,
        generate_unique_id_function=openapi.operation_id,
        openapi_tags=openapi.TAGS,
    )
    app.state.settings = settings
    install_error_handlers(app)
    for module in (
        health,
        subjects,
        days,
        measurements,
        estimates,
        recommendations,
        forecast,
        fhir,
        alerts,
    ):
        app.include_router(module.router)
    app.include_router(tokens.router)
    app.include_router(webhooks.router)
    app.include_router(dashboard.router)
    app.include_router(pages.router)
    app.include_router(metrics.router)
    # added innermost first: request context wraps CORS wraps the body limit wraps HEAD
    app.add_middleware(HeadAsGetMiddleware)
    app.add_middleware(
        BodyLimitMiddleware,
        max_body_bytes=settings.max_body_bytes,
        body_timeout_s=settings.body_timeout_s,
    )
    app.add_middleware(
        ProblemCORSMiddleware,
        allow_origins=settings.cors_origins,
        allow_methods=["GET", "HEAD", "POST", "PUT", "PATCH", "DELETE"],
        allow_headers=[
            "Authorization",
            "Content-Type",
            "Idempotency-Key",
            "If-Match",
            "If-None-Match",
            "X-Request-ID",
        ],
        expose_headers=["ETag", "Location", "X-Request-ID", "Idempotent-Replayed"],
        max_age=600,
    )
    app.add_middleware(RequestContextMiddleware)
    # outermost: times the whole request, reads the matched route after the app ran
    app.state.metrics = build_metrics()
    app.add_middleware(MetricsMiddleware, metrics=app.state.metrics)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    return app
