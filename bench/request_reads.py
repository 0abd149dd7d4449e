"""The reads every request's dependencies run, CPU per read transaction on SQLite, in one process:
the statements as ``app/db/repository.py`` builds them against the way they were built before
decision 0014.

    python bench/request_reads.py [--rounds 30] [--calls 300]

Each variant opens a session as a request does, runs its statements and closes it (the rollback
included). Variants run ``--calls`` times per round, in an order that turns each round; the
figure is the median over the rounds of the mean CPU (``time.process_time``) per transaction,
and each is compared with its "before" from the same rounds. Writes
``bench/results/request_reads.json``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import table, write_json
from fastapi.testclient import TestClient
from http_load import create_bench_app
from sqlalchemy import select
from sqlalchemy.orm import Session
from write_path import seed

from app.db import repository
from app.db.migrations import upgrade_head
from app.db.models import ApiToken, Principal, Subject
from app.services import auth
from app.settings import Settings


def _subject_built_per_call(session: Session, sid: uuid.UUID) -> Subject | None:
    """``repository.get_subject`` before 0014: the select built on each call."""
    query = select(Subject).where(Subject.id == sid, Subject.deleted_at.is_(None))
    return session.scalars(query).first()


def _token_built_per_call(session: Session, token_hash: str) -> Any:
    """``repository.token_by_hash`` before 0014."""
    query = (
        select(ApiToken, Principal)
        .join(Principal, ApiToken.principal_id == Principal.id)
        .where(ApiToken.token_hash == token_hash)
    )
    return session.execute(query).first()


def variants(token_hash: str) -> dict[str, tuple[str | None, Callable[[Session, uuid.UUID], Any]]]:
    """name -> (the variant it is compared with, what a read transaction runs)."""

    def subject_then_plan(s: Session, sid: uuid.UUID) -> Any:
        return repository.get_subject(s, sid), repository.current_plan(s, sid)

    return {
        "token, built per call": (None, lambda s, _: _token_built_per_call(s, token_hash)),
        "token, built once": (
            "token, built per call",
            lambda s, _: repository.token_by_hash(s, token_hash),
        ),
        "subject, built per call": (None, _subject_built_per_call),
        "subject, built once": ("subject, built per call", repository.get_subject),
        "subject, then its plan (two statements)": (None, subject_then_plan),
        "subject with its plan (one statement)": (
            "subject, then its plan (two statements)",
            repository.get_subject_with_plan,
        ),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--calls", type=int, default=300)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'reads.db'}"
        upgrade_head(url)
        app = create_bench_app(Settings(database_url=url))
        with TestClient(app) as client:
            with app.state.sessionmaker(bind=app.state.engine) as session:
                _, secret = auth.create_token(session, "clinician", "bench")
            ids, _ = seed(client, {"Authorization": f"Bearer {secret}"}, 16, 10)
            subjects = [uuid.UUID(i) for i in ids]
            chosen = variants(auth.hash_secret(secret))
            order = list(chosen.items())
            cpu: dict[str, list[float]] = {name: [] for name in chosen}
            for rnd in range(args.rounds):
                turn = rnd % len(order)
                for name, (_, read) in order[turn:] + order[:turn]:
                    started = time.process_time()
                    for i in range(args.calls):
                        with app.state.sessionmaker(bind=app.state.engine) as session:
                            if read(session, subjects[i % len(subjects)]) is None:
                                raise RuntimeError(f"{name}: nothing read")
                    cpu[name].append((time.process_time() - started) / args.calls * 1e6)
    rows, summary = [], {}
    for name, (before, _) in chosen.items():
        median = statistics.median(cpu[name])
        ratio = None if before is None else median / statistics.median(cpu[before])
        summary[name] = {"median_us": median, "vs": before, "ratio": ratio, "rounds_us": cpu[name]}
        rows.append((name, median, "-" if ratio is None else f"{ratio:.2f}x {before}"))
    print(f"\n{args.rounds} rounds of {args.calls} read transactions each, SQLite, one process")
    print(table(["read transaction", "CPU us (median)", "against"], rows))
    print(f"wrote {write_json('request_reads', {'settings': vars(args), 'variants': summary})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
