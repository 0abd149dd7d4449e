"""HTTP: the recommendation path (PUT a day, the response carries the next recommendation)
against a plain write of the same row, loaded by wrk, on SQLite and PostgreSQL.

    python bench/http_load.py [--duration 5] [--connections 16 64] [--engines sqlite postgres]
                              [--workers 2] [--subjects 64] [--history-days 60] [--rounds 6]

Needs ``wrk`` on the PATH (Debian: ``apt-get install -y wrk``; without it the bench says so and
exits 0) and, for PostgreSQL, a server reachable as ``--postgres`` (default
``postgresql+psycopg://postgres@127.0.0.1:5432/postgres``): the bench creates a fresh database
there and drops it at the end; if the server is unreachable that engine is skipped with a
message. It installs nothing.

The server is the product app under uvicorn (``--workers`` processes, access log off, log level
``$BENCH_SERVER_LOG_LEVEL`` or warning, the connection age limit ``bodycomp serve`` sets; its
log is kept when not empty) with one bench-only route mounted by :func:`create_bench_app` and
nowhere else: ``PUT /bench/subjects/{id}/days/{day}`` stores the day exactly as the product's
``PUT`` does (same route class, auth, subject lock, validation, merge, jump check, audit row,
one commit) but skips the re-estimation and the recommendation. Each wrk request picks one of
``--subjects`` subjects at random (each with ``--history-days`` logged days) and rewrites its
latest day with a new random weight, so every recommendation-path request re-runs the observer
and issues a new recommendation. The two endpoints run alternately, ``--rounds`` times, at each connection count;
the order turns each round (plain first, then the recommendation first), and a round's ratio
compares its two runs. The machine's speed drifts by a third within a minute, so the table gives
the median of the rounds' ratios and of the recommendation runs' p99 (the JSON keeps every run,
and the worst p99 beside the median). A run whose connections fell lopsided between the workers
(``MAX_BUSIEST_SHARE``) is discarded, kept in the JSON, and run again. Each run also records the
server's CPU per request (both workers, all threads, from ``/proc``; and their event loops
alone), on PostgreSQL the CPU of the database server per request (all of its processes on this
machine), how wrk's connections were split across the workers, and the workers' garbage
collections (``collections``: the full ones in the run, the longest, and the younger
generations' time per request; decision 0011).
Writes ``bench/results/http.json``.

Named ``http_load`` rather than ``http``: a script's folder comes first on ``sys.path``, and a
``bench/http.py`` would shadow the standard library's ``http`` package for every bench.
Targets: recommendation throughput >= 0.8x plain write; p99 <= 100 ms at 16 connections; 0 errors.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from datetime import date, timedelta
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import RESULTS, table, write_json
from fastapi import APIRouter, FastAPI
from fastapi.responses import Response
from sqlalchemy.orm import Session

from app.cli import connection_max_age
from app.db import repository
from app.db.models import Principal, Subject
from app.db.session import reads_before_writing, start_writing
from app.deps import (
    PrincipalDep,
    SessionDep,
    SessionRoute,
    SubjectDep,
    model_response,
    writes_after_reading,
)
from app.main import create_app
from app.schemas.common import IsoDate
from app.schemas.day import DayPut, DayRead
from app.services import logs
from app.settings import Settings

BENCH = Path(__file__).resolve().parent
TARGET_RATIO = 0.8
TARGET_P99_MS = 100.0
# uvicorn's workers share one listening socket, and how wrk's connections fall between them is
# a draw (16/0 was seen, and halves a PostgreSQL round's throughput; decision 0009). A run
# whose busiest worker held more than this share of the connections on average (13/3 or worse
# at 16) is kept in the JSON as discarded and run again, up to REDRAWS times.
MAX_BUSIEST_SHARE = 0.75
REDRAWS = 3
DEFAULT_POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"

plain = APIRouter(prefix="/bench/subjects/{subject_id}/days", route_class=SessionRoute)


@plain.put("/{day}", response_model=DayRead)
@writes_after_reading
def plain_write(
    day: IsoDate, payload: DayPut, subject: SubjectDep, principal: PrincipalDep, session: SessionDep
) -> Response:
    """Bench only: the product's day upsert without re-estimation or recommendation; on SQLite
    prepared from a read and stored holding the write slot if the subject is unchanged, as the
    product's (``logs.put_day``, decision 0013)."""
    if reads_before_writing(session):
        seen = subject.revision  # read in this read transaction (``deps``)
        ahead = _plain_values(session, subject, day, payload)
        start_writing(session)
        if repository.claim_revision(session, subject, seen):
            return _store_plain(session, principal, subject, day, ahead)
    logs._lock(session, subject)
    return _store_plain(
        session, principal, subject, day, _plain_values(session, subject, day, payload)
    )


def _plain_values(session: Session, subject: Subject, day: date, payload: DayPut) -> dict[str, Any]:
    """The product's checks and merge of a day write: the merged values."""
    logs.check_date(subject, day, ["path", "date"])
    window = repository.day_window_rows(
        session, subject.id, day - timedelta(days=1), day + timedelta(days=1)
    )  # the product's read of the day window, without the replay's start rows beside it
    rows = {row.date: row for row in window}
    days = {d: logs._values(row) for d, row in rows.items()}
    days[day] = logs._merge(days.get(day, logs._values(None)), payload)
    logs._check_jumps(subject, days, {day: ["body"]})
    return days[day]


def _store_plain(
    session: Session, principal: Principal, subject: Subject, day: date, values: dict[str, Any]
) -> Response:
    row = repository.store_day_log(session, subject.id, day, values)  # as the product's PUT
    repository.add_audit(session, principal.id, "day.put", subject.id, {"date": day.isoformat()})
    session.commit()
    # built after the commit and serialised as the product's PUT builds and serialises its answer
    return model_response(DayRead.model_validate(row))


def create_bench_app(settings: Settings | None = None) -> FastAPI:
    """The product app plus the bench-only plain-write route (uvicorn factory); with
    ``$BENCH_GC_DIR`` set, each worker also records its garbage collections there."""
    app = create_app(settings)
    app.include_router(plain)
    if folder := os.environ.get("BENCH_GC_DIR"):
        record_collections(Path(folder))
    return app


def record_collections(folder: Path) -> None:
    """Time this process's garbage collections (``gc.callbacks``) and rewrite
    ``folder/gc-PID.json`` twice a second: per generation the count and the seconds so far, and
    each full collection as [wall-clock time, seconds]."""
    import gc
    import threading

    counts, seconds, full = [0, 0, 0], [0.0, 0.0, 0.0], []
    started = [0.0]

    def timed(phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            started[0] = time.perf_counter()
            return
        took, generation = time.perf_counter() - started[0], info["generation"]
        counts[generation] += 1
        seconds[generation] += took
        if generation == 2:
            full.append([time.time(), took])

    def write() -> None:
        path = folder / f"gc-{os.getpid()}.json"
        while True:
            time.sleep(0.5)
            doc = {"counts": counts, "seconds": seconds, "full": full}
            path.with_suffix(".tmp").write_text(json.dumps(doc))
            path.with_suffix(".tmp").replace(path)

    folder.mkdir(parents=True, exist_ok=True)
    gc.callbacks.append(timed)
    threading.Thread(target=write, name="bench-gc", daemon=True).start()


def gc_totals(folder: Path) -> dict[str, Any]:
    """Every worker's collection record (``record_collections``), summed; full collections as
    a list of [time, seconds]."""
    total: dict[str, Any] = {"counts": [0, 0, 0], "seconds": [0.0, 0.0, 0.0], "full": []}
    for path in folder.glob("gc-*.json"):
        doc = json.loads(path.read_text())
        for key in ("counts", "seconds"):
            total[key] = [a + b for a, b in zip(total[key], doc[key], strict=True)]
        total["full"] += doc["full"]
    return total


LUA = r"""
local ids = {%(ids)s}
local day = "%(day)s"
local prefix = "%(prefix)s"
local token = "%(token)s"
local trend = %(trend)f
wrk.method = "PUT"
wrk.headers["Content-Type"] = "application/json"
wrk.headers["Authorization"] = "Bearer " .. token
request = function()
  local id = ids[math.random(#ids)]
  local w = trend + (math.random() - 0.5) * 0.4
  local body = string.format('{"weight_kg": %%.3f, "energy_intake_kcal": 3000, "activity_delta": 5}', w)
  return wrk.format(nil, prefix .. id .. "/days/" .. day, nil, body)
end
done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format('JSON:{"requests": %%d, "duration_us": %%d, "connect": %%d, "read": %%d, ' ..
    '"write": %%d, "status": %%d, "timeout": %%d, "p50_us": %%d, "p90_us": %%d, "p99_us": %%d, ' ..
    '"max_us": %%d}\n', summary.requests, summary.duration, e.connect, e.read, e.write, e.status,
    e.timeout, latency:percentile(50), latency:percentile(90), latency:percentile(99), latency.max))
end
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_port(port: int, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"the server did not open port {port}")


def call(port: int, method: str, path: str, token: str, body: Any) -> Any:
    import http.client

    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    conn.request(method, path, json.dumps(body), {"Content-Type": "application/json",
                                                   "Authorization": f"Bearer {token}"})  # fmt: skip
    resp = conn.getresponse()
    data = resp.read()
    conn.close()
    if resp.status >= 300:
        raise RuntimeError(f"{method} {path}: {resp.status} {data[:300]!r}")
    return json.loads(data)


def subject_payload(base: date) -> dict[str, Any]:
    """A bench subject with its baseline on ``base``: 100 kg, steered to 70 kg in 500 days (so
    most days saturate the allocator's bounds)."""
    return {
        "external_id": f"bench-{uuid.uuid4().hex[:8]}", "sex": "male", "birth_date": "1980-03-14",
        "height_cm": 180.0,
        "baseline": {"date": base.isoformat(), "weight_kg": 100.0, "fat_mass_kg": 30.0,
                     "lean_mass_kg": 45.0, "ecf_kg": 25.0, "energy_intake_kcal": 3500.0,
                     "activity_delta": 0.0},
        "plan": {"output": "body_mass", "controller": "allocation_fl", "target_kg": 70.0,
                 "target_date": (base + timedelta(days=500)).isoformat()},
    }  # fmt: skip


def logged_days(base: date, i: int, history: int) -> list[dict[str, Any]]:
    """Subject ``i``'s ``history`` logged days from ``base``: a slow loss with a little scatter."""
    return [{"date": (base + timedelta(days=k)).isoformat(), "weight_kg": 100.0 - 0.05 * k + 0.1 * ((i + k) % 3),
             "energy_intake_kcal": 3000.0, "activity_delta": 5.0} for k in range(history)]  # fmt: skip


def subjects(port: int, token: str, n: int, history: int) -> tuple[list[str], str, float]:
    base = date.today() - timedelta(days=history)
    ids = []
    for i in range(n):
        sid = call(port, "POST", "/v1/subjects", token, subject_payload(base))["id"]
        call(
            port, "POST", f"/v1/subjects/{sid}/days", token, {"days": logged_days(base, i, history)}
        )
        ids.append(sid)
    last = base + timedelta(days=history - 1)
    return ids, last.isoformat(), 100.0 - 0.05 * (history - 1)


def wrk(port: int, script: Path, connections: int, duration: int, server: int | None = None
        ) -> dict[str, Any]:  # fmt: skip
    """One wrk run; with ``server`` (the uvicorn supervisor's pid) it also records how wrk's
    connections were split across the workers, once a second from the first second on."""
    proc = subprocess.Popen(
        ["wrk", "-t1", f"-c{connections}", f"-d{duration}s", "--timeout", "10s", "-s", str(script),
         f"http://127.0.0.1:{port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    splits: list[list[int]] = []  # one sample a second, from the first second on
    if server is not None:
        end = time.monotonic() + duration - 0.5
        while time.monotonic() + 1.0 < end and proc.poll() is None:
            time.sleep(1.0)
            splits.append(connection_split(server, port))
    out, err = proc.communicate(timeout=duration + 60)
    if proc.returncode:
        raise RuntimeError(f"wrk failed ({proc.returncode}): {err.strip()}")
    line = next(x for x in out.splitlines() if x.startswith("JSON:"))
    doc: dict[str, Any] = json.loads(line[5:])
    doc["rps"] = doc["requests"] / (doc["duration_us"] / 1e6)
    doc["errors"] = sum(doc[k] for k in ("connect", "read", "write", "status", "timeout"))
    if server is not None:
        doc["connections_per_worker"] = splits[0] if splits else []
        doc["connections_per_worker_samples"] = splits
        # the busiest worker's share of the connections, averaged over the samples
        shares = [max(x) / sum(x) for x in splits if x and sum(x)]
        doc["busiest_worker_share"] = sum(shares) / len(shares) if shares else None
    return doc


def _stat(path: str) -> tuple[str, list[str]] | None:
    """A ``/proc/.../stat`` file as (the command's name, the fields after it); None if gone.
    Fields (0-based): 1 the parent's pid, 11-12 user and system ticks, 13-14 those of the
    children it has reaped."""
    try:
        head, rest = Path(path).read_text().rsplit(")", 1)
    except OSError:
        return None
    return head.split("(", 1)[1], rest.split()


def _processes() -> dict[int, tuple[str, list[str]]]:
    """Every process's :func:`_stat`, by pid (Linux ``/proc``)."""
    found = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (stat := _stat(f"/proc/{entry}/stat")) is not None:
            found[int(entry)] = stat
    return found


def _children(pid: int) -> list[int]:
    return [p for p, (_, fields) in _processes().items() if int(fields[1]) == pid]


def connection_split(pid: int, port: int) -> list[int]:
    """The established connections to ``port`` that each worker of ``pid`` holds, largest
    first (Linux ``/proc``: the sockets of ``/proc/net/tcp`` matched to each worker's fds)."""
    established = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        if int(f[1].rsplit(":", 1)[1], 16) == port and f[3] == "01":
            established.add(f[9])
    counts = []
    for child in _children(pid):
        n = 0
        try:
            for fd in os.listdir(f"/proc/{child}/fd"):
                try:
                    target = os.readlink(f"/proc/{child}/fd/{fd}")
                except OSError:
                    continue
                if target.startswith("socket:[") and target[8:-1] in established:
                    n += 1
        except OSError:
            continue
        counts.append(n)
    return sorted(counts, reverse=True)


def server_cpu(pid: int) -> tuple[float, float]:
    """CPU seconds (user + system) so far of the uvicorn process ``pid`` and its workers: all
    their threads (the process's own count, which keeps the time of threads that have exited),
    and their main threads (the event loops) alone. Linux ``/proc``."""
    tick = os.sysconf("SC_CLK_TCK")

    def used(path: str) -> float:
        stat = _stat(path)
        return 0.0 if stat is None else (int(stat[1][11]) + int(stat[1][12])) / tick

    total = loops = 0.0
    for p in [pid, *_children(pid)]:
        total += used(f"/proc/{p}/stat")
        loops += used(f"/proc/{p}/task/{p}/stat")
    return total, loops


def database_cpu(url: str) -> float | None:
    """CPU seconds so far of the PostgreSQL server on this machine: every ``postgres`` process
    (backends, writers, checkpointer) plus, through the postmaster's count of its reaped
    children, the backends that have exited; None for SQLite (its work is in the workers' own
    CPU) or when ``/proc`` shows no server. The whole server: run nothing else against it."""
    if not url.startswith("postgresql"):
        return None
    stats = {p: fields for p, (name, fields) in _processes().items() if name == "postgres"}
    if not stats:
        return None
    total = 0
    for fields in stats.values():
        total += int(fields[11]) + int(fields[12])
        if int(fields[1]) not in stats:  # the postmaster: add its reaped children's time
            total += int(fields[13]) + int(fields[14])
    return total / os.sysconf("SC_CLK_TCK")


def postgres_database(admin_url: str) -> tuple[str, str] | None:
    """Create a fresh database; returns (its SQLAlchemy URL, its name), or None if unreachable."""
    import psycopg

    plain_url = admin_url.replace("postgresql+psycopg://", "postgresql://")
    name = f"bodycomp_bench_{uuid.uuid4().hex[:10]}"
    try:
        with psycopg.connect(plain_url, autocommit=True, connect_timeout=5) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
    except psycopg.OperationalError as exc:
        print(f"PostgreSQL unreachable at {admin_url} ({exc}); skipping it")
        return None
    return admin_url.rsplit("/", 1)[0] + f"/{name}", name


def drop_database(admin_url: str, name: str) -> None:
    import psycopg

    plain_url = admin_url.replace("postgresql+psycopg://", "postgresql://")
    with psycopg.connect(plain_url, autocommit=True, connect_timeout=5) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def run_engine(engine: str, url: str, args: argparse.Namespace, tmp: Path) -> list[dict[str, Any]]:
    gc_dir = tmp / f"{engine}-gc"
    env = {**os.environ, "DATABASE_URL": url, "APP_LOG_LEVEL": "WARNING", "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "BENCH_GC_DIR": str(gc_dir)}  # fmt: skip
    bodycomp = Path(sys.executable).with_name("bodycomp")
    token = subprocess.run([str(bodycomp), "create-token", "--role", "clinician"], env=env, cwd=tmp,
                           check=True, capture_output=True, text=True).stdout.strip()  # fmt: skip
    port = free_port()
    age = connection_max_age(args.workers, None)  # as `bodycomp serve` sets it
    max_age = [] if age is None else ["--limit-connection-max-age", str(age)]
    server = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "http_load:create_bench_app", "--factory", "--app-dir",
         str(BENCH), "--host", "127.0.0.1", "--port", str(port), "--workers", str(args.workers),
         "--no-access-log", "--log-level", os.environ.get("BENCH_SERVER_LOG_LEVEL", "warning"),
         *max_age],
        env=env, cwd=tmp, stdout=subprocess.DEVNULL, stderr=open(tmp / f"{engine}.log", "w"),  # noqa: SIM115
    )  # fmt: skip
    results = []
    try:
        wait_port(port)
        ids, day, trend = subjects(port, token, args.subjects, args.history_days)
        scripts = {}
        for name, prefix in (
            ("plain_write", "/bench/subjects/"),
            ("recommendation", "/v1/subjects/"),
        ):
            path = tmp / f"{engine}-{name}.lua"
            path.write_text(LUA % {"ids": ", ".join(f'"{i}"' for i in ids), "day": day,
                                   "prefix": prefix, "token": token, "trend": trend})  # fmt: skip
            scripts[name] = path
        for path in scripts.values():  # warm both workers and paths
            wrk(port, path, 4, 2)
        for conns in args.connections:
            for rnd in range(args.rounds):
                order = list(scripts.items())
                for name, path in order if rnd % 2 == 0 else order[::-1]:
                    for attempt in range(REDRAWS + 1):
                        cpu0, loop0 = server_cpu(server.pid)
                        db0 = database_cpu(url)
                        gc0, t0 = gc_totals(gc_dir), time.time()
                        r = wrk(port, path, conns, args.duration, server.pid)
                        cpu1, loop1 = server_cpu(server.pid)
                        db1 = database_cpu(url)
                        time.sleep(0.6)  # the workers' next record
                        gc1, t1 = gc_totals(gc_dir), time.time()
                        n = max(r["requests"], 1)
                        full = [took for at, took in gc1["full"] if t0 <= at <= t1]
                        young = sum(gc1["seconds"][:2]) - sum(gc0["seconds"][:2])
                        r["collections"] = {
                            "full": len(full), "full_longest_ms": max(full, default=0.0) * 1e3,
                            "full_ms": sum(full) * 1e3, "young_ms_per_request": young * 1e3 / n,
                            "counts": [b - a for a, b in zip(gc0["counts"], gc1["counts"], strict=True)],
                        }  # fmt: skip
                        r.update(engine=engine, endpoint=name, connections=conns, round=rnd,
                                 cpu_ms_per_request=(cpu1 - cpu0) * 1e3 / n,
                                 event_loop_cpu_ms_per_request=(loop1 - loop0) * 1e3 / n)  # fmt: skip
                        if db0 is not None and db1 is not None:
                            r["database_cpu_ms_per_request"] = (db1 - db0) * 1e3 / n
                        share = r.get("busiest_worker_share")
                        lopsided = share is not None and share > MAX_BUSIEST_SHARE
                        if lopsided and attempt < REDRAWS:
                            # the kernel's draw, not the code: kept in the JSON, run again
                            r["discarded"] = f"busiest worker held {share:.0%} of the connections"
                        results.append(r)
                        if "discarded" not in r:
                            break
                        print(f"  {engine:8s} c={conns:<3d} {name:15s} {r['rps']:7.1f} req/s  "
                              f"discarded: {r['discarded']}; running it again", flush=True)  # fmt: skip
                    db = r.get("database_cpu_ms_per_request")
                    print(
                        f"  {engine:8s} c={conns:<3d} {name:15s} {r['rps']:7.1f} req/s  "
                        f"p99 {r['p99_us'] / 1e3:7.1f} ms  CPU {r['cpu_ms_per_request']:5.2f} "
                        f"ms/req (event loops {r['event_loop_cpu_ms_per_request']:5.2f}"
                        + ("" if db is None else f"; database {db:5.2f}")
                        + f")  full GCs {r['collections']['full']}"
                        f" (longest {r['collections']['full_longest_ms']:.0f} ms)"
                        f"  conns/worker {'/'.join(map(str, r['connections_per_worker']))}"
                        f" (busiest {r['busiest_worker_share'] or float('nan'):.2f})  "
                        f"errors {r['errors']}",
                        flush=True,
                    )
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
        log = tmp / f"{engine}.log"
        if log.exists() and log.stat().st_size:  # the server's warnings and errors, if any
            RESULTS.mkdir(parents=True, exist_ok=True)
            shutil.copy(log, RESULTS / f"http-{engine}-server.log")
    return results


def summarise(
    results: list[dict[str, Any]], engines: list[str], connections: list[int], rounds: int
) -> tuple[list[tuple[Any, ...]], list[dict[str, Any]]]:
    """The table's rows and the JSON summary from the runs: ratios of adjacent rounds."""
    rows, summary = [], []
    for engine in engines:
        for conns in connections:
            runs = [r for r in results if r["engine"] == engine and r["connections"] == conns
                    and "discarded" not in r]  # fmt: skip
            if not runs:
                continue
            ratios = []
            for rnd in range(rounds):
                pair = {r["endpoint"]: r for r in runs if r["round"] == rnd}
                base = pair["plain_write"]["rps"]
                ratios.append(pair["recommendation"]["rps"] / base if base else float("nan"))
            rec = [r for r in runs if r["endpoint"] == "recommendation"]
            pw = [r for r in runs if r["endpoint"] == "plain_write"]
            ratio = statistics.median(ratios)
            p99 = statistics.median(r["p99_us"] for r in rec) / 1e3
            worst = max(r["p99_us"] for r in rec) / 1e3
            errors = sum(r["errors"] for r in runs)
            ok = ratio >= TARGET_RATIO and errors == 0 and (conns != 16 or p99 <= TARGET_P99_MS)
            cpu = [sum(r.get("cpu_ms_per_request", float("nan")) for r in rs) / len(rs)
                   for rs in (pw, rec)]  # fmt: skip
            rows.append((engine, conns, sum(r["rps"] for r in pw) / len(pw),
                         sum(r["rps"] for r in rec) / len(rec), ratio,
                         statistics.median(r["p99_us"] for r in pw) / 1e3, p99, worst, errors,
                         "yes" if ok else "NO",
                         cpu[0], cpu[1]))  # fmt: skip
            summary.append({"engine": engine, "connections": conns, "ratio": ratio,
                            "ratios_by_round": ratios, "recommendation_p99_ms": p99,
                            "recommendation_p99_ms_worst": worst,
                            "errors": errors, "meets_targets": ok})  # fmt: skip
    return rows, summary


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=int, default=5, help="seconds per wrk run")
    ap.add_argument("--connections", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--engines", nargs="+", default=["sqlite", "postgres"],
                    choices=["sqlite", "postgres"])  # fmt: skip
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--subjects", type=int, default=64)
    ap.add_argument("--history-days", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--postgres", default=os.environ.get("BENCH_POSTGRES_URL", DEFAULT_POSTGRES))
    ap.add_argument("--replot", action="store_true",
                    help="only redraw bench/results/http.png from bench/results/http.json")  # fmt: skip
    args = ap.parse_args()
    if args.replot:
        saved = json.loads((RESULTS / "http.json").read_text())
        cfg = saved["settings"]
        plot(summarise(saved["runs"], cfg["engines"], cfg["connections"], cfg["rounds"])[0])
        return 0
    if shutil.which("wrk") is None:
        print("wrk is not installed (Debian: apt-get install -y wrk); skipping the HTTP bench")
        return 0
    results: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bodycomp-http-") as tmp_name:
        tmp = Path(tmp_name)
        for engine in args.engines:
            if engine == "sqlite":
                results += run_engine(engine, f"sqlite:///{tmp}/bench.db", args, tmp)
                continue
            created = postgres_database(args.postgres)
            if created is None:
                continue
            url, name = created
            try:
                results += run_engine(engine, url, args, tmp)
            finally:
                drop_database(args.postgres, name)

    rows, summary = summarise(results, args.engines, args.connections, args.rounds)
    print(f"\n{args.workers} workers, wrk -t1, {args.duration} s a run, {args.rounds} rounds, "
          f"{args.subjects} subjects x {args.history_days} days")  # fmt: skip
    print(table(["engine", "conns", "plain req/s", "rec req/s", "rec/plain (median)",
                 "plain p99 ms (median)", "rec p99 ms (median)", "rec p99 ms (worst)", "errors", "targets", "plain CPU ms/req", "rec CPU ms/req"],
                rows))  # fmt: skip
    path = write_json("http", {"settings": vars(args), "summary": summary, "runs": results,
                               "targets": {"ratio": TARGET_RATIO, "p99_ms_at_16": TARGET_P99_MS}})  # fmt: skip
    print(f"wrote {path}")
    plot(rows)
    return 0


def plot(rows: list[tuple[Any, ...]]) -> None:
    """Throughput of both endpoints and the recommendation's p99 per engine and connection
    count, as bench/results/http.png (skipped without matplotlib, the ``plots`` extra)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no plot (pip install -e '.[plots]')")
        return
    labels = [f"{r[0]}\n{r[1]} conns" for r in rows]
    x = range(len(rows))
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.4))
    ax.bar([i - 0.2 for i in x], [r[2] for r in rows], 0.4, label="plain write")
    ax.bar([i + 0.2 for i in x], [r[3] for r in rows], 0.4, label="with recommendation")
    for i, r in enumerate(rows):
        ax.annotate(f"{r[4]:.2f}x", (i + 0.2, r[3]), ha="center", va="bottom", fontsize=8)
    ax.set_xticks(list(x), labels)
    ax.set_ylabel("requests / s")
    ax.set_title(f"throughput (target: recommendation >= {TARGET_RATIO}x plain)")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)
    ax2.bar([i - 0.2 for i in x], [r[5] for r in rows], 0.4, label="plain write")
    ax2.bar([i + 0.2 for i in x], [r[6] for r in rows], 0.4, label="with recommendation")
    ax2.axhline(TARGET_P99_MS, color="k", lw=0.8, ls="--", label="target at 16 conns")
    ax2.set_xticks(list(x), labels)
    ax2.set_ylabel("p99 latency, ms")
    ax2.set_yscale("log")
    ax2.set_title("p99 latency")
    ax2.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3)
    fig.tight_layout()
    out = RESULTS / "http.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    raise SystemExit(main())
