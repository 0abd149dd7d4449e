"""The application as ``bodycomp serve`` runs it in stock uvicorn, and workers that stop in
bounded time (decisions 0021 and 0035).

uvicorn's own settings bound what it offers (``app.cli``: the h11 parser's head size, keep-alive,
the per-worker connection cap, the graceful shutdown); the proxy in front (deploy/haproxy.cfg)
bounds what it does not (the time to send a head, slow clients).

* ``create_served_app``: the application factory the workers run. On SIGTERM or SIGINT a
  worker finishes its in-flight requests within ``shutdown_grace_s`` (uvicorn's graceful
  shutdown) and has exited ``STOP_MARGIN_S`` later at the latest, even if a request's thread
  is still computing; a worker of a supervisor that dies (SIGKILL) stops the same way.
"""

from __future__ import annotations

import functools
import logging
import multiprocessing
import os
import signal
import threading
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from types import FrameType
from typing import Any

from fastapi import FastAPI

from app.settings import Settings, get_settings

logger = logging.getLogger("bodycomp.server")

# A worker that still runs this long after its graceful shutdown began (a request's thread
# computing past the grace period) ends with os._exit.
STOP_MARGIN_S = 5.0


# the application the workers serve, and how they stop


def create_served_app() -> FastAPI:
    """``create_app()`` whose lifespan arms the bounded stop (the factory ``serve`` runs)."""
    from app.main import create_app

    settings = get_settings()
    app = create_app(settings)
    inner = app.router.lifespan_context

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[Any]:
        # uvicorn installs its signal handlers before the lifespan starts, in the main thread
        arm_bounded_stop(settings)
        watch_supervisor()
        async with inner(app) as state:
            yield state

    app.router.lifespan_context = lifespan
    return app


def arm_bounded_stop(settings: Settings) -> None:
    """Chain onto the server's SIGTERM and SIGINT handlers: the first of them starts a clock
    that ends the process ``shutdown_grace_s + STOP_MARGIN_S`` later if it is still alive."""
    if threading.current_thread() is not threading.main_thread():
        return
    limit = settings.shutdown_grace_s + STOP_MARGIN_S
    armed = threading.Event()

    def stop_clock() -> None:
        logger.error(
            "still running %.0f s after the stop signal (grace period %d s): exiting",
            limit,
            settings.shutdown_grace_s,
        )
        logging.shutdown()
        os._exit(1)

    def on_stop(
        previous: Callable[[int, FrameType | None], Any], sig: int, frame: FrameType | None
    ) -> None:
        if not armed.is_set():
            armed.set()
            timer = threading.Timer(limit, stop_clock)
            timer.daemon = True
            timer.start()
        previous(sig, frame)

    for sig in (signal.SIGTERM, signal.SIGINT):
        previous = signal.getsignal(sig)
        if callable(previous):
            signal.signal(sig, functools.partial(on_stop, previous))


def watch_supervisor() -> None:
    """In a worker process: SIGTERM to itself when the supervisor that started it is gone
    (killed with SIGKILL, say), so that no orphan keeps serving on the port."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return  # not a worker: the process is the server itself

    def watch() -> None:
        parent.join()  # returns when the parent's end of the pipe closes: it has exited
        logger.error("the supervisor (pid %s) is gone: stopping", parent.pid)
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=watch, name="supervisor-watch", daemon=True).start()
