"""64 concurrent clients against real servers: SQLite with one worker, PostgreSQL as two
separate one-worker servers on two ports (two hosts), the clients spread over them.

Three phases per engine, each started behind a barrier so the clients really overlap:

1. one subject: every day's weight, intake and activity are sent by *different* requests
   (single PUTs and small POST batches, shuffled over the clients), so a read-modify-write
   race would lose a field;
2. many subjects: the same over several subjects at once, with clinician and device tokens;
3. one DXA posted by every client with one Idempotency-Key: exactly one row.

Passes when no request fails (transport error, 5xx or an unexpected status), no field is
lost, the stored estimates equal a serial core replay of the sent logs, the DXA is stored
once, and the server logged no error. Run: ``scripts/concurrency [--engine sqlite|postgres]``.
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import date, timedelta
from pathlib import Path
from typing import Any

import httpx

from tests.reliability import harness
from tests.reliability.workload import (
    FIELDS,
    Verdict,
    baseline_for,
    day_values,
    device_token,
    judge,
    new_subject,
)

REQUEST_TIMEOUT_S = 120.0
PHASE_TIMEOUT_S = 600.0


@dataclass(frozen=True)
class Write:
    """One request: some days of one subject, one field each (PUT when a single day)."""

    subject: int
    field: str
    days: tuple[int, ...]


@dataclass
class Figures:
    engine: str
    clients: int
    requests: int = 0
    statuses: Counter[int] = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    verdicts: list[Verdict] = field(default_factory=list)
    dxa_statuses: Counter[str] = field(default_factory=Counter)
    dxa_rows: int = -1
    server_errors: list[str] = field(default_factory=list)
    secrets_logged: int = 0
    access_lines: int = 0  # reported, not judged: see the note in report()
    seconds: float = 0.0
    latencies_s: list[float] = field(default_factory=list)
    phases: list[str] = field(default_factory=list)

    @property
    def lost(self) -> int:
        return sum(len(v.lost_fields) for v in self.verdicts)

    @property
    def max_diff(self) -> float:
        return max((v.max_estimate_diff_kg for v in self.verdicts), default=0.0)

    @property
    def ok(self) -> bool:
        return (
            not self.failures
            and all(v.ok for v in self.verdicts)
            and self.dxa_rows == 1
            and not self.server_errors
            and self.secrets_logged == 0
        )

    def latency(self) -> str:
        if not self.latencies_s:
            return "n/a"
        ordered = sorted(self.latencies_s)
        p50, p99 = (
            ordered[len(ordered) // 2],
            ordered[min(len(ordered) - 1, len(ordered) * 99 // 100)],
        )
        return f"p50 {p50 * 1000:.0f} ms, p99 {p99 * 1000:.0f} ms, max {ordered[-1] * 1000:.0f} ms"

    def report(self) -> str:
        bad_verdicts = [v for v in self.verdicts if not v.ok]
        lines = [
            f"[{self.engine}] {self.clients} concurrent clients, {self.requests} requests in "
            f"{self.seconds:.1f} s: statuses {dict(sorted(self.statuses.items()))}, "
            f"errors {len(self.failures)}; latency {self.latency()}",
            f"[{self.engine}] phases: {'; '.join(self.phases)}",
            f"[{self.engine}] subjects checked {len(self.verdicts)}, lost fields {self.lost}, "
            f"max |stored - serial replay| {self.max_diff:.3g} kg, "
            f"subjects off {len(bad_verdicts)}",
            f"[{self.engine}] same DXA x {sum(self.dxa_statuses.values())} with one "
            f"Idempotency-Key: {dict(self.dxa_statuses)} -> rows stored {self.dxa_rows}",
            f"[{self.engine}] server error lines {len(self.server_errors)}, "
            f"log lines with a token secret {self.secrets_logged}, structured access-log lines "
            f"{self.access_lines} (0 while `bodycomp serve` configures logging in the "
            "supervisor only)",
        ]
        lines += [f"  failure: {f}" for f in self.failures[:10]]
        lines += [f"  subject {v.subject_id}: {v}" for v in bad_verdicts[:5]]
        lines += [f"  server: {line}" for line in self.server_errors[:10]]
        return "\n".join(lines)


def plan_writes(subjects: int, days: int, rng: random.Random) -> list[Write]:
    """Each field of each day sent once, in groups of 1-3 days (1 -> PUT, more -> POST)."""
    writes = []
    for s in range(subjects):
        for name in FIELDS:
            order = list(range(days))
            rng.shuffle(order)
            while order:
                size = min(len(order), rng.choice((1, 1, 1, 2, 3)))
                group, order = order[:size], order[size:]
                writes.append(Write(s, name, tuple(sorted(group))))
    rng.shuffle(writes)
    return writes


def _send(
    client: httpx.Client, token: str, subject_id: str, baseline: date, write: Write, seed: int
) -> httpx.Response:
    def iso(day: int) -> str:
        return (baseline + timedelta(days=day)).isoformat()

    headers = harness.bearer(token)
    if len(write.days) == 1:
        day = write.days[0]
        body = {write.field: day_values(seed, day)[write.field]}
        return client.put(f"/v1/subjects/{subject_id}/days/{iso(day)}", json=body, headers=headers)
    items = [{"date": iso(d), write.field: day_values(seed, d)[write.field]} for d in write.days]
    return client.post(f"/v1/subjects/{subject_id}/days", json={"days": items}, headers=headers)


def _run_clients(
    clients: int,
    work: list[Any],
    act: Callable[[httpx.Client, Any], str | None],
    base_urls: list[str],
) -> list[str]:
    """``clients`` threads, each with its own connection to one of ``base_urls`` (in turn),
    share ``work`` after a barrier.

    ``act`` returns None for a good response, else a description of the failure.
    """
    queue = list(reversed(work))
    lock = threading.Lock()
    barrier = threading.Barrier(clients)
    failures: list[str] = []
    deadline = time.monotonic() + PHASE_TIMEOUT_S

    def worker(i: int) -> None:
        base_url = base_urls[i % len(base_urls)]
        with httpx.Client(base_url=base_url, timeout=REQUEST_TIMEOUT_S) as client:
            barrier.wait(timeout=60)
            while time.monotonic() < deadline:
                with lock:
                    if not queue:
                        return
                    item = queue.pop()
                try:
                    problem = act(client, item)
                except httpx.HTTPError as exc:
                    problem = f"{type(exc).__name__}: {exc}"
                if problem is not None:
                    with lock:
                        failures.append(problem)

    with ThreadPoolExecutor(max_workers=clients) as pool:
        for future in [pool.submit(worker, i) for i in range(clients)]:
            future.result()
    with lock:
        if queue:
            failures.append(f"{len(queue)} requests not sent within {PHASE_TIMEOUT_S:g} s")
    return failures


def day_phase(
    figures: Figures,
    server: harness.Deployment,
    clinician: str,
    subjects: int,
    days: int,
    rng: random.Random,
    devices: bool,
) -> None:
    """Concurrent field-by-field writes over ``subjects`` subjects, then the judgement."""
    baseline = baseline_for(days)
    with httpx.Client(base_url=server.base_url, timeout=REQUEST_TIMEOUT_S) as setup:
        ids = [new_subject(setup, clinician, baseline) for _ in range(subjects)]
        tokens = [
            [clinician] + ([device_token(setup, clinician, i)] if devices else []) for i in ids
        ]
    seeds = [rng.randrange(1_000_000) for _ in ids]
    writes = plan_writes(subjects, days, rng)
    figures.phases.append(f"{subjects} subject(s) x {days} days: {len(writes)} writes")
    if len(writes) < figures.clients:
        figures.failures.append(f"only {len(writes)} writes for {figures.clients} clients")
    lock = threading.Lock()

    def act(client: httpx.Client, write: Write) -> str | None:
        token = random.choice(tokens[write.subject])
        started = time.monotonic()
        response = _send(client, token, ids[write.subject], baseline, write, seeds[write.subject])
        with lock:
            figures.latencies_s.append(time.monotonic() - started)
            figures.requests += 1
            figures.statuses[response.status_code] += 1
        if response.status_code != 200:
            return f"{response.request.method} {write}: {response.status_code} {response.text}"
        return None

    figures.failures += _run_clients(figures.clients, writes, act, server.base_urls)
    with (
        httpx.Client(base_url=server.base_url, timeout=REQUEST_TIMEOUT_S) as reader,
        harness.direct_engine(server.database_url) as engine,
    ):
        for subject_id, seed in zip(ids, seeds, strict=True):
            sent = {d: day_values(seed, d) for d in range(days)}
            figures.verdicts.append(judge(reader, clinician, subject_id, baseline, sent, engine))


def dxa_phase(figures: Figures, server: harness.Deployment, clinician: str) -> None:
    """Every client posts the same DXA with the same key at once: one row, no failure."""
    baseline = baseline_for(10)
    with httpx.Client(base_url=server.base_url, timeout=REQUEST_TIMEOUT_S) as setup:
        subject_id = new_subject(setup, clinician, baseline)
    body = {
        "date": (baseline + timedelta(days=3)).isoformat(),
        "method": "dxa",
        "fat_mass_kg": 29.4,
    }
    headers = {**harness.bearer(clinician), "Idempotency-Key": "dxa-concurrency-1"}
    url = f"/v1/subjects/{subject_id}/measurements"
    ids: set[str] = set()
    lock = threading.Lock()

    def act(client: httpx.Client, _: int) -> str | None:
        started = time.monotonic()
        response = client.post(url, json=body, headers=headers)
        with lock:
            figures.latencies_s.append(time.monotonic() - started)
        kind = str(response.status_code)
        if response.status_code == 201:
            kind += " replayed" if response.headers.get("idempotent-replayed") else " created"
            with lock:
                ids.add(response.json()["id"])
        elif response.status_code == 409:
            kind += " " + response.json().get("type", "")
        with lock:
            figures.requests += 1
            figures.dxa_statuses[kind] += 1
        if kind == "201 created" or kind == "201 replayed":
            return None
        if kind == "409 /problems/request-in-flight":
            return None  # a documented answer to a retry that overlaps the first request
        return f"DXA: {response.status_code} {response.text}"

    figures.failures += _run_clients(
        figures.clients, list(range(figures.clients)), act, server.base_urls
    )
    with httpx.Client(base_url=server.base_url, timeout=REQUEST_TIMEOUT_S) as reader:
        rows = reader.get(url, headers=harness.bearer(clinician))
        rows.raise_for_status()
        figures.dxa_rows = rows.json()["total"]
    if len(ids) > 1:
        figures.failures.append(f"DXA: {len(ids)} different ids answered")
    if figures.dxa_statuses["201 created"] != 1:
        figures.failures.append(f"DXA: {figures.dxa_statuses['201 created']} requests created it")


def run_engine(
    engine: str,
    *,
    clients: int = 64,
    days: int = 40,
    subjects: int = 16,
    subject_days: int = 10,
    seed: int = 7,
    workdir: Path | None = None,
) -> Figures:
    """All three phases on a fresh database of ``engine`` behind its deployment."""
    rng = random.Random(seed)
    figures = Figures(engine, clients)
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix=f"bc-conc-{engine}-", dir=workdir) as tmp:
        directory = Path(tmp)
        with harness.fresh_database(engine, directory) as url:
            clinician = harness.create_token(url, directory, "clinician", "dr-load")
            with harness.Deployment(url, directory) as server:
                figures.phases.append(server.describe())
                day_phase(figures, server, clinician, 1, days, rng, devices=False)
                day_phase(figures, server, clinician, subjects, subject_days, rng, devices=True)
                dxa_phase(figures, server, clinician)
            figures.server_errors = server.server_errors()
            figures.secrets_logged = server.secrets_in_log()
            figures.access_lines = server.access_lines()
    figures.seconds = time.monotonic() - started
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=("sqlite", "postgres", "all"), default="all")
    parser.add_argument("--clients", type=int, default=64)
    parser.add_argument("--days", type=int, default=40, help="days of the one-subject phase")
    parser.add_argument("--subjects", type=int, default=16)
    parser.add_argument("--subject-days", type=int, default=10)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args(argv)
    engines = ("sqlite", "postgres") if args.engine == "all" else (args.engine,)
    ok = True
    for engine in engines:
        figures = run_engine(
            engine,
            clients=args.clients,
            days=args.days,
            subjects=args.subjects,
            subject_days=args.subject_days,
            seed=args.seed,
        )
        harness.say(figures.report())
        ok = ok and figures.ok
    harness.say("concurrency: " + ("PASS" if ok else "FAIL"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
