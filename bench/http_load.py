"""HTTP: the product's day ``PUT`` (re-estimate and recommendation in the answer) against the
floor (``bench/floor_app.py``), served side by side, loaded alternately by wrk; then the
product at a constant offered rate of half the floor's throughput.

    python bench/http_load.py [--duration 10] [--rounds 3] [--connections 16 64]
                              [--engines sqlite postgres] [--subjects 64] [--postgres URL]

As deployed (decision 0018): SQLite with one worker, PostgreSQL with two. Each server gets its
own ``--subjects`` subjects (30 logged days each); every wrk connection logs consecutive
mornings of randomly chosen ones, carrying on from the latest logged day, so each product write
replays one morning and issues a new recommendation. Rounds alternate the two apps and turn the
order each round; a round's ratio compares its two runs, and the table gives the median of the
rounds. The constant-rate run (``constant_rate``, an open-loop loader in this script: latency
counts from when a request was due, so a stall is not hidden) offers the product and then the
floor (alternately, ``--rounds`` times) half the floor's median throughput at 16 connections;
the disk's fsync time is measured beside it, since each SQLite commit waits for one. Needs ``wrk`` (``apt-get install -y wrk``; without
it the bench says so and exits 0); an unreachable PostgreSQL skips that engine. Writes
``bench/results/http.json`` and ``bench/results/http.png``.

Named ``http_load`` rather than ``http``: a script's folder comes first on ``sys.path``.
"""

from __future__ import annotations

import argparse
import asyncio
import calendar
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

import httpx
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, table, write_json

from app.db.migrations import upgrade_head

BENCH = Path(__file__).resolve().parent
DEFAULT_POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
WORKERS = {"sqlite": 1, "postgres": 2}
HISTORY_DAYS = 30
BASELINE_AGO_DAYS = 3000
TARGET_RATIO, TARGET_P99_RATIO, TARGET_CONSTANT_P99_MS = 0.7, 1.5, 50.0
LUA = """
local ids = {%(ids)s}
local next_day = {%(days)s}
local base = %(base)d
local headers = {["Authorization"] = "Bearer %(token)s", ["Content-Type"] = "application/json"}
request = function()
  local i = math.random(#ids)
  local k = next_day[i]
  next_day[i] = k + 1
  local body = string.format('{"weight_kg": %%.2f, "energy_intake_kcal": 2900, "activity_delta": 4}',
                             95 + math.random() * 0.4)
  return wrk.format("PUT", "%(prefix)s" .. ids[i] .. "/days/" .. os.date("!%%Y-%%m-%%d", base + k * 86400),
                    headers, body)
end
done = function(summary, latency, requests)
  local e = summary.errors
  io.write(string.format('BENCH {"requests": %%d, "seconds": %%f, "p50_us": %%d, "p99_us": %%d, ' ..
    '"errors": %%d, "non_2xx": %%d}\\n', summary.requests, summary.duration / 1e6,
    latency:percentile(50), latency:percentile(99),
    e.connect + e.read + e.write + e.timeout, e.status))
end
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_ready(port: int, path: str, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}{path}", timeout=2).status_code < 500:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"nothing answered on port {port} within {timeout:g} s")


def seed(port: int, token: str, n: int) -> tuple[list[str], date]:
    """``n`` subjects of the product with HISTORY_DAYS logged days each; their baseline."""
    headers = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=headers, timeout=60) as c:
        return seed_with(c, n)


def seed_with(c: httpx.Client, n: int) -> tuple[list[str], date]:
    """:func:`seed` through ``c`` (authenticated as a clinician)."""
    base = date.today() - timedelta(days=BASELINE_AGO_DAYS)
    ids = []
    for i in range(n):
        payload = {
            "external_id": f"bench-{uuid.uuid4().hex[:10]}",
            "sex": "male",
            "baseline": {"date": base.isoformat(), "weight_kg": 100.0, "fat_mass_kg": 30.0,
                         "lean_mass_kg": 45.0, "ecf_kg": 25.0, "energy_intake_kcal": 3500.0,
                         "activity_delta": 0.0},
            "plan": {"output": "body_mass", "controller": "allocation_fl", "target_kg": 80.0,
                     "target_date": (date.today() + timedelta(days=400)).isoformat()},
        }  # fmt: skip
        r = c.post("/v1/subjects", json=payload)
        r.raise_for_status()
        sid = r.json()["id"]
        days = [{"date": (base + timedelta(days=d)).isoformat(),
                 "weight_kg": round(100 - 0.05 * d + 0.1 * ((i + d) % 3), 2),
                 "energy_intake_kcal": 3000, "activity_delta": 4} for d in range(HISTORY_DAYS)]  # fmt: skip
        c.post(f"/v1/subjects/{sid}/days", json={"days": days}).raise_for_status()
        ids.append(sid)
    return ids, base


def next_days(url: str, ids: list[str], base: date) -> list[int]:
    """Each subject's next morning to log (the day after its latest logged one)."""
    engine = create_engine(url)
    try:
        with engine.connect() as c:
            rows = c.execute(text("SELECT subject_id, max(date) FROM day_logs GROUP BY subject_id"))
            latest = {str(uuid.UUID(str(s))): d for s, d in rows}
    finally:
        engine.dispose()
    out = []
    for sid in ids:
        d = latest[sid]
        d = date.fromisoformat(d) if isinstance(d, str) else d
        out.append((d - base).days + 1)
    return out


def wrk(port: int, script: Path, connections: int, duration: int) -> dict[str, Any]:
    out = subprocess.run(
        ["wrk", "-t1", f"-c{connections}", f"-d{duration}s", "--timeout", "10s", "-s",
         str(script), f"http://127.0.0.1:{port}"],
        capture_output=True, text=True, check=True, timeout=duration + 60,
    ).stdout  # fmt: skip
    line = next(x for x in out.splitlines() if x.startswith("BENCH "))
    r: dict[str, Any] = json.loads(line[6:])
    r["rps"] = r["requests"] / r["seconds"]
    return r


async def _constant_rate(
    port: int, requests: list[bytes], rate: float, connections: int
) -> dict[str, Any]:
    """Open loop: request i is due at i / rate; latency runs from when it was due to the end
    of its response (HTTP/1.1 keep-alive over ``connections`` sockets)."""
    free: asyncio.Queue[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = asyncio.Queue()
    for _ in range(connections):
        free.put_nowait(await asyncio.open_connection("127.0.0.1", port))
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    start = time.perf_counter() + 0.05

    async def one(i: int, raw: bytes) -> None:
        due = start + i / rate
        await asyncio.sleep(max(0.0, due - time.perf_counter()))
        reader, writer = await free.get()
        writer.write(raw)
        head = await reader.readuntil(b"\r\n\r\n")
        status = int(head.split(b" ", 2)[1])
        length = next(int(h.split(b":", 1)[1]) for h in head.split(b"\r\n")
                      if h.lower().startswith(b"content-length:"))  # fmt: skip
        await reader.readexactly(length)
        latencies.append(time.perf_counter() - due)
        statuses[status] = statuses.get(status, 0) + 1
        free.put_nowait((reader, writer))

    await asyncio.gather(*(one(i, raw) for i, raw in enumerate(requests)))
    while not free.empty():
        free.get_nowait()[1].close()
    latencies.sort()
    return {"rate": rate, "requests": len(latencies), "statuses": statuses,
            "p50_ms": latencies[len(latencies) // 2] * 1e3,
            "p99_ms": latencies[int(len(latencies) * 0.99)] * 1e3,
            "max_ms": latencies[-1] * 1e3}  # fmt: skip


def constant_rate(
    port: int,
    token: str,
    prefix: str,
    ids: list[str],
    days: list[int],
    base: date,
    rate: float,
    seconds: int,
) -> dict[str, Any]:
    raws = []
    n = int(rate * seconds)
    for i in range(n):
        k = i % len(ids)
        day = (base + timedelta(days=days[k] + i // len(ids))).isoformat()
        body = json.dumps({"weight_kg": 95.2, "energy_intake_kcal": 2900, "activity_delta": 4})
        raws.append(
            (f"PUT {prefix}{ids[k]}/days/{day} HTTP/1.1\r\nHost: 127.0.0.1\r\n"
             f"Authorization: Bearer {token}\r\nContent-Type: application/json\r\n"
             f"Content-Length: {len(body)}\r\n\r\n{body}").encode()
        )  # fmt: skip
    return asyncio.run(_constant_rate(port, raws, rate, 32))


def fsync_ms(folder: Path, n: int = 200) -> dict[str, float]:
    """The disk's fsync of one 4 KiB write, p50 and p99 (ms): each SQLite commit pays one
    (``synchronous=FULL``), so it bounds the single writer's rate and its tail."""
    times = []
    fd = os.open(folder / "fsync.probe", os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        for _ in range(n):
            os.write(fd, b"x" * 4096)
            t = time.perf_counter()
            os.fsync(fd)
            times.append(time.perf_counter() - t)
    finally:
        os.close(fd)
        (folder / "fsync.probe").unlink()
    times.sort()
    return {"p50": times[n // 2] * 1e3, "p99": times[int(n * 0.99)] * 1e3}


def postgres_database(admin_url: str) -> str | None:
    name = f"bodycomp_bench_{uuid.uuid4().hex[:8]}"
    try:
        admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
        with admin.connect() as c:
            c.execute(text(f'CREATE DATABASE "{name}"'))
        admin.dispose()
    except Exception as exc:  # an unreachable server skips the engine
        print(f"PostgreSQL at {admin_url} unavailable ({type(exc).__name__}): skipped")
        return None
    return make_url(admin_url).set(database=name).render_as_string(hide_password=False)


def drop_database(admin_url: str, url: str) -> None:
    admin = create_engine(admin_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'DROP DATABASE IF EXISTS "{make_url(url).database}" WITH (FORCE)'))
    admin.dispose()


def run_engine(engine: str, url: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    upgrade_head(url)
    workers = WORKERS[engine]
    env = {**os.environ, "DATABASE_URL": url, "OMP_NUM_THREADS": "1",
           "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # fmt: skip
    bodycomp = str(Path(sys.executable).with_name("bodycomp"))
    serve = [bodycomp, "serve"]
    if args.product_root:  # another checkout of the product (say, an earlier commit)
        serve = [sys.executable, "-m", "app.cli", "serve"]
        env["PYTHONPATH"] = str(Path(args.product_root).resolve())
    token = subprocess.run([bodycomp, "create-token", "--role", "clinician"], env=env, cwd=tmp,
                           check=True, capture_output=True, text=True).stdout.split()[-1]  # fmt: skip
    ports = {"product": free_port(), "floor": free_port()}
    logs = {name: open(tmp / f"{engine}-{name}.log", "w") for name in ports}  # noqa: SIM115
    servers = {
        "product": subprocess.Popen(
            [*serve, "--no-migrate", "--port", str(ports["product"]),
             "--workers", str(workers)], env=env, cwd=tmp, stdout=logs["product"],
            stderr=subprocess.STDOUT),
        "floor": subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "floor_app:create_app", "--factory", "--app-dir",
             str(BENCH), "--port", str(ports["floor"]), "--workers", str(workers)],
            env={**env, "PYTHONPATH": ""}, cwd=tmp, stdout=logs["floor"],
            stderr=subprocess.STDOUT),
    }  # fmt: skip
    runs: list[dict[str, Any]] = []
    try:
        wait_ready(ports["product"], "/readyz")
        wait_ready(ports["floor"], "/docs")
        ids = {name: seed(ports["product"], token, args.subjects) for name in ports}
        prefixes = {"product": "/v1/subjects/", "floor": "/floor/subjects/"}

        def load(name: str, connections: int, duration: int) -> dict[str, Any]:
            sids, base = ids[name]
            script = tmp / f"{engine}-{name}.lua"
            script.write_text(LUA % {
                "ids": ", ".join(f'"{i}"' for i in sids),
                "days": ", ".join(map(str, next_days(url, sids, base))),
                "base": calendar.timegm(base.timetuple()),
                "token": token, "prefix": prefixes[name]})  # fmt: skip
            return wrk(ports[name], script, connections, duration)

        for name in ports:  # warm up both apps and both workers
            load(name, 4, 3)
        for connections in args.connections:
            for rnd in range(args.rounds):
                order = ["product", "floor"] if rnd % 2 == 0 else ["floor", "product"]
                for name in order:
                    r = load(name, connections, args.duration)
                    r.update(engine=engine, app=name, connections=connections, round=rnd)
                    runs.append(r)
                    print(f"  {engine:8s} c={connections:<3d} {name:8s} {r['rps']:7.1f} req/s  "
                          f"p99 {r['p99_us'] / 1e3:7.1f} ms  errors {r['errors']}  "
                          f"non-2xx {r['non_2xx']}", flush=True)  # fmt: skip
        floor16 = statistics.median(
            r["rps"] for r in runs if r["app"] == "floor" and r["connections"] == 16
        ) if 16 in args.connections else None  # fmt: skip
        constant = None
        if floor16:  # both apps at the same offered rate, alternately, the order turned
            constant = {"rate": floor16 / 2, "fsync_ms": fsync_ms(tmp), "rounds": []}
            for rnd in range(args.rounds):
                for name in ["product", "floor"] if rnd % 2 == 0 else ["floor", "product"]:
                    sids, base = ids[name]
                    r = constant_rate(ports[name], token, prefixes[name], sids,
                                      next_days(url, sids, base), base, floor16 / 2,
                                      args.duration)  # fmt: skip
                    r.update(app=name, round=rnd)
                    constant["rounds"].append(r)
                    print(f"  {engine:8s} {name:8s} at a constant {floor16 / 2:.0f} req/s: "
                          f"p50 {r['p50_ms']:.1f} ms, p99 {r['p99_ms']:.1f} ms, "
                          f"statuses {r['statuses']}", flush=True)  # fmt: skip
            for name in ports:
                rounds = [r for r in constant["rounds"] if r["app"] == name]
                constant[name] = {k: statistics.median(r[k] for r in rounds)
                                  for k in ("p50_ms", "p99_ms", "max_ms")}  # fmt: skip
    finally:
        for server in servers.values():
            server.terminate()
        for server in servers.values():
            try:
                server.wait(timeout=20)
            except subprocess.TimeoutExpired:
                server.kill()
        for log in logs.values():
            log.close()
        for name in ports:
            shutil.copy(tmp / f"{engine}-{name}.log", RESULTS / f"{args.out}-{engine}-{name}.log")
    return {"engine": engine, "workers": workers, "runs": runs, "constant_rate": constant}


def summarise(result: dict[str, Any], connections: list[int]) -> list[tuple[Any, ...]]:
    rows = []
    for c in connections:
        pairs = {}
        for r in result["runs"]:
            if r["connections"] == c:
                pairs.setdefault(r["round"], {})[r["app"]] = r
        ratios = [p["product"]["rps"] / max(p["floor"]["rps"], 1e-9) for p in pairs.values()]
        p99s = [p["product"]["p99_us"] / max(p["floor"]["p99_us"], 1) for p in pairs.values()]

        def med(app: str, key: str, ps: dict[int, dict[str, Any]] = pairs) -> float:
            return statistics.median(p[app][key] for p in ps.values())

        errors = sum(p[a]["errors"] + p[a]["non_2xx"] for p in pairs.values() for a in p)
        rows.append((result["engine"], result["workers"], c, round(med("product", "rps")),
                     round(med("floor", "rps")), round(statistics.median(ratios), 2),
                     round(med("product", "p99_us") / 1e3), round(med("floor", "p99_us") / 1e3),
                     round(statistics.median(p99s), 2), errors))  # fmt: skip
    return rows


HEADERS = ["engine", "workers", "conns", "product req/s", "floor req/s", "ratio",
           "product p99 ms", "floor p99 ms", "p99 ratio", "errors"]  # fmt: skip


def plot(rows: list[tuple[Any, ...]], constant: dict[str, Any], name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    labels = [f"{r[0]}\n{r[2]} conns" for r in rows]
    x = range(len(rows))
    ax1.bar([i - 0.2 for i in x], [r[4] for r in rows], 0.4, label="floor")
    ax1.bar([i + 0.2 for i in x], [r[3] for r in rows], 0.4, label="product (with recommendation)")
    ax1.set_xticks(list(x), labels)
    ax1.set_ylabel("req/s")
    ax1.set_title("Throughput (wrk, median of rounds)")
    ax2.bar([i - 0.2 for i in x], [r[7] for r in rows], 0.4, label="floor")
    ax2.bar([i + 0.2 for i in x], [r[6] for r in rows], 0.4, label="product")
    ax2.set_xticks(list(x), labels)
    ax2.set_ylabel("p99 ms")
    title = "p99 latency"
    if constant:
        title += "; constant half-floor rate: " + ", ".join(
            f"{e} {c['product']['p99_ms']:.0f} (floor {c['floor']['p99_ms']:.0f}) ms"
            for e, c in constant.items()
            if c
        )
    ax2.set_title(title, fontsize=9)
    for ax in (ax1, ax2):
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=2, fontsize=8)
    fig.tight_layout()
    fig.savefig(RESULTS / f"{name}.png", dpi=110)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--connections", type=int, nargs="+", default=[16, 64])
    parser.add_argument("--engines", nargs="+", default=["sqlite", "postgres"])
    parser.add_argument("--subjects", type=int, default=64)
    parser.add_argument("--postgres", default=DEFAULT_POSTGRES)
    parser.add_argument("--product-root", help="serve the product from this checkout instead")
    parser.add_argument("--out", default="http", help="results name: bench/results/NAME.json")
    args = parser.parse_args()
    if shutil.which("wrk") is None:
        print("wrk is not installed (apt-get install -y wrk): nothing measured")
        return 0
    RESULTS.mkdir(parents=True, exist_ok=True)
    results, rows = [], []
    with tempfile.TemporaryDirectory(prefix="bc-http-") as folder:
        tmp = Path(folder)
        for engine in args.engines:
            if engine == "sqlite":
                url = f"sqlite:///{tmp / 'bench.db'}"
            else:
                found = postgres_database(args.postgres)
                if found is None:
                    continue
                url = found
            try:
                result = run_engine(engine, url, args, tmp)
            finally:
                if engine == "postgres":
                    drop_database(args.postgres, url)
            results.append(result)
            rows += summarise(result, args.connections)
    print(table(HEADERS, rows))
    constant = {r["engine"]: r["constant_rate"] for r in results}
    for engine, c in constant.items():
        if c:
            print(f"{engine}: constant {c['rate']:.0f} req/s (half the floor at 16), median of "
                  f"rounds: product p50 {c['product']['p50_ms']:.1f} / p99 "
                  f"{c['product']['p99_ms']:.1f} ms (target <= {TARGET_CONSTANT_P99_MS:g}), "
                  f"floor p50 {c['floor']['p50_ms']:.1f} / p99 {c['floor']['p99_ms']:.1f} ms; "
                  f"fsync p50 {c['fsync_ms']['p50']:.1f} / p99 {c['fsync_ms']['p99']:.1f} ms")  # fmt: skip
    print(f"targets: ratio >= {TARGET_RATIO} at 16 connections, p99 ratio <= {TARGET_P99_RATIO}")
    write_json(args.out, {"args": vars(args), "table": [dict(zip(HEADERS, r, strict=True))
                                                      for r in rows], "results": results})  # fmt: skip
    plot(rows, constant, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
