"""What the use cases report about their own work: the time of each observer replay and of
each allocator solve, and each recommendation issued by its status.

They report to the :class:`Recorder` bound for the current request (:func:`recording`; the
HTTP app binds one per request that writes into that app's own metrics registry) and to a
recorder that drops everything otherwise (the CLI, bench/, tests calling use cases directly).
The binding is a context variable, so it follows a request into the worker thread its
route runs in; the use cases' signatures stay as they are. Nothing here knows about HTTP or
the metrics library.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import ParamSpec, Protocol, TypeVar

import numpy.typing as npt

from app.core.allocation import (
    AllocationLimits,
    AllocationResult,
    Allocator,
    SlopeFloor,
    Smoothing,
)

P = ParamSpec("P")
R = TypeVar("R")


class Recorder(Protocol):
    """Receives the use cases' figures (seconds are wall time, ``time.perf_counter``)."""

    def replayed(self, seconds: float) -> None:
        """An observer replay over a subject's history took ``seconds``."""

    def solved(self, seconds: float) -> None:
        """An allocator solve took ``seconds``."""

    def issued(self, status: str) -> None:
        """A recommendation (a new version) was issued with ``status``."""


class NullRecorder:
    """Drops every figure: the recorder outside a request of the HTTP app."""

    def replayed(self, seconds: float) -> None:
        pass

    def solved(self, seconds: float) -> None:
        pass

    def issued(self, status: str) -> None:
        pass


NULL_RECORDER = NullRecorder()  # holds no state: one for every context
_current: ContextVar[Recorder] = ContextVar("bodycomp_recorder", default=NULL_RECORDER)


def current() -> Recorder:
    """The recorder bound for this request (a :class:`NullRecorder` when none is)."""
    return _current.get()


@contextmanager
def recording(recorder: Recorder) -> Iterator[None]:
    """Bind ``recorder`` for the code run inside the block (and the threads it hands work
    to with a copy of its context, as Starlette's thread pool does)."""
    token = _current.set(recorder)
    try:
        yield
    finally:
        _current.reset(token)


def timed_replay(fn: Callable[P, R]) -> Callable[P, R]:
    """Report each call's time to :meth:`Recorder.replayed` (a call that raises is not
    reported: it replayed nothing that was used)."""

    @functools.wraps(fn)
    def timed(*args: P.args, **kwargs: P.kwargs) -> R:
        started = time.perf_counter()
        result = fn(*args, **kwargs)
        current().replayed(time.perf_counter() - started)
        return result

    return timed


class TimedAllocator(Allocator):
    """The allocator, reporting the time of each :meth:`solve` (including any wait for the
    allocator's lock) to :meth:`Recorder.solved`. The core calls ``solve`` inside its advice
    and forecasts; timing it here keeps the core free of any recording."""

    def solve(
        self,
        A: npt.ArrayLike,
        b: float,
        u_bar: npt.ArrayLike,
        limits: AllocationLimits,
        smoothing: Smoothing | None = None,
        floor: SlopeFloor | None = None,
    ) -> AllocationResult:
        started = time.perf_counter()
        result = super().solve(A, b, u_bar, limits, smoothing, floor)
        current().solved(time.perf_counter() - started)
        return result
