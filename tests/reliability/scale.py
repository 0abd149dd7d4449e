"""Replicas behind the load balancer, through the pooler: the documented deployment as processes
on this machine, one replica SIGKILLed during a write storm and restarted.

HAProxy (deploy/haproxy/haproxy.cfg) in front of three ``bodycomp serve`` replicas on free
loopback ports, which reach a fresh database on the PostgreSQL of BODYCOMP_TEST_POSTGRES_URL
through PgBouncer in transaction mode (deploy/pgbouncer, ``APP_DATABASE_POOLER=transaction``).
64 phone-like clients (crash.py's: single-day PUTs, three-day POST batches and DXA POSTs with
an Idempotency-Key) write through the proxy, retrying until acknowledged. One replica is
SIGKILLed mid-storm and restarted; then, with every replica stopped cleanly:

* every acknowledged write is found, no day or batch is partial, and the stored estimates
  equal a serial replay of the stored history (crash.py's checks);
* the clients saw no more errors (answers other than 200/201, failed connections) than
  requests were in flight at the kill: the proxy sends a PUT or a failed connection to another
  replica itself, and only a POST that the killed replica had received comes back as an error;
* every acknowledged POST sent once more is answered from its stored response
  (``Idempotent-Replayed``, the same body): a retried POST was done once.

Prints acknowledged, found, errors and the time to recover. Run: ``scripts/scale-test``.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
from sqlalchemy import text

from app.db.session import POOL_OVERFLOW, POOL_SIZE
from tests.reliability import harness
from tests.reliability.crash import (
    MAX_DAYS,
    REQUEST_TIMEOUT_S,
    RETRY_PAUSE_S,
    Check,
    Client,
    Request,
    Storm,
    check_database,
)
from tests.reliability.pooler import Pooler, pgbouncer_available
from tests.reliability.proxy import Proxy
from tests.reliability.workload import baseline_for, device_token, new_subject

REPLICAS = 3
CLIENTS = 64
POOL = 10  # PgBouncer's server connections: fewer than the replicas' client connections
ROTATION_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class Ack:
    status: int
    replayed: bool
    body: Any
    after_error: bool  # the client had an error answer for this request first


class ProxiedStorm(Storm):
    """crash.py's clients through one address (the proxy), counting what they see."""

    def __init__(self, base_url: str, clients: list[Client], baseline: Any) -> None:
        super().__init__([base_url], clients, baseline)
        self.seen_errors: list[tuple[float, str]] = []  # (when, what) of each error seen
        self.acks: dict[tuple[int, Request], Ack] = {}
        self.ack_times: dict[int, list[float]] = {c.index: [] for c in clients}

    def _deliver(self, http: httpx.Client, client: Client, request: Request) -> bool:
        failed = False
        while time.monotonic() < self.deadline:
            with self.lock:
                client.in_flight = request
                if request not in client.sent:
                    client.sent.append(request)
            try:
                response = self._send(http, client, request)
            except httpx.TransportError as exc:
                with self.lock:
                    self.seen_errors.append((time.monotonic(), type(exc).__name__))
                failed = True
                time.sleep(RETRY_PAUSE_S)
                continue
            with self.lock:
                client.in_flight = None
                status = response.status_code
                if status in (200, 201):
                    client.acked.append(request)
                    replayed = response.headers.get("Idempotent-Replayed") == "true"
                    self.acks[(client.index, request)] = Ack(
                        status, replayed, response.json(), failed
                    )
                    self.ack_times[client.index].append(time.monotonic())
                    return True
                in_flight = status == 409 and "request-in-flight" in response.text
                if status not in (502, 503, 504) and not in_flight:
                    client.errors.append(f"{request}: {status} {response.text[:300]}")
                    return False
                self.seen_errors.append((time.monotonic(), f"{status} {request.kind}"))
                client.retried += 1
                failed = True
            time.sleep(RETRY_PAUSE_S)
        return False

    def waiting(self) -> dict[int, Request]:
        """The requests in flight now, by client."""
        with self.lock:
            return {c.index: c.in_flight for c in self.clients if c.in_flight is not None}


@dataclass
class Figures:
    replicas: int
    clients: int
    killed: str = ""
    in_flight_at_kill: int = 0
    posts_in_flight_at_kill: int = 0
    errors: list[str] = field(default_factory=list)
    client_errors: list[str] = field(default_factory=list)
    check: Check | None = None
    found: int = 0
    clients_recovered_s: float = float("nan")
    replica_ready_s: float = float("nan")
    replica_in_rotation_s: float = float("nan")
    posts_acked: int = 0
    posts_after_error: int = 0
    posts_after_error_replayed: int = 0
    replay_mismatches: list[str] = field(default_factory=list)
    proxy_retries: dict[str, int] = field(default_factory=dict)
    client_connections: int = 0
    server_connections_max: int = 0
    secrets_logged: int = 0
    phases: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return (
            self.check is not None
            and self.check.ok
            and self.found == self.check.acked
            and not self.client_errors
            and len(self.errors) <= self.in_flight_at_kill
            and not self.replay_mismatches
            and self.posts_acked > 0
            and self.secrets_logged == 0
            and self.replica_in_rotation_s == self.replica_in_rotation_s  # not NaN
        )

    def report(self) -> str:
        check = self.check or Check("none")
        kinds: dict[str, int] = {}
        for error in self.errors:
            kinds[error] = kinds.get(error, 0) + 1
        retries = ", ".join(f"{m} {n}" for m, n in sorted(self.proxy_retries.items())) or "none"
        lines = [
            f"topology: HAProxy -> {self.replicas} x bodycomp serve (1 worker, pool "
            f"{POOL_SIZE}+{POOL_OVERFLOW}) -> PgBouncer (transaction mode, pool {POOL}) -> "
            f"PostgreSQL; {self.clients} clients",
            f"killed {self.killed} (SIGKILL) with {self.in_flight_at_kill} requests in flight "
            f"({self.posts_in_flight_at_kill} POSTs)",
            f"acknowledged {check.acked}, found {self.found}, lost {len(check.lost_acked)}, "
            f"partial days {len(check.partial_days)}, partial batches "
            f"{len(check.partial_batches)}, estimates unlike a serial replay "
            f"{len(check.estimate_problems)}",
            f"errors seen by clients {len(self.errors)} (allowed: {self.in_flight_at_kill}) "
            f"{dict(sorted(kinds.items()))}; unexpected answers {len(self.client_errors)}",
            f"requests the proxy sent again: {retries}",
            f"POSTs with an Idempotency-Key acknowledged {self.posts_acked}, after an error "
            f"{self.posts_after_error} ({self.posts_after_error_replayed} answered from the "
            f"stored response); sent once more, answered from the stored response with the "
            f"same body: {self.posts_acked - len(self.replay_mismatches)} of {self.posts_acked}",
            f"time to recover: every client acknowledged again {self.clients_recovered_s:.2f} s "
            f"after the kill; the replica ready again {self.replica_ready_s:.1f} s, serving "
            f"through the proxy {self.replica_in_rotation_s:.1f} s after the kill",
            f"connections: {self.client_connections} client connections at most to PgBouncer, "
            f"PostgreSQL connections of the database at most {self.server_connections_max}",
            f"log lines with a token secret {self.secrets_logged}; {self.seconds:.1f} s ("
            + ", ".join(f"{name} {s:.1f} s" for name, s in self.phases.items())
            + ")",
        ]
        lines += [f"  {p}" for p in (check.lost_acked + check.estimate_problems)[:10]]
        lines += [f"  client: {e}" for e in self.client_errors[:10]]
        lines += [f"  replay: {e}" for e in self.replay_mismatches[:10]]
        return "\n".join(lines)


def _api_lines(server: harness.Server) -> int:
    """Access-log lines of API requests (the proxy's health checks excluded)."""
    return sum(
        '"event": "request"' in line and '"path": "/v1/' in line
        for line in server.log_text().splitlines()
    )


def _proxy_retries(proxy: Proxy) -> dict[str, int]:
    """Requests the proxy sent more than once, by method (its log's ``retries``)."""
    found: dict[str, int] = {}
    for line in proxy.log_text().splitlines():
        if not line.startswith('{"event":"proxy"'):
            continue
        entry = json.loads(line)
        if entry["retries"].lstrip("+") not in ("", "0"):
            found[entry["method"]] = found.get(entry["method"], 0) + 1
    return found


class ConnectionWatch:
    """The database's PostgreSQL connections, sampled every 200 ms (the most seen)."""

    def __init__(self, db: Any, name: str) -> None:
        self.db, self.name, self.most = db, name, 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        query = text(
            "SELECT count(*) FROM pg_stat_activity "
            "WHERE datname = :name AND pid <> pg_backend_pid()"
        )
        with self.db.connect() as connection:
            while not self.stop.wait(0.2):
                count = connection.execute(query, {"name": self.name}).scalar_one()
                connection.rollback()
                self.most = max(self.most, int(count))

    def __enter__(self) -> ConnectionWatch:
        self.thread.start()
        return self

    def __exit__(self, *_: Any) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


def _replay_posts(base_url: str, storm: ProxiedStorm) -> list[str]:
    """Every acknowledged POST once more: answered from its stored response, the same body."""
    posts = [(key, ack) for key, ack in storm.acks.items() if key[1].kind != "put"]
    by_index = {c.index: c for c in storm.clients}

    def one(item: tuple[tuple[int, Request], Ack]) -> str | None:
        (index, request), ack = item
        with httpx.Client(base_url=base_url, timeout=REQUEST_TIMEOUT_S) as http:
            response = storm._send(http, by_index[index], request)
        replayed = response.headers.get("Idempotent-Replayed") == "true"
        if response.status_code != ack.status or not replayed or response.json() != ack.body:
            return f"client {index} {request}: {response.status_code}, replayed {replayed}"
        return None

    with ThreadPoolExecutor(max_workers=16) as pool:
        return [problem for problem in pool.map(one, posts) if problem]


def run(
    *,
    replicas: int = REPLICAS,
    clients: int = CLIENTS,
    before_kill_s: float = 8.0,
    after_restart_s: float = 8.0,
    seed: int = 17,
) -> Figures:
    rng = random.Random(seed)
    figures = Figures(replicas, clients)
    started = time.monotonic()
    baseline = baseline_for(MAX_DAYS)
    with tempfile.TemporaryDirectory(prefix="bc-scale-") as tmp:
        workdir = Path(tmp)
        with harness.fresh_database("postgres", workdir) as url, Pooler(workdir, POOL) as pooler:
            name = url.rsplit("/", 1)[-1].split("?", 1)[0]
            clinician = harness.create_token(url, workdir, "clinician", "dr-scale")
            settings = {"APP_DATABASE_POOLER": "transaction"}
            servers = [
                harness.Server(pooler.url(url), workdir, settings=settings) for _ in range(replicas)
            ]
            figures.client_connections = replicas * (POOL_SIZE + POOL_OVERFLOW)
            proxy = Proxy([s.port for s in servers], workdir)
            try:
                with ThreadPoolExecutor(max_workers=replicas) as pool:
                    list(pool.map(lambda s: s.start(), servers))
                proxy.start()
                figures.phases["start"] = time.monotonic() - started
                figures.errors, figures.client_errors = _storm(
                    rng, figures, servers, proxy, url, name, clinician, baseline, clients,
                    before_kill_s, after_restart_s,
                )  # fmt: skip
            finally:
                proxy.stop()
                for server in servers:
                    server.stop()
            figures.proxy_retries = _proxy_retries(proxy)
            figures.secrets_logged = sum(server.secrets_in_log() for server in servers)
    figures.seconds = time.monotonic() - started
    return figures


def _storm(
    rng: random.Random,
    figures: Figures,
    servers: list[harness.Server],
    proxy: Proxy,
    url: str,
    name: str,
    clinician: str,
    baseline: Any,
    clients: int,
    before_kill_s: float,
    after_restart_s: float,
) -> tuple[list[str], list[str]]:
    with httpx.Client(base_url=proxy.base_url, timeout=REQUEST_TIMEOUT_S) as setup:
        phones = []
        for i in range(clients):
            sid = new_subject(setup, clinician, baseline)
            token = device_token(setup, clinician, sid)
            phones.append(Client(i, sid, token, rng.randrange(1_000_000)))
    storm = ProxiedStorm(proxy.base_url, phones, baseline)
    with harness.direct_engine(url) as db, ConnectionWatch(db, name) as watch:
        storm_started = time.monotonic()
        storm.start()
        time.sleep(before_kill_s)
        victim = rng.randrange(len(servers))
        waiting = storm.waiting()
        figures.killed = f"replica {victim + 1} of {len(servers)}"
        figures.in_flight_at_kill = len(waiting)
        figures.posts_in_flight_at_kill = sum(r.kind != "put" for r in waiting.values())
        served_before = _api_lines(servers[victim])
        killed_at = time.monotonic()
        servers[victim].kill()
        servers[victim].start()
        figures.replica_ready_s = time.monotonic() - killed_at
        deadline = time.monotonic() + ROTATION_TIMEOUT_S
        while time.monotonic() < deadline:
            if _api_lines(servers[victim]) > served_before:
                figures.replica_in_rotation_s = time.monotonic() - killed_at
                break
            time.sleep(0.05)
        time.sleep(after_restart_s)
        storm.join()
        figures.phases["storm"] = time.monotonic() - storm_started
        checks_started = time.monotonic()
        # the first acknowledgment after the kill, of the client that waited longest for one
        figures.clients_recovered_s = max(
            min((t for t in times if t > killed_at), default=float("inf")) - killed_at
            for times in storm.ack_times.values()
        )
        acks = list(storm.acks.values())
        posts = [a for (_, r), a in storm.acks.items() if r.kind != "put"]
        figures.posts_acked = len(posts)
        figures.posts_after_error = sum(a.after_error for a in posts)
        figures.posts_after_error_replayed = sum(a.after_error and a.replayed for a in posts)
        assert len(acks) == sum(len(c.acked) for c in phones)
        figures.replay_mismatches = _replay_posts(proxy.base_url, storm)
        figures.server_connections_max = watch.most
        for server in servers:
            server.stop()
        db.dispose()
        check = check_database(
            "after a clean stop", db, phones, baseline, storm.acked(), storm.sent()
        )
        figures.check = check
        figures.found = check.acked - len(check.lost_acked)
        figures.phases["checks"] = time.monotonic() - checks_started
    return [what for _, what in storm.seen_errors], [e for c in phones for e in c.errors]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--replicas", type=int, default=REPLICAS, choices=(2, 3))
    parser.add_argument("--clients", type=int, default=CLIENTS)
    parser.add_argument("--before-kill", type=float, default=8.0, help="seconds of storm")
    parser.add_argument("--after-restart", type=float, default=8.0, help="seconds of storm")
    parser.add_argument("--seed", type=int, default=17)
    args = parser.parse_args(argv)
    if not pgbouncer_available():
        harness.say("scale-test: FAIL: pgbouncer is not installed (apt-get install pgbouncer)")
        return 1
    figures = run(
        replicas=args.replicas,
        clients=args.clients,
        before_kill_s=args.before_kill,
        after_restart_s=args.after_restart,
        seed=args.seed,
    )
    harness.say(figures.report())
    harness.say("scale-test: " + ("PASS" if figures.ok else "FAIL"))
    return 0 if figures.ok else 1


if __name__ == "__main__":
    sys.exit(main())
