"""Re-estimate stored subjects after a model or parameter change (``bodycomp reestimate``).

Each subject is replayed from its baseline in its own write transaction, the one a day write
takes (``write_transaction``: the subject's row lock on PostgreSQL, the database's write lock
on SQLite), so a write of the API to the same subject waits for it or is read by it, never lost.
The replayed rows are stamped with ``estimation.MODEL_VERSION``: a subject whose every stored
row carries the current version is done, and a rerun after a kill skips it. The issued
recommendations are records of what was told and stay as they are: the next read or write of a
subject issues its next advice from the new estimates (its fingerprint holds the model version
and the estimate), and the report says how far that advice moved.

Subjects are partitioned over worker processes (``workers``), each with its own engine and
allocator; the parent lists the subjects, writes the report as the workers finish them and
calls ``progress``. Decision record: docs/decisions/0034-reestimate.md.
"""

from __future__ import annotations

import json
import math
import os
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from itertools import pairwise
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Literal

from sqlalchemy import Engine
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from app.core import observer
from app.core.allocation import Allocator
from app.db import repository
from app.db.session import (
    DatabaseBusy,
    SubjectGone,
    Timeouts,
    build_engine,
    build_sessionmaker,
    write_transaction,
)
from app.services import alerts, estimation, instruments
from app.settings import get_settings

Status = Literal["reestimated", "dry_run", "current", "no_estimates", "gone", "failed"]
DEFAULT_THRESHOLD_KCAL = 50.0
REPORT_FILE_MODE = 0o600  # the report holds health figures
ATTEMPTS = 3  # a subject whose lock or database turn timed out is tried again this often
CHUNK_MAX = 25  # subjects a worker takes at a time


@dataclass(frozen=True, slots=True)
class Selection:
    """Which subjects: ``all`` the live ones with stored estimates, those with a day log
    written or a measurement added at or after ``since``, or the ``subject_ids`` given. With
    ``force`` (and always for ``subject_ids``) a subject is replayed even when the current
    model version made every one of its rows."""

    kind: Literal["all", "since", "subjects"]
    since: datetime | None = None
    subject_ids: tuple[uuid.UUID, ...] = ()
    force: bool = False

    @property
    def stale_only(self) -> bool:
        return self.kind != "subjects" and not self.force


@dataclass(frozen=True, slots=True)
class Options:
    """How: ``dry_run`` computes every report line and stores nothing (each transaction rolled
    back); a subject's advice moved more than ``threshold_kcal`` is marked for review."""

    dry_run: bool = False
    threshold_kcal: float = DEFAULT_THRESHOLD_KCAL
    stale_only: bool = True


@dataclass(slots=True)
class Summary:
    """What a run did: subjects by status, those whose advice moved more than the threshold,
    and the wall time."""

    model_version: str
    dry_run: bool
    threshold_kcal: float
    selected: int = 0
    statuses: dict[str, int] = field(default_factory=dict)
    review: list[str] = field(default_factory=list)
    subject_years: float = 0.0
    seconds: float = 0.0
    workers: int = 1

    def count(self, line: dict[str, Any]) -> None:
        status = line["status"]
        self.statuses[status] = self.statuses.get(status, 0) + 1
        if line.get("review"):
            self.review.append(line["subject_id"])
        self.subject_years += line.get("days", 0) / 365.25

    def as_line(self) -> dict[str, Any]:
        return {
            "kind": "summary",
            "model_version": self.model_version,
            "dry_run": self.dry_run,
            "threshold_kcal": self.threshold_kcal,
            "selected": self.selected,
            "statuses": dict(sorted(self.statuses.items())),
            "review": sorted(self.review),
            "subject_years": round(self.subject_years, 3),
            "seconds": round(self.seconds, 3),
            "workers": self.workers,
        }


def select_subjects(
    session: Session, selection: Selection
) -> tuple[list[uuid.UUID], list[uuid.UUID]]:
    """The subjects to replay, by id, and those of ``selection.subject_ids`` that name no live
    subject."""
    version = estimation.MODEL_VERSION
    if selection.kind == "subjects":
        wanted = sorted(set(selection.subject_ids))
        live = repository.live_subjects_among(session, wanted)
        found = set(live)
        return live, [sid for sid in wanted if sid not in found]
    since = selection.since if selection.kind == "since" else None
    ids = repository.subjects_to_reestimate(
        session, version, since=since, stale_only=selection.stale_only
    )
    return ids, []


class _RolledBack(Exception):
    """Raised inside a dry run's transaction so that ``write_transaction`` rolls it back."""


def _change(after: float | None, before: float | None) -> float | None:
    return None if after is None or before is None else after - before


def reestimate_subject(
    session: Session, subject_id: uuid.UUID, allocator: Allocator | None, options: Options
) -> dict[str, Any]:
    """Replay one subject from its baseline in its own write transaction and store its
    estimates stamped with the current model version (nothing with ``options.dry_run``); its
    report line. A subject the current version made every row of is left as it is when
    ``options.stale_only``."""
    version = estimation.MODEL_VERSION
    line: dict[str, Any] = {"kind": "subject", "subject_id": str(subject_id)}
    subject = repository.get_subject(session, subject_id)
    if subject is None:
        return {**line, "status": "gone"}
    line.update(owner_id=str(subject.owner_id), external_id=subject.external_id)
    t: dict[str, float] = {"start": time.perf_counter()}
    try:
        with write_transaction(session, subject) as plan:
            t["lock"] = time.perf_counter()
            stored = repository.stored_estimates(session, subject.id, version)
            line.update(model_versions_before=stored.versions, estimates_before=stored.rows)
            if stored.rows == 0:
                return {**line, "status": "no_estimates"}
            if options.stale_only and stored.stale == 0:
                return {**line, "status": "current"}
            t["check"] = time.perf_counter()
            window = estimation.replay(session, subject, plan, subject.baseline_date)
            t["replay"] = time.perf_counter()
            advice = estimation.advise_if_planned(subject, allocator, window)
            t["advise"] = time.perf_counter()
            line.update(_moved(session, subject.id, stored, window, advice, options))
            t["report"] = time.perf_counter()
            for row in window.pending:
                row["model_version"] = version
            estimation.store(session, window)
            alerts.evaluate(session, subject, alerts.lookback_start(subject))
            t["store"] = time.perf_counter()
            if options.dry_run:
                raise _RolledBack
        status: Status = "reestimated"
    except _RolledBack:
        status = "dry_run"
    except SubjectGone:
        return {**line, "status": "gone"}
    t["commit"] = time.perf_counter()  # or the rollback of a dry run
    line["seconds"] = _phases(t)
    return {**line, "status": status, "model_version": version}


def _phases(t: dict[str, float]) -> dict[str, float]:
    """Each phase's seconds from the times it ended (``t``, in order, from ``start``), and the
    total."""
    names = list(t)
    out = {b: t[b] - t[a] for a, b in pairwise(names)}
    out["total"] = t[names[-1]] - t[names[0]]
    return out


def _moved(
    session: Session,
    subject_id: uuid.UUID,
    stored: repository.StoredEstimates,
    window: estimation.Window,
    advice: dict[str, Any] | None,
    options: Options,
) -> dict[str, Any]:
    """The report's figures: the latest fat estimate and the next advice, before and after."""
    rows = window.pending
    latest = rows[-1] if rows else None
    fat_after = None if latest is None else latest["fat_mass_kg"]
    moved: dict[str, Any] = {
        "days": len(rows),
        "estimates_after": len(rows),
        "estimate_date": None if latest is None else latest["date"].isoformat(),
        "estimate_date_before": None
        if stored.latest_date is None
        else stored.latest_date.isoformat(),
        "fat_mass_kg_before": stored.latest_fat_kg,
        "fat_mass_kg_after": fat_after,
        "fat_mass_change_kg": _change(fat_after, stored.latest_fat_kg),
    }
    if advice is None:
        return {**moved, "advice_date": None, "review": False}
    issued = repository.latest_recommendation(session, subject_id, advice["date"])
    ei_before = None if issued is None else issued.energy_intake_kcal
    delta_before = None if issued is None else issued.activity_delta
    ei_change = _change(advice["energy_intake_kcal"], ei_before)
    return {
        **moved,
        "advice_date": advice["date"].isoformat(),
        "advice_version_before": None if issued is None else issued.version,
        "advice_status_after": advice["status"],
        "energy_intake_kcal_before": ei_before,
        "energy_intake_kcal_after": advice["energy_intake_kcal"],
        "energy_intake_change_kcal": ei_change,
        "activity_delta_before": delta_before,
        "activity_delta_after": advice["activity_delta"],
        "activity_delta_change": _change(advice["activity_delta"], delta_before),
        "review": ei_change is not None and abs(ei_change) > options.threshold_kcal,
    }


def reestimate_with_retries(
    make_session: sessionmaker[Session],
    subject_id: uuid.UUID,
    allocator: Allocator | None,
    options: Options,
) -> dict[str, Any]:
    """:func:`reestimate_subject` in a session of its own; a lock or a turn that timed out
    (another writer held the subject) is tried again, other errors make a ``failed`` line (the
    subject stays stale: the next run replays it)."""
    for attempt in range(1, ATTEMPTS + 1):
        with make_session() as session:
            try:
                return reestimate_subject(session, subject_id, allocator, options)
            except (DatabaseBusy, OperationalError) as exc:
                if attempt == ATTEMPTS:
                    return _failed(subject_id, exc)
            except Exception as exc:  # one subject's failure does not stop the run
                return _failed(subject_id, exc)
    raise AssertionError("unreachable")


def _failed(subject_id: uuid.UUID, exc: BaseException) -> dict[str, Any]:
    reason = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return {
        "kind": "subject",
        "subject_id": str(subject_id),
        "status": "failed",
        "error": f"{type(exc).__name__}: {reason}"[:300],
    }


# the run: subjects partitioned over worker processes


def timeouts() -> Timeouts:
    """The database timeouts of the settings, as the served app takes them."""
    s = get_settings()
    return Timeouts(
        connect_s=s.database_connect_timeout_s,
        statement_ms=s.database_statement_timeout_ms,
        lock_ms=s.database_lock_timeout_ms,
        tcp_user_ms=s.database_tcp_timeout_ms,
        margin_ms=s.database_wait_margin_ms,
    )


@dataclass(slots=True)
class _Worker:
    engine: Engine
    sessions: sessionmaker[Session]
    allocator: Allocator


_worker: _Worker | None = None


def _start_worker(url: str) -> None:
    """A worker process's engine (one connection), sessionmaker and allocator."""
    global _worker
    engine = build_engine(url, timeouts=timeouts(), pool_size=1, max_overflow=0)
    _worker = _Worker(engine, build_sessionmaker(engine), instruments.TimedAllocator())
    observer.warm_up()  # the replay kernel compiled or loaded before the first subject


def _stop_worker() -> None:
    global _worker
    if _worker is not None:
        _worker.engine.dispose()
        _worker = None


def _chunk(ids: Sequence[str], options: Options) -> list[dict[str, Any]]:
    """A worker's task: some subjects, one transaction each."""
    assert _worker is not None, "the worker's initializer builds it"
    return [
        reestimate_with_retries(_worker.sessions, uuid.UUID(i), _worker.allocator, options)
        for i in ids
    ]


@contextmanager
def _report(path: Path | None) -> Iterator[Callable[[dict[str, Any]], None]]:
    """A writer of JSON lines appended to ``path`` (created 0600), flushed line by line."""
    if path is None:
        yield lambda _line: None
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, REPORT_FILE_MODE)
    with os.fdopen(descriptor, "a", encoding="utf-8") as out:

        def write(line: dict[str, Any]) -> None:
            out.write(json.dumps(line, sort_keys=True) + "\n")
            out.flush()

        yield write


def _chunks(ids: Sequence[uuid.UUID], workers: int) -> list[list[str]]:
    """The subjects in chunks: small enough that the workers stay busy to the end."""
    size = max(1, min(CHUNK_MAX, math.ceil(len(ids) / (workers * 8))))
    text = [str(i) for i in ids]
    return [text[i : i + size] for i in range(0, len(text), size)]


def run(
    url: str,
    selection: Selection,
    options: Options,
    *,
    workers: int = 1,
    report: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Summary:
    """Re-estimate the selected subjects of the database at ``url`` over ``workers``
    processes (1: in this process), appending one report line per subject and a summary line
    to ``report``. Returns the summary."""
    started = time.perf_counter()
    options = Options(options.dry_run, options.threshold_kcal, selection.stale_only)
    summary = Summary(estimation.MODEL_VERSION, options.dry_run, options.threshold_kcal)
    summary.workers = workers
    listing = build_engine(url, timeouts=timeouts(), pool_size=1, max_overflow=0)
    try:
        with build_sessionmaker(listing)() as session:
            ids, unknown = select_subjects(session, selection)
    finally:
        listing.dispose()
    summary.selected = len(ids) + len(unknown)
    with _report(report) as write:

        def done(lines: Iterable[dict[str, Any]]) -> None:
            counted = 0
            for line in lines:
                write(line)
                summary.count(line)
                counted += 1
            if progress is not None and counted:
                progress(sum(summary.statuses.values()), summary.selected)

        done({"kind": "subject", "subject_id": str(i), "status": "gone"} for i in unknown)
        if workers == 1:
            _run_here(url, ids, options, done)
        else:
            _run_in_workers(url, ids, options, workers, done)
        summary.seconds = time.perf_counter() - started
        write(summary.as_line())
    return summary


def _run_here(
    url: str,
    ids: Sequence[uuid.UUID],
    options: Options,
    done: Callable[[Iterable[dict[str, Any]]], None],
) -> None:
    _start_worker(url)
    try:
        assert _worker is not None
        for sid in ids:
            done([reestimate_with_retries(_worker.sessions, sid, _worker.allocator, options)])
    finally:
        _stop_worker()


def _run_in_workers(
    url: str,
    ids: Sequence[uuid.UUID],
    options: Options,
    workers: int,
    done: Callable[[Iterable[dict[str, Any]]], None],
) -> None:
    # spawn: a fresh interpreter per worker (no engine, lock or thread inherited by fork)
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=get_context("spawn"),
        initializer=_start_worker,
        initargs=(url,),
    )
    try:
        pending: set[Future[list[dict[str, Any]]]] = {
            pool.submit(_chunk, chunk, options) for chunk in _chunks(ids, workers)
        }
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                done(future.result())
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
