"""Observer replay of one subject: 1 year and 10 years of logs, compiled against pure Python.

    python bench/replay.py [--rounds 7] [--first-call-runs 3] [--profile]

Times ``app.core.observer.replay`` (the numba kernel plus the ``StateEstimate`` objects),
``replay_arrays`` (the same, as columns) and the pure-Python reference
(``app.core.observer.replay_stepwise``, which `replay` itself runs for short replays) interleaved on the same histories, checks that
they agree, times the kernel alone on the arrays ``replay_arrays`` hands it, and measures the
first call in a fresh process with an empty and with a filled numba cache (``NUMBA_CACHE_DIR``
in a temporary directory). Also tabulates how far RK4 with fewer or more sub-steps lands from
the production 10 (the data behind keeping 10). Writes ``bench/results/replay.json``. Target:
<= 1 ms per simulated year. ``--profile`` prints a pyinstrument profile of ``replay`` (needs
the dev extra).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from common import MODEL, ROOT, History, interleaved, synthetic_history, table, write_json

from app.core import _replay_kernel
from app.core.observer import (
    STEPWISE_MAX_DAYS,
    StateEstimate,
    replay,
    replay_arrays,
    replay_stepwise,
)
from app.core.parameters import ObserverGains

TARGET_MS_PER_YEAR = 1.0
GAINS = ObserverGains()

# one fresh interpreter: import, warm_up() (compile or load the kernel), then a one-year replay
FIRST_CALL = """
import json, sys, time
sys.path[:0] = [{root!r}, {bench!r}]
t0 = time.perf_counter()
from app.core import observer
t1 = time.perf_counter()
observer.warm_up()
t2 = time.perf_counter()
from common import MODEL, synthetic_history
from app.core.parameters import ObserverGains
h = synthetic_history(365, seed=1)
t3 = time.perf_counter()
observer.replay(MODEL, ObserverGains(), h.logs, h.measurements, h.last_day, h.assumed)
t4 = time.perf_counter()
print(json.dumps({{"import_s": t1 - t0, "warm_up_s": t2 - t1, "next_replay_1y_s": t4 - t3}}))
"""


def args_of(h: History) -> tuple[Any, ...]:
    return (MODEL, GAINS, h.logs, h.measurements, h.last_day, h.assumed)


def states(est: list[StateEstimate]) -> np.ndarray:
    return np.array([e.x for e in est])


def kernel_call(h: History) -> tuple[Any, ...]:
    """The arguments ``replay_arrays`` passes to the kernel for this history."""
    seen: list[tuple[Any, ...]] = []
    run = _replay_kernel.run_days

    def record(*a: Any) -> Any:
        seen.append(a)
        return run(*a)

    _replay_kernel.run_days = record
    try:
        replay_arrays(*args_of(h))
    finally:
        _replay_kernel.run_days = run
    return seen[0]


def first_calls(runs: int) -> dict[str, Any]:
    """Median first-call figures over ``runs`` fresh processes, cold cache and warm cache."""
    code = FIRST_CALL.format(root=str(ROOT), bench=str(ROOT / "bench"))
    out: dict[str, Any] = {"cold": [], "warm": []}
    for _ in range(runs):
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            for kind in ("cold", "warm"):  # the warm run finds what the cold one wrote
                res = subprocess.run(
                    [sys.executable, "-c", code], env=env, capture_output=True, text=True,
                    check=True,
                )  # fmt: skip
                out[kind].append(json.loads(res.stdout))
    return {
        kind: {key: statistics.median(r[key] for r in rows) for key in rows[0]} | {"runs": rows}
        for kind, rows in out.items()
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--first-call-runs", type=int, default=3)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()

    rows, doc = [], {"target_ms_per_year": TARGET_MS_PER_YEAR, "cases": {}}
    for years in (1, 10):
        h = synthetic_history(365 * years, seed=years)
        a = args_of(h)
        ref = replay_stepwise(*a)
        est = replay(*a)
        cols = replay_arrays(*a)
        diff = float(np.abs(states(est) - states(ref)).max())
        diff_arrays = float(np.abs(np.column_stack(cols[1:4]) - states(ref)).max())
        identical = est == ref
        kcall = kernel_call(h)
        t = interleaved(
            {
                "replay": lambda a=a: replay(*a),
                "replay_arrays": lambda a=a: replay_arrays(*a),
                "kernel": lambda k=kcall: _replay_kernel.run_days(*k),
                "python": lambda a=a: replay_stepwise(*a),
            },
            rounds=args.rounds,
            number=max(1, 20 // years),
        )
        py = t["python"]
        case: dict[str, Any] = {
            "days": h.last_day,
            "max_abs_diff_kg": diff,
            "max_abs_diff_arrays_kg": diff_arrays,
            "estimates_identical": identical,
        }
        for name in ("replay", "replay_arrays", "kernel", "python"):
            v = t[name]
            per_year = v.best * 1e3 / years
            case[name] = v.as_dict() | {
                "ms_per_year": per_year,
                "cpu_ms_per_year": v.cpu_best * 1e3 / years,
                "ratio_over_python": v.best / py.best,
                "cpu_ratio_over_python": v.cpu_best / py.cpu_best,
            }
            if name != "python":
                met = "yes" if per_year <= TARGET_MS_PER_YEAR else "NO"
                rows.append(
                    (f"{years} y", name, per_year, v.cpu_best * 1e3 / years,
                     py.best * 1e3 / years, v.best / py.best,
                     diff if name == "replay" else diff_arrays if name == "replay_arrays" else "",
                     met if name != "kernel" else "")
                )  # fmt: skip
        case["meets_target"] = case["replay"]["ms_per_year"] <= TARGET_MS_PER_YEAR
        doc["cases"][f"{years}y"] = case
    print(
        table(
            ["history", "variant", "ms/year", "cpu ms/year", "python ms/year", "ratio",
             "max |diff| kg", "<= 1 ms/year"],
            rows,
        )
    )  # fmt: skip
    print("identical to the pure-Python estimates:",
          {k: c["estimates_identical"] for k, c in doc["cases"].items()})  # fmt: skip

    # a day write replays from a stored morning over a day or two: where the kernel's fixed
    # cost (arrays, dispatch) outweighs the days it saves; replay() switches at STEPWISE_MAX_DAYS
    h = synthetic_history(365, seed=1)
    full = replay(*args_of(h))
    first = 300
    later = [log for log in h.logs if first <= log.day]
    short_rows = []
    for span in (1, 2, 3, 4, 6, 8):
        a = (MODEL, ObserverGains(), later, h.measurements, first + span, h.assumed, full[first])
        t = interleaved(
            {"stepwise": lambda a=a: replay_stepwise(*a),
             "kernel": lambda a=a: replay_arrays(*a)},
            rounds=args.rounds, number=200,
        )  # fmt: skip
        short_rows.append((span, t["stepwise"].best * 1e6, t["kernel"].best * 1e6,
                           "stepwise" if span <= STEPWISE_MAX_DAYS else "kernel"))  # fmt: skip
    print(
        f"\nShort replays from a stored morning (us; replay() runs the stepwise loop up to "
        f"{STEPWISE_MAX_DAYS} days; the kernel figure is replay_arrays, without the objects):"
    )
    print(table(["days", "stepwise us", "kernel us", "replay() runs"], short_rows))
    doc["short_replays_us"] = [
        {"days": d, "stepwise": s_, "kernel": k, "chosen": c} for d, s_, k, c in short_rows
    ]

    fc = first_calls(args.first_call_runs)
    doc["first_call"] = fc
    print(f"\nFirst call in a fresh process (median of {args.first_call_runs}):")
    print(
        table(
            ["numba cache", "import observer s", "warm_up() s", "next 1-year replay ms"],
            [(k, fc[k]["import_s"], fc[k]["warm_up_s"], fc[k]["next_replay_1y_s"] * 1e3)
             for k in ("cold", "warm")],
        )
    )  # fmt: skip

    # accuracy of RK4 against the sub-step count: why fewer than 10 is not an exact speed-up
    h = synthetic_history(365, seed=1)
    ref = {
        n: states(replay(MODEL, ObserverGains(substeps=n), h.logs, h.measurements, h.last_day,
                         h.assumed))
        for n in (4, 5, 6, 8, 10, 20, 200)
    }  # fmt: skip
    acc_rows = [
        (n, float(np.abs(ref[n] - ref[10]).max()), float(np.abs(ref[n] - ref[200]).max()))
        for n in (4, 5, 6, 8, 10, 20)
    ]
    print("\nRK4 sub-steps a day, one year (0.3 kg scale noise, DXA every 90 days):")
    print(table(["sub-steps", "max |x - x_10| kg", "max |x - x_200| kg (~exact)"], acc_rows))
    doc["substep_accuracy_1y"] = [
        {"substeps": n, "vs_10_kg": a, "vs_200_kg": b} for n, a, b in acc_rows
    ]
    path = write_json("replay", doc)
    print(f"\nwrote {path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path}")

    if args.profile:
        from pyinstrument import Profiler

        h = synthetic_history(3650, seed=10)
        prof = Profiler(interval=0.0001)
        with prof:
            for _ in range(50):
                replay(*args_of(h))
        print(prof.output_text(unicode=False, color=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
