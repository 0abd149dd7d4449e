"""Re-estimate a cohort: 10,000 subjects x 365 days in one process, vectorised over subjects.

    python bench/cohort.py [--subjects 10000] [--days 365] [--rounds 2] [--sample 20]

Times ``app.core.cohort.replay_cohort`` on a synthetic cohort (each subject its own baseline and
a+bF fit, 0.3 kg scale noise, 5% of weigh-ins missing, DXA every 90 days from a random first
day, fat-only or fat + lean), and the single-subject ``observer.replay`` on a sample of them in
the same run (extrapolated to the cohort), checking that both give the same estimates. Writes
``bench/results/cohort.json``. Target: <= 5 s.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from common import PARAMS, table, write_json

from app.core.cohort import CohortHistory, CohortMeasurements, replay_cohort
from app.core.model import ControlModel
from app.core.observer import DayInput, Measurement, replay
from app.core.parameters import Baseline, ObserverGains

TARGET_S = 5.0


def cohort(n: int, days: int, seed: int = 0) -> tuple[list[ControlModel], CohortHistory]:
    rng = np.random.default_rng(seed)
    models = []
    for _ in range(n):
        F = 20.0 + 20.0 * rng.random()
        L = 40.0 + 15.0 * rng.random()
        base = Baseline(F=F, L=L, ECF=0.55 * L, EI=2500.0 + 1000.0 * rng.random())
        models.append(ControlModel.fitted(PARAMS, base, 0.3 * F, 1.2 * F))
    w_base = np.array([m.baseline.weight for m in models])
    ei_base = np.array([m.baseline.EI for m in models])
    day = np.arange(days + 1)
    rate = 0.02 + 0.04 * rng.random(n)  # kg/day lost
    weight = w_base[:, None] - rate[:, None] * day + 0.3 * rng.standard_normal((n, days + 1))
    weight[rng.random((n, days + 1)) < 0.05] = np.nan
    EI = ei_base[:, None] * (0.85 + 0.05 * rng.standard_normal((n, days)))
    delta = np.clip(5.0 + rng.standard_normal((n, days)), 0.0, None)
    first = rng.integers(1, 90, n)
    subj, mday = [], []
    for i in range(n):
        d = np.arange(first[i], days + 1, 90)
        subj.append(np.full(len(d), i))
        mday.append(d)
    s, md = np.concatenate(subj), np.concatenate(mday)
    F0 = np.array([m.baseline.F for m in models])[s] - 0.8 * rate[s] * md
    L0 = np.array([m.baseline.L for m in models])[s] - 0.1 * rate[s] * md
    lean = np.where(rng.random(len(s)) < 0.5, L0, np.nan)
    meas = CohortMeasurements(s, md, F0, lean, np.full(len(s), np.nan))
    return models, CohortHistory(weight, EI, delta, None, meas)


def subject_logs(h: CohortHistory, i: int) -> tuple[list[DayInput], list[Measurement]]:
    _, days = h.shape
    logs = [
        DayInput(
            d,
            weight=None if np.isnan(h.weight[i, d]) else float(h.weight[i, d]),
            EI=float(h.EI[i, d]) if d < days else None,
            delta=float(h.delta[i, d]) if d < days else None,
        )
        for d in range(days + 1)
    ]
    m = h.measurements
    rows = np.nonzero(m.subject == i)[0]
    meas = [
        Measurement(int(m.day[r]), float(m.F[r]), None if np.isnan(m.L[r]) else float(m.L[r]))
        for r in rows
    ]
    return logs, meas


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=10_000)
    ap.add_argument("--days", type=int, default=365)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--sample", type=int, default=20)
    args = ap.parse_args()
    t0 = time.perf_counter()
    models, h = cohort(args.subjects, args.days)
    setup = time.perf_counter() - t0
    gains = ObserverGains()

    sample = list(range(0, args.subjects, max(1, args.subjects // args.sample)))[: args.sample]
    per_subject = [subject_logs(h, i) for i in sample]
    walls, cpus, loop_walls, loop_cpus = [], [], [], []
    est = None
    for _ in range(args.rounds):  # interleaved: the vectorised run, then the sample's loop
        c0, w0 = time.process_time(), time.perf_counter()
        est = replay_cohort(models, gains, h)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
        c0, w0 = time.process_time(), time.perf_counter()
        refs = [
            replay(models[i], gains, logs, meas, args.days)
            for i, (logs, meas) in zip(sample, per_subject, strict=True)
        ]
        loop_walls.append((time.perf_counter() - w0) * args.subjects / len(sample))
        loop_cpus.append((time.process_time() - c0) * args.subjects / len(sample))
    assert est is not None
    diff = max(
        float(np.abs(est.F[i] - [e.F for e in r]).max() + np.abs(est.L[i] - [e.L for e in r]).max())
        for i, r in zip(sample, refs, strict=True)
    )
    wall, cpu = min(walls), min(cpus)
    loop_wall, loop_cpu = min(loop_walls), min(loop_cpus)
    rows = [
        ("replay_cohort (numpy, vectorised)", wall, cpu, 1.0),
        (f"observer.replay per subject (x{args.subjects} from {len(sample)})", loop_wall,
         loop_cpu, loop_wall / wall),
    ]  # fmt: skip
    print(f"{args.subjects} subjects x {args.days} days (data set-up {setup:.1f} s, untimed)")
    print(table(["method", "wall s", "cpu s", "x vectorised"], rows))
    ok = wall <= TARGET_S
    print(f"max |F| + |L| difference on the sample: {diff:.2e} kg; target <= {TARGET_S} s: "
          f"{'yes' if ok else 'NO'} (cpu {cpu:.2f} s)")  # fmt: skip
    path = write_json(
        "cohort",
        {
            "subjects": args.subjects,
            "days": args.days,
            "target_s": TARGET_S,
            "vectorised": {"wall_s": walls, "cpu_s": cpus, "best_wall_s": wall, "best_cpu_s": cpu},
            "per_subject_loop_extrapolated": {"wall_s": loop_walls, "cpu_s": loop_cpus},
            "ratio_loop_over_vectorised": loop_wall / wall,
            "sample_size": len(sample),
            "max_abs_diff_kg": diff,
            "meets_target": ok,
            "meets_target_cpu": cpu <= TARGET_S,
        },
    )
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
