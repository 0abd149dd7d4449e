"""The day write's CPU in one process, without a network or a load tool: the product's day
``PUT`` (re-estimate and recommendation) against the floor's (``bench/floor_app.py``).

    python bench/write_path.py [--writes 50] [--rounds 20] [--engines sqlite postgres]
                               [--subjects 64] [--breakdown]

Both apps run on one database through the ASGI test client in this process, one request at a
time, each logging consecutive mornings of its own subjects (as ``bench/http_load.py`` does),
so what is timed is the CPU a request costs the server (``time.process_time``, all threads).
Batches of each app alternate, ``--rounds`` times; the table gives the median of the rounds'
ratios. ``--breakdown`` also times the product's steps (``STEPS``: the app's worker thread's
CPU inside each, per write; nested steps count in their callers too). An unreachable
PostgreSQL skips that engine. Writes ``bench/results/write_path.json``.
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
from datetime import timedelta
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import floor_app
from common import table, write_json
from fastapi.testclient import TestClient
from http_load import DEFAULT_POSTGRES, drop_database, next_days, postgres_database, seed_with

from app.db.migrations import upgrade_head
from app.main import create_app
from app.services import auth
from app.settings import Settings

APPS = {"product": "/v1/subjects/", "floor": "/floor/subjects/"}


def run_engine(engine: str, url: str, args: argparse.Namespace) -> list[dict[str, Any]]:
    upgrade_head(url)
    os.environ["DATABASE_URL"] = url  # the floor reads it, as under uvicorn
    product = create_app(Settings(database_url=url))
    rng = random.Random(7)
    results = []
    with TestClient(product) as client, TestClient(floor_app.create_app()) as floor:
        with product.state.sessionmaker() as session:
            _, token = auth.create_token(session, "clinician", "bench")
        headers = {"Authorization": f"Bearer {token}"}
        client.headers.update(headers)
        clients = {"product": client, "floor": floor}
        subjects = {name: seed_with(client, args.subjects) for name in APPS}
        days = {name: next_days(url, *subjects[name]) for name in APPS}

        def batch(name: str, n: int) -> None:
            ids, base = subjects[name]
            for _ in range(n):
                i = rng.randrange(len(ids))
                day = (base + timedelta(days=days[name][i])).isoformat()
                days[name][i] += 1
                body = {"weight_kg": round(95 + rng.random() * 0.4, 2),
                        "energy_intake_kcal": 2900, "activity_delta": 4}  # fmt: skip
                clients[name].put(
                    f"{APPS[name]}{ids[i]}/days/{day}", json=body, headers=headers
                ).raise_for_status()

        for name in APPS:  # warm both paths
            batch(name, 30)
        steps = Steps() if args.breakdown else None
        for rnd in range(args.rounds):
            for name in APPS if rnd % 2 == 0 else list(APPS)[::-1]:
                if steps is not None:
                    steps.endpoint = name
                cpu0, wall0 = time.process_time(), time.perf_counter()
                batch(name, args.writes)
                cpu1, wall1 = time.process_time(), time.perf_counter()
                if steps is not None:
                    steps.endpoint = None
                r = {"engine": engine, "app": name, "round": rnd, "writes": args.writes,
                     "cpu_ms_per_write": (cpu1 - cpu0) * 1e3 / args.writes,
                     "wall_ms_per_write": (wall1 - wall0) * 1e3 / args.writes}  # fmt: skip
                results.append(r)
                if rnd % 5 == 0 or rnd == args.rounds - 1:
                    print(f"  {engine:8s} round {rnd} {name:8s} CPU {r['cpu_ms_per_write']:5.2f} "
                          f"ms/write, wall {r['wall_ms_per_write']:5.2f}", flush=True)  # fmt: skip
        if steps is not None:
            writes = args.writes * args.rounds
            rows = [(label, steps.cpu[("product", label)] * 1e3 / writes) for label in steps.labels]
            print(f"\n{engine}: CPU of the product's thread inside each step, ms per write")
            print(table(["step", "product"], rows))
            results.append({"engine": engine, "app": "breakdown_ms_per_write",
                            "steps": {label: steps.cpu[("product", label)] * 1e3 / writes
                                      for label in steps.labels}})  # fmt: skip
            steps.close()
    product.state.engine.dispose()
    return results


# (module, function) pairs timed by --breakdown; callers reach them through the module, so
# replacing the module's attribute times every call
STEPS = [
    ("app.services.auth", "authenticate"),
    ("app.db.repository", "get_subject"),
    ("app.db.repository", "lock_subject_with_plan"),
    ("app.db.repository", "day_window_rows"),
    ("app.db.repository", "day_window_rows_and_start"),
    ("app.services.alerts", "evaluate"),
    ("app.services.estimation", "replay"),
    ("app.core.observer", "replay"),
    ("app.services.estimation", "advise"),
    ("app.core.advisor", "advise_from"),
    ("app.services.estimation", "issue"),
    ("app.db.repository", "issue_recommendation"),
    ("app.db.repository", "upsert_estimates"),
    ("app.db.repository", "store_day_log"),
    ("app.db.repository", "add_audit"),
    ("sqlalchemy.orm", "Session.flush"),
    ("sqlalchemy.orm", "Session.commit"),
]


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


def summarise(results: list[dict[str, Any]], engines: list[str]) -> list[tuple[Any, ...]]:
    rows = []
    for engine in engines:
        runs = [r for r in results if r["engine"] == engine and "cpu_ms_per_write" in r]
        if not runs:
            continue
        by_round: dict[int, dict[str, float]] = {}
        for r in runs:
            by_round.setdefault(r["round"], {})[r["app"]] = r["cpu_ms_per_write"]
        ratios = sorted(x["floor"] / x["product"] for x in by_round.values())

        def med(app: str, rs: list[dict[str, Any]] = runs) -> float:
            return statistics.median(r["cpu_ms_per_write"] for r in rs if r["app"] == app)

        rows.append((engine, round(med("floor"), 2), round(med("product"), 2),
                     round(med("product") - med("floor"), 2), round(statistics.median(ratios), 3),
                     f"{ratios[len(ratios) // 4]:.3f}-{ratios[(3 * len(ratios)) // 4]:.3f}"))  # fmt: skip
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--writes", type=int, default=50, help="writes per batch")
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--engines", nargs="+", default=["sqlite", "postgres"],
                    choices=["sqlite", "postgres"])  # fmt: skip
    ap.add_argument("--subjects", type=int, default=64)
    ap.add_argument("--postgres", default=os.environ.get("BENCH_POSTGRES_URL", DEFAULT_POSTGRES))
    ap.add_argument("--breakdown", action="store_true", help="also time each step of a write")
    args = ap.parse_args()
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bodycomp-write-") as tmp:
        for engine in args.engines:
            if engine == "sqlite":
                results += run_engine(engine, f"sqlite:///{tmp}/bench.db", args)
                continue
            url = postgres_database(args.postgres)
            if url is None:
                continue
            try:
                results += run_engine(engine, url, args)
            finally:
                drop_database(args.postgres, url)
    rows = summarise(results, args.engines)
    print(f"\n{args.rounds} rounds of {args.writes} writes each way, {args.subjects} subjects "
          "each, one request at a time in process")  # fmt: skip
    print(table(["engine", "floor CPU ms", "product CPU ms", "product extra ms",
                 "floor / product (median)", "quartiles"], rows))  # fmt: skip
    print(f"wrote {write_json('write_path', {'settings': vars(args), 'runs': results})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
