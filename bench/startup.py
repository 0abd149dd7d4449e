"""Start-up: from process start to the first served recommendation.

    python bench/startup.py [--runs 5] [--port 8765]

In a temporary directory with a fresh SQLite database: migrates it, creates a clinician token
and a subject with 30 logged days (untimed); then, ``--runs`` times, starts ``bodycomp serve``
(one worker) and measures from ``Popen`` to the port accepting connections, to ``/healthz``,
and to the response of a ``PUT`` of a day (a new weight, so the response carries a freshly
computed recommendation), then a second ``PUT`` (nothing heavy may happen per request). In the
same run it times ``python -c pass``, ``import cvxpy`` and ``import app.main`` + the lifespan's
work in fresh interpreters, for the ratios. The runs load the observer's compiled kernel from a
numba cache the set-up run filled (``NUMBA_CACHE_DIR`` in the temporary directory); one more run
starts with an empty cache, as the first start after an install does (the kernel compiles).
Writes ``bench/results/startup.json``.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import date, timedelta
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import ROOT, table, write_json

BODYCOMP = Path(sys.executable).with_name("bodycomp")

PHASES = r"""
import time, json
t0 = time.perf_counter()
import cvxpy
t1 = time.perf_counter()
import app.main
t2 = time.perf_counter()
from app.main import build_allocator, create_app
app = create_app()
t3 = time.perf_counter()
build_allocator()
t4 = time.perf_counter()
from app.core import observer
observer.warm_up()
t5 = time.perf_counter()
from app.core import intake_bias
intake_bias.warm_up()
t6 = time.perf_counter()
print(json.dumps({"import_cvxpy": t1 - t0, "import_app_main": t2 - t1, "create_app": t3 - t2,
                  "allocator": t4 - t3, "replay_kernel_warm_up": t5 - t4,
                  "filter_kernels_warm_up": t6 - t5}))
"""


def request(port: int, method: str, path: str, token: str | None = None,
            body: dict[str, Any] | None = None) -> tuple[int, dict[str, Any]]:  # fmt: skip
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    headers = {"Content-Type": "application/json"}
    if token:
        headers["Authorization"] = f"Bearer {token}"
    conn.request(method, path, body=None if body is None else json.dumps(body), headers=headers)
    resp = conn.getresponse()
    data = resp.read()
    conn.close()
    return resp.status, (json.loads(data) if data else {})


def wait_port(port: int, deadline: float) -> None:
    while time.perf_counter() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.002)
    raise TimeoutError(f"port {port} did not open")


def serve(port: int, env: dict[str, str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [str(BODYCOMP), "serve", "--port", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def stop(proc: subprocess.Popen[bytes]) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def fresh_python(code: str, env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], env=env, check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--port", type=int, default=8765)
    args = ap.parse_args()
    if not BODYCOMP.exists():
        print(f"needs the project installed in the venv ({BODYCOMP} missing): pip install -e .")
        return 1
    with tempfile.TemporaryDirectory(prefix="bodycomp-startup-") as tmp:
        env = {**os.environ, "DATABASE_URL": f"sqlite:///{tmp}/bench.db", "APP_LOG_LEVEL": "WARNING",
               "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
               "NUMBA_CACHE_DIR": f"{tmp}/numba-cache"}  # fmt: skip
        token = subprocess.run(
            [str(BODYCOMP), "create-token", "--role", "clinician"],
            env=env, check=True, capture_output=True, text=True, cwd=tmp,
        ).stdout.strip()  # fmt: skip
        proc = serve(args.port, env)
        try:
            wait_port(args.port, time.perf_counter() + 60)
            base_day = date.today() - timedelta(days=30)
            subject = {
                "external_id": "startup-bench", "sex": "male", "birth_date": "1980-03-14",
                "height_cm": 180.0,
                "baseline": {"date": base_day.isoformat(), "weight_kg": 100.0,
                             "fat_mass_kg": 30.0, "lean_mass_kg": 45.0, "ecf_kg": 25.0,
                             "energy_intake_kcal": 3500.0, "activity_delta": 0.0},
                "plan": {"output": "body_mass", "controller": "allocation_fl", "target_kg": 70.0,
                         "target_date": (base_day + timedelta(days=500)).isoformat()},
            }  # fmt: skip
            status, doc = request(args.port, "POST", "/v1/subjects", token, subject)
            assert status == 201, (status, doc)
            sid = doc["id"]
            days = [{"date": (base_day + timedelta(days=k)).isoformat(),
                     "weight_kg": 100.0 - 0.05 * k, "energy_intake_kcal": 3000.0,
                     "activity_delta": 5.0} for k in range(30)]  # fmt: skip
            status, doc = request(
                args.port, "POST", f"/v1/subjects/{sid}/days", token, {"days": days}
            )
            assert status == 200, (status, doc)
        finally:
            stop(proc)

        put_path = f"/v1/subjects/{sid}/days/{(base_day + timedelta(days=29)).isoformat()}"
        runs = []
        for i in range(args.runs + 1):
            cold = i == args.runs  # the last run: an empty kernel cache
            run_env = {**env, "NUMBA_CACHE_DIR": f"{tmp}/numba-cold"} if cold else env
            t0 = time.perf_counter()
            proc = serve(args.port, run_env)
            try:
                wait_port(args.port, t0 + 60)
                t_port = time.perf_counter() - t0
                status, _ = request(args.port, "GET", "/healthz")
                t_health = time.perf_counter() - t0
                body = {
                    "weight_kg": 98.5 + 0.01 * i,
                    "energy_intake_kcal": 3000.0,
                    "activity_delta": 5.0,
                }
                status, doc = request(args.port, "PUT", put_path, token, body)
                t_rec = time.perf_counter() - t0
                assert status == 200, (status, doc)
                assert doc.get("recommendation"), doc
                t1 = time.perf_counter()
                body["weight_kg"] += 0.005
                status, doc = request(args.port, "PUT", put_path, token, body)
                second = time.perf_counter() - t1
                assert status == 200, (status, doc)
                assert doc.get("recommendation"), doc
            finally:
                stop(proc)
            runs.append({"port_open_s": t_port, "healthz_s": t_health, "first_recommendation_s": t_rec,
                         "first_request_s": t_rec - t_health, "second_request_s": second,
                         "kernel_cache": "empty" if cold else "filled"})  # fmt: skip

        bare = min(fresh_python("pass", env) for _ in range(3))
        cvx = min(fresh_python("import cvxpy", env) for _ in range(3))
        phases = json.loads(subprocess.run([sys.executable, "-c", PHASES], env=env, cwd=ROOT,
                                           check=True, capture_output=True, text=True).stdout)  # fmt: skip

    warm = [r for r in runs if r["kernel_cache"] == "filled"]
    cold_run = next(r for r in runs if r["kernel_cache"] == "empty")
    med = {k: statistics.median(r[k] for r in warm) for k in warm[0] if k != "kernel_cache"}
    first = med["first_recommendation_s"]
    rows = [
        ("process start -> port open", med["port_open_s"], med["port_open_s"] / first),
        ("process start -> /healthz answered", med["healthz_s"], med["healthz_s"] / first),
        ("process start -> first recommendation", first, 1.0),
        ("  of which the first PUT itself", med["first_request_s"], med["first_request_s"] / first),
        ("the second PUT", med["second_request_s"], med["second_request_s"] / first),
        (
            "first start after install (kernel compiled) -> first recommendation",
            cold_run["first_recommendation_s"],
            cold_run["first_recommendation_s"] / first,
        ),
        ("python -c pass (fresh interpreter)", bare, bare / first),
        ("python -c 'import cvxpy'", cvx, cvx / first),
    ]
    print(f"median of {args.runs} runs (SQLite, 1 worker, kernel loaded from its cache)")
    print(table(["step", "seconds", "x first recommendation"], rows))
    print("\nin-process phases (fresh interpreter):")
    print(table(["phase", "seconds"], [(k, v) for k, v in phases.items()]))
    path = write_json("startup", {"runs": runs, "median": med, "python_pass_s": bare,
                                  "import_cvxpy_s": cvx, "phases_s": phases})  # fmt: skip
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
