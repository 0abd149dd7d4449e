"""The day ``PUT``'s latency with and without a subscribed receiver that never answers
(issue 31 item 3: "a receiver that hangs does not delay writes").

    python bench/webhooks.py [--writes 100] [--rounds 6] [--subjects 16]
                             [--engines sqlite postgres]

One app per engine, served in this process through the ASGI test client with its delivery
worker running inside it (``APP_WEBHOOK_WORKER``, as under ``bodycomp serve``), one request at
a time. Rounds alternate two arms: ``none`` (no endpoint: the write looks for subscribers and
finds none) and ``hanging`` (an admin's endpoint hears every event at a local receiver that
accepts the connection and never answers: every write adds an outbox row, and the worker keeps
trying them, each try held for the whole ``webhook_timeout_s``, retried after 0.5 s). Each PUT
is timed from request to response (wall clock); the table gives each arm's p50, p99 and max
over every round. An unreachable PostgreSQL skips that engine. Writes
``bench/results/webhooks.json``.
"""

from __future__ import annotations

import argparse
import random
import statistics
import sys
import tempfile
import threading
import time
from datetime import timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import table, write_json
from cryptography.fernet import Fernet
from fastapi.testclient import TestClient
from http_load import DEFAULT_POSTGRES, drop_database, next_days, postgres_database, seed_with
from pydantic import SecretStr
from sqlalchemy import func, select

from app.db.migrations import upgrade_head
from app.db.models import WebhookDelivery
from app.main import create_app
from app.services import auth
from app.settings import Settings

TIMEOUT_S = 2.0


class Hanging:
    """A receiver that reads each request and never answers (until closed)."""

    def __init__(self) -> None:
        self.release = threading.Event()
        self.requests = 0
        hanging = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                self.rfile.read(int(self.headers.get("content-length", "0")))
                hanging.requests += 1
                hanging.release.wait(60)

            def log_message(self, *_: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}/hook"

    def close(self) -> None:
        self.release.set()
        self.server.shutdown()
        self.server.server_close()


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def run_engine(engine: str, url: str, args: argparse.Namespace) -> list[dict[str, Any]]:
    upgrade_head(url)
    settings = Settings(
        database_url=url, webhook_key=SecretStr(Fernet.generate_key().decode()),
        webhook_worker=True, webhook_timeout_s=TIMEOUT_S, webhook_lease_s=4 * TIMEOUT_S,
        webhook_backoff_s=0.5, webhook_backoff_max_s=0.5, webhook_poll_s=0.05,
        webhook_max_attempts=30,
    )  # fmt: skip
    app = create_app(settings)
    receiver = Hanging()
    rng = random.Random(7)
    latencies: dict[str, list[float]] = {"none": [], "hanging": []}
    try:
        with TestClient(app) as client:
            with app.state.sessionmaker() as session:
                _, clinician = auth.create_token(session, "clinician", "bench")
                _, admin = auth.create_token(session, "admin", "bench-admin")
            client.headers.update({"Authorization": f"Bearer {clinician}"})
            ids, base = seed_with(client, args.subjects)
            days = next_days(url, ids, base)

            def batch(n: int, into: list[float] | None) -> None:
                for _ in range(n):
                    i = rng.randrange(len(ids))
                    day = (base + timedelta(days=days[i])).isoformat()
                    days[i] += 1
                    body = {"weight_kg": round(95 + rng.random() * 0.4, 2),
                            "energy_intake_kcal": 2900, "activity_delta": 4}  # fmt: skip
                    t0 = time.perf_counter()
                    client.put(f"/v1/subjects/{ids[i]}/days/{day}", json=body).raise_for_status()
                    if into is not None:
                        into.append((time.perf_counter() - t0) * 1e3)

            batch(30, None)  # warm
            as_admin = {"Authorization": f"Bearer {admin}"}
            for rnd in range(args.rounds):
                for arm in ("none", "hanging") if rnd % 2 == 0 else ("hanging", "none"):
                    endpoint = None
                    if arm == "hanging":
                        created = client.post(
                            "/v1/webhooks/endpoints", headers=as_admin,
                            json={"url": receiver.url, "event_types": ["recommendation.issued"]},
                        )  # fmt: skip
                        created.raise_for_status()
                        endpoint = created.json()["id"]
                        batch(5, None)  # let the worker get stuck on the receiver first
                    batch(args.writes, latencies[arm])
                    if endpoint is not None:
                        client.delete(f"/v1/webhooks/endpoints/{endpoint}",
                                      headers=as_admin).raise_for_status()  # fmt: skip
                print(f"  {engine:8s} round {rnd}: receiver held {receiver.requests} tries",
                      flush=True)  # fmt: skip
            with app.state.sessionmaker() as session:
                outbox_rows = session.scalar(select(func.count()).select_from(WebhookDelivery))
    finally:
        receiver.close()
    results = []
    for arm, values in latencies.items():
        results.append({
            "engine": engine, "arm": arm, "writes": len(values),
            "p50_ms": statistics.median(values), "p99_ms": quantile(values, 0.99),
            "max_ms": max(values), "receiver_tries_held": receiver.requests,
            "outbox_rows_left": outbox_rows,
        })  # fmt: skip
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--writes", type=int, default=100, help="timed writes per arm and round")
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--subjects", type=int, default=16)
    parser.add_argument("--engines", nargs="+", default=["sqlite", "postgres"])
    parser.add_argument("--postgres", default=DEFAULT_POSTGRES, help="admin URL")
    args = parser.parse_args()
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for engine in args.engines:
            if engine == "sqlite":
                results += run_engine(engine, f"sqlite:///{Path(tmp) / 'bench.db'}", args)
                continue
            url = postgres_database(args.postgres)
            if url is None:
                continue
            try:
                results += run_engine(engine, url, args)
            finally:
                drop_database(args.postgres, url)
    rows = [(r["engine"], r["arm"], r["writes"], r["p50_ms"], r["p99_ms"], r["max_ms"])
            for r in results]  # fmt: skip
    print(table(["engine", "arm", "writes", "p50 ms", "p99 ms", "max ms"], rows))
    path = write_json("webhooks", {"timeout_s": TIMEOUT_S, "args": vars(args), "results": results})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
