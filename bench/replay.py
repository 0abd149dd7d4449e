"""Observer replay of one subject: 1 year and 10 years of logs, against the pre-speed-up code.

    python bench/replay.py [--rounds 7] [--profile]

Times ``app.core.observer.replay`` and the verbatim pre-speed-up copy (``bench/observer_before.py``)
interleaved on the same histories, checks that they agree, and tabulates how far RK4 with fewer
or more sub-steps lands from the production 10 (the data behind keeping 10). Writes
``bench/results/replay.json``. Target: <= 1 ms per simulated year. ``--profile`` prints a
pyinstrument profile of the production replay (needs the dev extra).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
import observer_before
from common import MODEL, History, interleaved, synthetic_history, table, write_json

from app.core.observer import replay
from app.core.parameters import ObserverGains

TARGET_MS_PER_YEAR = 1.0


def run(h: History, fn=replay, gains: ObserverGains | None = None) -> np.ndarray:  # type: ignore[no-untyped-def]
    est = fn(MODEL, gains or ObserverGains(), h.logs, h.measurements, h.last_day, h.assumed)
    return np.array([e.x for e in est])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()

    rows, doc = [], {"target_ms_per_year": TARGET_MS_PER_YEAR, "cases": {}}
    for years in (1, 10):
        h = synthetic_history(365 * years, seed=years)
        diff = float(np.abs(run(h) - run(h, observer_before.replay)).max())
        t = interleaved(
            {
                "production": lambda h=h: run(h),
                "before": lambda h=h: run(h, observer_before.replay),
            },
            rounds=args.rounds,
            number=max(1, 3 // years),
        )
        prod, before = t["production"], t["before"]
        ratio = prod.best / before.best
        cpu_ratio = prod.cpu_best / before.cpu_best
        per_year = prod.best * 1e3 / years
        rows.append(
            (f"{years} y", per_year, prod.cpu_best * 1e3 / years, before.best * 1e3 / years,
             ratio, cpu_ratio, diff, "yes" if per_year <= TARGET_MS_PER_YEAR else "NO")
        )  # fmt: skip
        doc["cases"][f"{years}y"] = {
            "days": h.last_day,
            "production": prod.as_dict(),
            "before": before.as_dict(),
            "ratio_production_over_before": ratio,
            "cpu_ratio_production_over_before": cpu_ratio,
            "ms_per_year": per_year,
            "us_per_day": prod.best * 1e6 / h.last_day,
            "max_abs_diff_kg": diff,
            "meets_target": per_year <= TARGET_MS_PER_YEAR,
        }
    print(
        table(
            ["history", "ms/year", "cpu ms/year", "before ms/year", "ratio", "cpu ratio",
             "max |diff| kg", "<= 1 ms/year"],
            rows,
        )
    )  # fmt: skip

    # accuracy of RK4 against the sub-step count: why fewer than 10 is not an exact speed-up
    h = synthetic_history(365, seed=1)
    ref = {n: run(h, gains=ObserverGains(substeps=n)) for n in (4, 5, 6, 8, 10, 20, 200)}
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
        prof = Profiler(interval=0.0002)
        with prof:
            for _ in range(5):
                run(h)
        print(prof.output_text(unicode=False, color=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
