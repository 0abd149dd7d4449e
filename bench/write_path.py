"""The day write's CPU in one process, without a network or a load tool: the recommendation path
(``PUT /v1/subjects/{id}/days/{day}``) against the bench's plain write of the same row.

    python bench/write_path.py [--writes 50] [--rounds 20] [--engines sqlite postgres]
                               [--subjects 64] [--history-days 60] [--breakdown]

The app is the one ``bench/http_load.py`` serves (the product app plus its plain-write route),
called through the ASGI test client in this process, one request at a time, so what is timed is
the CPU that a request costs the server (``time.process_time``, all threads) and, on PostgreSQL,
the database server's (``http_load.database_cpu``: run nothing else against it). Batches of
each endpoint alternate, ``--rounds`` times; the ratio is of CPU per write, compared within the
run: short batches, many rounds, and the median of the rounds' ratios, because this machine's
speed drifts by a third within a minute. This is what bounds the HTTP comparison on PostgreSQL (CPU-bound on 2 cores). ``--breakdown``
also times the steps of a write (``STEPS``: the app's worker thread's CPU inside each, per
write; nested steps are counted in their callers too). ``--postgres`` as in ``http_load``;
an unreachable server skips that engine with a message. Writes ``bench/results/write_path.json``.
"""

from __future__ import annotations

import argparse
import functools
import os
import random
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from datetime import date, timedelta
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import table, write_json
from fastapi.testclient import TestClient
from http_load import (
    DEFAULT_POSTGRES,
    create_bench_app,
    database_cpu,
    drop_database,
    logged_days,
    subject_payload,
)
from http_load import postgres_database as fresh_postgres

from app.db.migrations import upgrade_head
from app.services import auth
from app.settings import Settings


def seed(
    client: TestClient, headers: dict[str, str], n: int, history: int
) -> tuple[list[str], str]:
    """``n`` subjects with ``history`` logged days each (as ``http_load.subjects`` makes them);
    returns their ids and the last logged day."""
    base = date.today() - timedelta(days=history)
    ids = []
    for i in range(n):
        r = client.post("/v1/subjects", json=subject_payload(base), headers=headers)
        r.raise_for_status()
        sid = r.json()["id"]
        days = {"days": logged_days(base, i, history)}
        client.post(f"/v1/subjects/{sid}/days", json=days, headers=headers).raise_for_status()
        ids.append(sid)
    return ids, (base + timedelta(days=history - 1)).isoformat()


def run_engine(engine: str, url: str, args: argparse.Namespace) -> list[dict[str, Any]]:
    upgrade_head(url)
    settings = Settings(database_url=url)
    app = create_bench_app(settings)
    rng = random.Random(7)
    results = []
    with TestClient(app) as client:
        with app.state.sessionmaker(bind=app.state.engine) as session:
            _, token = auth.create_token(session, "clinician", "bench")
        headers = {"Authorization": f"Bearer {token}"}
        ids, day = seed(client, headers, args.subjects, args.history_days)
        trend = 100.0 - 0.05 * (args.history_days - 1)
        prefixes = {"plain_write": "/bench/subjects/", "recommendation": "/v1/subjects/"}

        def batch(prefix: str, n: int) -> None:
            for _ in range(n):
                sid = rng.choice(ids)
                body = {"weight_kg": round(trend + (rng.random() - 0.5) * 0.4, 3),
                        "energy_intake_kcal": 3000, "activity_delta": 5}  # fmt: skip
                client.put(
                    f"{prefix}{sid}/days/{day}", json=body, headers=headers
                ).raise_for_status()

        for prefix in prefixes.values():  # warm both paths
            batch(prefix, 30)
        steps = Steps() if args.breakdown else None
        for rnd in range(args.rounds):
            for name, prefix in prefixes.items():
                if steps is not None:
                    steps.endpoint = name
                db0, cpu0, wall0 = database_cpu(url), time.process_time(), time.perf_counter()
                batch(prefix, args.writes)
                cpu1, wall1, db1 = time.process_time(), time.perf_counter(), database_cpu(url)
                if steps is not None:
                    steps.endpoint = None
                r = {"engine": engine, "endpoint": name, "round": rnd, "writes": args.writes,
                     "cpu_ms_per_write": (cpu1 - cpu0) * 1e3 / args.writes,
                     "wall_ms_per_write": (wall1 - wall0) * 1e3 / args.writes}  # fmt: skip
                if db0 is not None and db1 is not None:
                    r["database_cpu_ms_per_write"] = (db1 - db0) * 1e3 / args.writes
                results.append(r)
                if rnd % 5 == 0 or rnd == args.rounds - 1:
                    print(f"  {engine:8s} round {rnd} {name:15s} CPU {r['cpu_ms_per_write']:5.2f} ms/write"
                          + (f" (database {r['database_cpu_ms_per_write']:4.2f})"
                             if "database_cpu_ms_per_write" in r else ""), flush=True)  # fmt: skip
        if steps is not None:
            writes = args.writes * args.rounds
            rows = [(label, *(steps.cpu[(name, label)] * 1e3 / writes for name in prefixes))
                    for label in steps.labels]  # fmt: skip
            print(f"\n{engine}: CPU of the app's thread inside each step, ms per write "
                  f"(the write slot: wall time)")  # fmt: skip
            print(table(["step", *prefixes], rows))
            results.append({"engine": engine, "endpoint": "breakdown_ms_per_write",
                            "steps": {name: {label: steps.cpu[(name, label)] * 1e3 / writes
                                             for label in steps.labels} for name in prefixes}})  # fmt: skip
            steps.close()
    app.state.engine.dispose()
    return results


# (module, function) pairs timed by --breakdown; callers reach them through the module, so
# replacing the module's attribute times every call
STEPS = [
    ("app.services.auth", "authenticate"),
    ("app.db.repository", "get_subject"),
    ("app.db.repository", "get_subject_with_plan"),
    ("app.db.repository", "current_plan"),
    ("app.db.repository", "lock_subject_with_plan"),
    ("app.db.repository", "day_window_rows"),
    ("app.db.repository", "day_window_rows_and_start"),
    ("app.services.estimation", "refresh"),
    ("app.core.observer", "replay"),
    ("app.services.estimation", "advise"),
    ("app.core.advisor", "advise_from"),
    ("app.db.repository", "claim_revision"),
    ("app.services.estimation", "issue"),
    ("app.db.repository", "issue_recommendation"),
    ("app.db.repository", "upsert_estimates"),
    ("app.db.repository", "store_day_log"),
    ("app.db.repository", "add_audit"),
    ("sqlalchemy.orm", "Session.flush"),
    ("sqlalchemy.orm", "Session.commit"),
]


SLOT = "write slot held (wall, SQLite)"


class Steps:
    """Wraps each of ``STEPS`` to add the calling thread's CPU time inside it to ``cpu`` under
    (the current ``endpoint``, the step), while ``endpoint`` is set; ``close`` unwraps."""

    def __init__(self) -> None:
        import importlib

        self.endpoint: str | None = None
        self.cpu: dict[tuple[str | None, str], float] = defaultdict(float)
        self.labels: list[str] = []
        self._undo: list[tuple[Any, str, Any]] = []
        for module_name, attr in STEPS:
            owner: Any = importlib.import_module(module_name)
            *path, name = attr.split(".")
            for part in path:
                owner = getattr(owner, part)
            label = f"{module_name.rsplit('.', 1)[-1]}.{attr}"
            original = getattr(owner, name)
            setattr(owner, name, self._timed(original, label))
            self._undo.append((owner, name, original))
            self.labels.append(label)
        self._time_the_write_slot()

    def _time_the_write_slot(self) -> None:
        """Add the wall time from taking SQLite's write slot to giving it back (``_Release``
        made, then called the first time) under ``SLOT``."""
        from app.db import session as db_session

        release = db_session._Release
        made, called = release.__init__, release.__call__
        steps = self

        def init(r: Any, *args: Any) -> None:
            made(r, *args)
            r.bench_taken = time.perf_counter()

        def call(r: Any) -> None:
            if not r._done and steps.endpoint is not None:
                steps.cpu[(steps.endpoint, SLOT)] += time.perf_counter() - r.bench_taken
            called(r)

        release.__init__, release.__call__ = init, call  # type: ignore[method-assign]
        self._undo += [(release, "__init__", made), (release, "__call__", called)]
        self.labels.append(SLOT)

    def _timed(self, fn: Any, label: str) -> Any:
        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                if self.endpoint is not None:
                    self.cpu[(self.endpoint, label)] += time.thread_time() - start

        return timed

    def close(self) -> None:
        for owner, name, original in reversed(self._undo):
            setattr(owner, name, original)


def _mean(runs: list[dict[str, Any]], endpoint: str, key: str) -> float:
    """The mean of ``key`` over the runs of ``endpoint`` (0 where a run lacks it)."""
    xs: list[float] = [r.get(key, 0.0) for r in runs if r["endpoint"] == endpoint]
    return sum(xs) / len(xs)


def summarise(results: list[dict[str, Any]], engines: list[str]) -> list[tuple[Any, ...]]:
    rows = []
    for engine in engines:
        runs = [r for r in results if r["engine"] == engine and "cpu_ms_per_write" in r]
        if not runs:
            continue
        by_round: dict[int, dict[str, float]] = {}
        for r in runs:
            total = r["cpu_ms_per_write"] + r.get("database_cpu_ms_per_write", 0.0)
            by_round.setdefault(r["round"], {})[r["endpoint"]] = total
        ratios = sorted(x["plain_write"] / x["recommendation"] for x in by_round.values())
        median = statistics.median(ratios)
        plain = _mean(runs, "plain_write", "cpu_ms_per_write")
        rec = _mean(runs, "recommendation", "cpu_ms_per_write")
        dplain = _mean(runs, "plain_write", "database_cpu_ms_per_write")
        drec = _mean(runs, "recommendation", "database_cpu_ms_per_write")
        rows.append((engine, plain, rec, rec + drec - plain - dplain, dplain, drec, median,
                     f"{ratios[len(ratios) // 4]:.3f}-{ratios[(3 * len(ratios)) // 4]:.3f}"))  # fmt: skip
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--writes", type=int, default=50, help="writes per batch")
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--engines", nargs="+", default=["sqlite", "postgres"],
                    choices=["sqlite", "postgres"])  # fmt: skip
    ap.add_argument("--subjects", type=int, default=64)
    ap.add_argument("--history-days", type=int, default=60)
    ap.add_argument("--postgres", default=os.environ.get("BENCH_POSTGRES_URL", DEFAULT_POSTGRES))
    ap.add_argument("--breakdown", action="store_true", help="also time each step of a write")
    args = ap.parse_args()
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bodycomp-write-") as tmp:
        for engine in args.engines:
            if engine == "sqlite":
                results += run_engine(engine, f"sqlite:///{tmp}/bench.db", args)
                continue
            created = fresh_postgres(args.postgres)
            if created is None:
                continue
            url, name = created
            try:
                results += run_engine(engine, url, args)
            finally:
                drop_database(args.postgres, name)
    rows = summarise(results, args.engines)
    print(f"\n{args.rounds} rounds of {args.writes} writes each way, {args.subjects} subjects x "
          f"{args.history_days} days, one request at a time in process")  # fmt: skip
    print(table(["engine", "plain CPU ms", "rec CPU ms", "rec extra ms (all CPU)", "plain database ms",
                 "rec database ms", "plain / rec (all CPU, median)", "quartiles"], rows))  # fmt: skip
    print(f"wrote {write_json('write_path', {'settings': vars(args), 'runs': results})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
