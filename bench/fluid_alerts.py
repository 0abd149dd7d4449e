"""The fluid-shift alert on simulated patients with and without injected fluid events (issue 31).

Patients come from the out-of-sample generator (``app.core.outsample``, as ``bodycomp validate
--generator out-of-sample``: Hall's body, the patient's own water shifts, one +2 kg fluid
morning, lapses, a holiday, fading logs). Half of them (every other patient) get one fluid
event: from a random onset, the weigh-ins carry a stepwise ECF gain of G kg (1.5-3) reached in
D days (2-5, G/D a day), held for 7 days and lost again over 3. Every patient lives through
the service's own write path on a temporary SQLite file (``logs.put_day`` a day, a DXA every
90 days, the advice each write returns), so the alerts are the ones the writes raise, stored.

Tuning: one population (seed ``--tune-seed``) is lived once; the fluid rule (the core's
``alerts.evaluate``, the service's function) is applied to its stored weigh-in scores for a
grid of thresholds, and the threshold with the most events caught within 3 days whose false
alerts stay at or below 0.8 per patient-month (a margin under the target of 1), and among as
many the fewest false alerts, is frozen.
Held out: a second population (another seed) is lived with that threshold as the deployment's
setting (``APP_ALERT_FLUID_SHIFT_SD``), and its stored ``fluid_shift`` alerts are scored.

An event is caught within 3 days when a fluid-shift alert starts on its onset morning or one
of the 3 after it; also reported, caught within 3 days of the gain being complete (onset +
D - 1 + 3). Every other fluid-shift alert is false; false alerts per patient-month count the
days outside events (an event's days through 6 days after its end are left out).

    python bench/fluid_alerts.py                         # 60 tuning + 100 held-out patients
    python bench/fluid_alerts.py --tune 20 --held-out 20 --days 120   # quicker
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from datetime import UTC, date, datetime, timedelta
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from app.core import alerts as rules
from app.core import outsample
from app.core.allocation import Allocator
from app.db import migrations, repository
from app.db.repository import alerts as alert_rows
from app.db.session import build_engine, build_sessionmaker
from app.schemas.day import DayPut
from app.schemas.measurement import MeasurementCreate
from app.schemas.subject import SubjectCreate
from app.services import auth, logs, subjects
from app.services.idempotency import Replay
from app.settings import get_settings
from bench.common import table, write_json

HOLD_DAYS = 7
LOSS_DAYS = 3
WITHIN_DAYS = 3
AFTER_EVENT_DAYS = 6  # left out of the false-alert days after an event's end
FALSE_MARGIN = 0.8  # per patient-month, the tuning's bound (target: 1)
OFF = 50.0  # a setting that never fires within the grid (the rule's other half alone)
SD_GRID = (*(round(float(x), 2) for x in np.arange(2.0, 8.01, 0.5)), OFF)
ECF_GRID = (0.4, 0.6, 0.8, 1.0, 1.2, 1.5, 2.0, 20.0)


@dataclass(frozen=True)
class Event:
    onset: int
    gain_kg: float
    ramp_days: int

    def excess(self, day: int) -> float:
        k = day - self.onset
        if k < 0:
            return 0.0
        if k < self.ramp_days:
            return self.gain_kg * (k + 1) / self.ramp_days
        k -= self.ramp_days
        if k < HOLD_DAYS:
            return self.gain_kg
        k -= HOLD_DAYS
        return max(0.0, self.gain_kg * (1.0 - (k + 1) / LOSS_DAYS))

    @property
    def end(self) -> int:
        return self.onset + self.ramp_days + HOLD_DAYS + LOSS_DAYS - 1


@dataclass
class Run:
    index: int
    event: Event | None
    days: int
    base_date: date
    scores: dict[int, float]  # day -> the morning's weigh-in score (sd)
    ecf: dict[int, float]  # day -> the estimated ECF (kg)
    alert_starts: list[int] = field(default_factory=list)  # fluid_shift alerts, by day
    water_sd: float = 0.0
    weighed: list[int] = field(default_factory=list)
    measured: dict[int, float] = field(default_factory=dict)  # day -> the weigh-in (kg)
    served: dict[int, float] = field(default_factory=dict)  # day -> the estimated body mass


def _event(patient: outsample.Patient, days: int) -> Event | None:
    if patient.index % 2:
        return None
    rng = np.random.default_rng([patient.seed, 31])
    onset = int(rng.integers(30, days - 20))
    return Event(onset, round(float(rng.uniform(1.5, 3.0)), 2), int(rng.integers(2, 6)))


def _subject_payload(
    patient: outsample.Patient, person: outsample.Person, base: date, days: int
) -> SubjectCreate:
    target = round(patient.weight * 0.92, 1)
    birth = base - timedelta(days=round(patient.age * 365.25))
    return SubjectCreate.model_validate(
        {
            "external_id": f"fluid-{patient.index}-{uuid.uuid4().hex[:6]}",
            "sex": patient.sex,
            "birth_date": birth.isoformat(),
            "height_cm": round(patient.height_m * 100.0, 1),
            "baseline": {
                "date": base.isoformat(),
                "weight_kg": patient.weight,
                "energy_intake_kcal": float(patient.food_record),
                "activity_delta": 0.0,
                "fat_mass_kg": person.baseline_dxa(),
                "energy_intake_source": "food_record",
            },
            "plan": {
                "output": "body_mass",
                "controller": "allocation_fl",
                "target_kg": target,
                "target_date": (base + timedelta(days=max(days, 180))).isoformat(),
                "initial_slope_kg_per_day": 0.0,
                "bounds": {
                    "energy_intake_kcal": {
                        "min": 1200.0,
                        "max": max(float(patient.food_record), 1400.0),
                    },
                    "activity_delta": {"min": 0.0, "max": 10.0},
                },
            },
        }
    )


def _live(
    session: Any, owner_id: uuid.UUID, patient: outsample.Patient, days: int, allocator: Allocator
) -> Run:
    person = outsample.Person(patient, days)
    event = _event(patient, days)
    base = datetime.now(UTC).date() - timedelta(days=days - 1)  # the last day is today
    owner = repository.get_principal(session, owner_id)
    created = subjects.create_subject(
        session, owner, _subject_payload(patient, person, base, days), None
    )
    assert not isinstance(created, Replay)
    sid = created[0].id
    told = (patient.maintenance * (1.0 - patient.under_report), 0.0)
    weighed = []
    for k in range(days):
        weight, dxa = person.morning(k)
        if weight is not None and event is not None:
            weight = round(weight + event.excess(k), 1)
        subject, owner = (
            repository.get_subject(session, sid),
            repository.get_principal(session, owner_id),
        )
        if dxa is not None:
            m = MeasurementCreate(date=base + timedelta(days=k), method="dxa", fat_mass_kg=dxa)
            logs.add_measurement(session, owner, subject, m, allocator, None)
            subject = repository.get_subject(session, sid)
        day = person.live(*told)
        if weight is None and day.intake is None and day.delta is None:
            continue
        if weight is not None:
            weighed.append(k)
        put = DayPut(weight_kg=weight, energy_intake_kcal=day.intake, activity_delta=day.delta)
        rec = logs.put_day(
            session, owner, subject, base + timedelta(days=k), put, allocator
        ).recommendation
        if rec is not None:
            told = (rec.energy_intake_kcal, rec.activity_delta)
    rows = repository.list_estimates(session, sid)
    scores = {
        (r.date - base).days: r.weight_score_sd for r in rows if r.weight_score_sd is not None
    }
    ecf = {(r.date - base).days: r.ecf_kg for r in rows}
    stored, _ = alert_rows.page_alerts(session, None, [], ["fluid_shift"], sid, 10_000, 0)
    starts = sorted((a.started_on - base).days for a in stored)
    measured = {
        (r.date - base).days: r.measured_weight_kg for r in rows if r.measured_weight_kg is not None
    }
    served = {(r.date - base).days: r.weight_kg for r in rows}
    return Run(
        patient.index,
        event,
        days,
        base,
        scores,
        ecf,
        starts,
        patient.water_sd,
        weighed,
        measured,
        served,
    )


def live(n: int, seed: int, days: int, label: str) -> list[Run]:
    """Live ``n`` patients of ``seed`` through the service, showing progress."""
    patients = outsample.draw(n, seed)
    out: list[Run] = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'fluid.db'}"
        migrations.upgrade_head(url)
        engine = build_engine(url)
        allocator = Allocator()
        try:
            with build_sessionmaker(engine)() as session:
                principal, _ = auth.create_token(session, "clinician", "fluid-bench")
                for i, patient in enumerate(patients):
                    out.append(_live(session, principal.id, patient, days, allocator))
                    spent = time.perf_counter() - started
                    left = spent / (i + 1) * (n - i - 1)
                    print(
                        f"\r{label}: patient {i + 1}/{n}, {spent:.0f} s, about {left:.0f} s left ",
                        end="",
                        file=sys.stderr,
                        flush=True,
                    )
        finally:
            engine.dispose()
    print(file=sys.stderr)
    return out


def core_starts(run: Run, sd: float, ecf_kg: float) -> list[int]:
    """The fluid-shift episodes' first days the core rule finds in a run's stored estimates."""
    days = {
        run.base_date + timedelta(days=k): rules.Day(
            run.base_date + timedelta(days=k), weight_score_sd=run.scores.get(k), ecf_kg=e
        )
        for k, e in run.ecf.items()
    }
    history = rules.History(run.base_date, run.base_date + timedelta(days=run.days - 1), days)
    only = rules.RuleSettings(
        fluid_shift_sd=sd,
        fluid_shift_ecf_kg=ecf_kg,
        disabled=frozenset(set(rules.RULES) - {"fluid_shift"}),
    )
    return [(e.started_on - run.base_date).days for e in rules.evaluate(history, only)]


@dataclass
class Score:
    events: int
    caught: int
    caught_after_gain: int
    false: int
    months: float
    misses: list[dict[str, Any]]
    worst_false: list[dict[str, Any]]
    delays: list[int]

    @property
    def catch(self) -> float:
        return self.caught / self.events if self.events else math.nan

    @property
    def catch_after_gain(self) -> float:
        return self.caught_after_gain / self.events if self.events else math.nan

    @property
    def false_per_month(self) -> float:
        return self.false / self.months if self.months else math.nan


def score(runs: list[Run], starts_of: Any) -> Score:
    events = caught = caught_after = false = 0
    free_days = 0
    misses, per_patient, delays = [], [], []
    for run in runs:
        starts = starts_of(run)
        ev = run.event
        inside: set[int] = set()
        if ev is not None:
            events += 1
            inside = set(range(ev.onset, ev.end + AFTER_EVENT_DAYS + 1))
            hits = [s for s in starts if ev.onset <= s <= ev.end]
            first = min(hits) if hits else None
            if first is not None and first <= ev.onset + WITHIN_DAYS:
                caught += 1
            if first is not None and first <= ev.onset + ev.ramp_days - 1 + WITHIN_DAYS:
                caught_after += 1
            if first is not None:
                delays.append(first - ev.onset)
            if first is None or first > ev.onset + WITHIN_DAYS:
                window = range(ev.onset, ev.onset + WITHIN_DAYS + 1)
                misses.append(
                    {
                        "patient": run.index,
                        "gain_kg": ev.gain_kg,
                        "ramp_days": ev.ramp_days,
                        "water_sd_kg": round(run.water_sd, 2),
                        "weighed_in_window": sum(1 for k in run.weighed if k in window),
                        "alert_day": None if first is None else first - ev.onset,
                        "scores": [round(run.scores[k], 1) for k in window if k in run.scores],
                    }
                )
        wrong = [s for s in starts if s not in inside]
        false += len(wrong)
        free_days += run.days - len(inside & set(range(run.days)))
        per_patient.append(
            {
                "patient": run.index,
                "false_alerts": len(wrong),
                "water_sd_kg": round(run.water_sd, 2),
                "days": wrong,
            }
        )
    worst = sorted(per_patient, key=lambda p: -p["false_alerts"])[:5]
    return Score(events, caught, caught_after, false, free_days / 30.0, misses, worst, delays)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tune", type=int, default=60, help="tuning patients")
    parser.add_argument("--held-out", type=int, default=100, help="held-out patients")
    parser.add_argument("--days", type=int, default=150, help="days each patient lives")
    parser.add_argument("--tune-seed", type=int, default=3101)
    parser.add_argument("--held-out-seed", type=int, default=3102)
    args = parser.parse_args()

    tuning = live(args.tune, args.tune_seed, args.days, "tuning")
    grid = {
        (sd, ecf): score(tuning, lambda r, sd=sd, ecf=ecf: core_starts(r, sd, ecf))
        for sd in SD_GRID
        for ecf in ECF_GRID
    }
    fit = [key for key, s in grid.items() if s.false_per_month <= FALSE_MARGIN]
    # the most caught; among as many, the fewest false alerts
    ranked = sorted(fit, key=lambda k: (-grid[k].catch, -grid[k].catch_after_gain,
                                        grid[k].false_per_month, k))  # fmt: skip
    frozen_sd, frozen_ecf = ranked[0]
    shown = [*ranked[:10], *(k for k in grid if k[1] == ECF_GRID[-1] and k[0] in (2.5, 3.0))]
    shown += [k for k in grid if k[0] == OFF and k not in shown]
    rows = [
        (sd, ecf, f"{grid[sd, ecf].catch:.0%}", f"{grid[sd, ecf].catch_after_gain:.0%}",
         round(grid[sd, ecf].false_per_month, 2))
        for sd, ecf in dict.fromkeys(shown)
    ]  # fmt: skip
    headers = ["CUSUM (sd)", "ECF rise (kg)", "caught <= 3 d of onset", "<= 3 d of full gain",
               "false / patient-month"]  # fmt: skip
    print("tuning (best first; 50 sd / 20 kg: that half off):")
    print(table(headers, rows))
    print(
        f"frozen: CUSUM {frozen_sd} sd (slack {rules.CUSUM_SLACK_SD} sd), ECF rise {frozen_ecf} kg"
    )

    os.environ["APP_ALERT_FLUID_SHIFT_SD"] = str(frozen_sd)
    os.environ["APP_ALERT_FLUID_SHIFT_ECF_KG"] = str(frozen_ecf)
    get_settings.cache_clear()
    held = live(args.held_out, args.held_out_seed, args.days, "held out")
    stored = score(held, lambda r: r.alert_starts)
    core = score(held, lambda r: core_starts(r, frozen_sd, frozen_ecf))
    print(
        f"held out ({args.held_out} patients, {stored.events} events, "
        f"{stored.months:.1f} event-free patient-months), stored alerts of the write path:"
    )
    print(
        f"  caught within {WITHIN_DAYS} days of onset: {stored.caught}/{stored.events} = "
        f"{stored.catch:.1%}; within {WITHIN_DAYS} days of the full gain: "
        f"{stored.catch_after_gain:.1%}"
    )
    print(f"  false alerts: {stored.false} = {stored.false_per_month:.2f} per patient-month")
    print(
        f"  delay from onset (days): median {np.median(stored.delays) if stored.delays else math.nan}, "
        f"max {max(stored.delays) if stored.delays else None}"
    )
    print(
        f"  the core rule over the same stored scores: {core.catch:.1%}, "
        f"{core.false_per_month:.2f} false / patient-month"
    )
    print("worst misses:", *stored.misses[:8], sep="\n  ")
    print("most false alerts:", *stored.worst_false, sep="\n  ")
    write_json(
        "fluid_alerts",
        {
            "args": vars(args),
            "frozen_sd": frozen_sd,
            "frozen_ecf_kg": frozen_ecf,
            "cusum_slack_sd": rules.CUSUM_SLACK_SD,
            "tuning": {
                f"{sd}/{ecf}": {
                    "catch": s.catch,
                    "catch_after_gain": s.catch_after_gain,
                    "false_per_month": s.false_per_month,
                }
                for (sd, ecf), s in grid.items()
            },
            "held_out": {
                "events": stored.events,
                "caught": stored.caught,
                "catch": stored.catch,
                "catch_after_gain": stored.catch_after_gain,
                "false": stored.false,
                "patient_months": stored.months,
                "false_per_month": stored.false_per_month,
                "delays": stored.delays,
                "misses": stored.misses,
                "worst_false": stored.worst_false,
                "core_catch": core.catch,
                "core_false_per_month": core.false_per_month,
            },
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
