"""Use case: a synthetic population lived through the service's own use cases (issue 18 item 6).

Each patient of :mod:`app.core.population` is a subject on a temporary SQLite database: its
day logs go through ``logs.put_day`` (one write per day, as a phone posts them), its DXA results
through ``logs.add_measurement``, and the advice it lives by is the recommendation each write
returns, told in what it logs. Afterwards its stored estimates are held against its truth,
beside the paper's observer fed the same logs at face value (:func:`run`); :func:`summary`
pools the figures of the acceptance list.
"""

from __future__ import annotations

import math
import tempfile
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np

from app.core import observer, population
from app.core.allocation import Allocator
from app.db import migrations, repository
from app.db.session import build_engine, build_sessionmaker
from app.schemas.day import DayPut
from app.schemas.measurement import MeasurementCreate
from app.schemas.subject import SubjectCreate
from app.services import auth, estimation, logs, subjects
from app.services.idempotency import Replay

CLINICAL_FLOOR_KCAL = 1200.0
LOSS_SHARE = 0.08  # each plan: lose 8% of the baseline weight by day 180
DELTA_MAX = 10.0


@dataclass(frozen=True, slots=True)
class PatientRun:
    """One patient's run: truth and stored estimates per morning (days 0 .. D), advice per day.

    Arrays: ``truth`` (D + 1, 3); ``estimate``, ``low``, ``high`` (D + 1, 4) for F, L, ECF and
    body mass; ``filter_fat`` the filter's own fat; ``plain_fat`` the paper's observer fed the
    logs at face value (unlogged days: the advice told); ``bias``, ``true_bias`` (D + 1,);
    ``advice`` (D, 2): intake told (kcal/day) and delta; ``status`` per day.
    """

    patient: population.Patient
    plant: str
    truth: np.ndarray
    estimate: np.ndarray
    low: np.ndarray
    high: np.ndarray
    filter_fat: np.ndarray
    plain_fat: np.ndarray
    bias: np.ndarray
    true_bias: np.ndarray
    advice: np.ndarray
    status: list[str]
    active_bounds: list[list[str]]
    ei_bounds: tuple[float, float]
    target_kg: float
    nan_count: int


def run(
    patients: Sequence[population.Patient],
    plant: population.PlantName = "paper",
    days: int = 180,
    progress: Callable[[int, int], None] | None = None,
) -> list[PatientRun]:
    """Live ``patients`` for ``days`` days through the service on a temporary SQLite file."""
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'population.db'}"
        migrations.upgrade_head(url)
        engine = build_engine(url)
        allocator = Allocator()
        try:
            with build_sessionmaker(engine)() as session:
                principal, _ = auth.create_token(session, "clinician", "population")
                owner_id = principal.id
                for i, patient in enumerate(patients):
                    out.append(_run_patient(session, owner_id, patient, plant, days, allocator))
                    if progress is not None:
                        progress(i + 1, len(patients))
        finally:
            engine.dispose()
    return out


def _run_patient(
    session: Any,
    owner_id: uuid.UUID,
    patient: population.Patient,
    plant: population.PlantName,
    days: int,
    allocator: Allocator,
) -> PatientRun:
    person = population.Person(patient, plant)
    base_date = datetime.now(UTC).date() - timedelta(days=days + 1)
    rng = np.random.default_rng([patient.seed, 1])
    # the baseline fat from a DXA on day 0, with its error; the intake a clinic's figure
    fat0 = round(patient.fat + float(rng.normal(0.0, population.DXA_SD_KG)), 1)
    target = round(patient.weight * (1.0 - LOSS_SHARE), 1)
    ei_bounds = (CLINICAL_FLOOR_KCAL, patient.intake)
    payload = SubjectCreate.model_validate(
        {
            "external_id": f"population-{patient.index}-{uuid.uuid4().hex[:6]}",
            "sex": patient.sex,
            "height_cm": round(patient.height_m * 100.0, 1),
            "baseline": {
                "date": base_date.isoformat(),
                "weight_kg": patient.weight,
                "fat_mass_kg": fat0,
                "energy_intake_kcal": patient.intake,
                "activity_delta": 0.0,
            },
            "plan": {
                "output": "body_mass",
                "controller": "allocation_fl",
                "target_kg": target,
                "target_date": (base_date + timedelta(days=days)).isoformat(),
                "initial_slope_kg_per_day": 0.0,
                "bounds": {
                    "energy_intake_kcal": {"min": ei_bounds[0], "max": ei_bounds[1]},
                    "activity_delta": {"min": 0.0, "max": DELTA_MAX},
                },
            },
        }
    )
    owner = repository.get_principal(session, owner_id)
    assert owner is not None
    created = subjects.create_subject(session, owner, payload, None)
    assert not isinstance(created, Replay)
    sid = created[0].id
    truth = np.empty((days + 1, 3))
    advice = np.empty((days, 2))
    status: list[str] = []
    bounds: list[list[str]] = []
    told = (patient.intake * (1.0 - patient.under_report), 0.0)  # day 0: as usual
    raw: list[observer.DayInput] = []
    told_by_day: dict[int, tuple[float, float]] = {}
    meas: list[observer.Measurement] = []
    true_bias = np.full(days + 1, math.nan)
    for k in range(days):
        truth[k] = person.x
        true_bias[k] = person.true_bias(k)
        weight, dxa = person.morning(k)
        if dxa is not None:
            subject, owner = _load(session, sid, owner_id)
            dxa_in = MeasurementCreate(date=base_date + timedelta(days=k), method="dxa",
                                       fat_mass_kg=dxa)  # fmt: skip
            logs.add_measurement(session, owner, subject, dxa_in, allocator, None)
            meas.append(observer.Measurement(k, F=dxa))
        advice[k] = told
        told_by_day[k] = told
        day = person.live(*told)
        raw.append(observer.DayInput(k, weight, day.intake, day.delta))
        subject, owner = _load(session, sid, owner_id)
        log = DayPut(weight_kg=weight, energy_intake_kcal=day.intake, activity_delta=day.delta)
        response = logs.put_day(session, owner, subject, base_date + timedelta(days=k), log,
                                allocator)  # fmt: skip
        rec = response.recommendation
        assert rec is not None
        status.append(rec.status)
        bounds.append(list(rec.active_bounds))
        told = (rec.energy_intake_kcal, rec.activity_delta)
    truth[days] = person.x
    true_bias[days] = person.true_bias(days)
    rows = repository.list_estimates(session, sid)
    assert len(rows) == days + 1, (len(rows), days)
    est = np.array([[r.fat_mass_kg, r.lean_mass_kg, r.ecf_kg, r.weight_kg] for r in rows])
    low = np.array([[r.fat_mass_low_kg, r.lean_mass_low_kg, r.ecf_low_kg, r.weight_low_kg]
                    for r in rows], dtype=np.float64)  # fmt: skip
    high = np.array([[r.fat_mass_high_kg, r.lean_mass_high_kg, r.ecf_high_kg, r.weight_high_kg]
                     for r in rows], dtype=np.float64)  # fmt: skip
    bias = np.array([r.intake_bias_kcal for r in rows], dtype=np.float64)
    filter_fat = np.array([(r.filter_state or [0.0, math.nan])[1] for r in rows], dtype=float)
    subject, _ = _load(session, sid, owner_id)
    plan = repository.current_plan(session, sid)
    model = estimation.control_model(subject, plan)
    plain = observer.replay(model, estimation.GAINS, raw, meas, days, told_by_day)
    numbers = np.concatenate([est.ravel(), low.ravel(), high.ravel(), bias, advice.ravel()])
    return PatientRun(
        patient=patient, plant=plant, truth=truth, estimate=est, low=low, high=high,
        filter_fat=filter_fat, plain_fat=np.array([e.F for e in plain]), bias=bias,
        true_bias=true_bias, advice=advice, status=status, active_bounds=bounds,
        ei_bounds=ei_bounds, target_kg=target,
        nan_count=int(np.count_nonzero(~np.isfinite(numbers))),
    )  # fmt: skip


def _load(session: Any, sid: uuid.UUID, owner_id: uuid.UUID) -> tuple[Any, Any]:
    subject = repository.get_subject(session, sid)
    owner = repository.get_principal(session, owner_id)
    assert subject is not None
    assert owner is not None
    return subject, owner


def summary(runs: Sequence[PatientRun], bias_day: int = 60) -> dict[str, Any]:
    """The pooled figures of issue 18's acceptance list for one plant."""
    d = len(runs[0].truth) - 1
    late = slice(91, d + 1)
    sq: dict[str, list[float]] = {"service": [], "plain": [], "filter": []}
    bias_err: list[float] = []
    covered: list[bool] = []
    cover_by: dict[str, list[bool]] = {n: [] for n in ("fat", "lean", "ecf", "weight")}
    plan_err: list[float] = []
    d_ei: list[float] = []
    d_delta: list[float] = []
    out_of_bounds = saturated = nan = 0
    for r in runs:
        F = r.truth[:, 0]
        sq["service"] += list((r.estimate[late, 0] - F[late]) ** 2)
        sq["plain"] += list((r.plain_fat[late] - F[late]) ** 2)
        sq["filter"] += list((r.filter_fat[late] - F[late]) ** 2)
        bias_err.append(float(r.bias[bias_day] - r.true_bias[bias_day]))
        truth4 = np.column_stack([r.truth, r.truth.sum(axis=1)])
        inside = (r.low[90:] <= truth4[90:]) & (truth4[90:] <= r.high[90:])
        covered += list(inside.ravel())
        for j, name in enumerate(cover_by):
            cover_by[name] += list(inside[:, j])
        plan_err.append(float(r.truth[d].sum() - r.target_kg))
        lo, hi = r.ei_bounds
        ei, delta = r.advice[1:, 0], r.advice[1:, 1]
        out_of_bounds += int(np.count_nonzero(
            (ei < max(lo, CLINICAL_FLOOR_KCAL) - 1e-6) | (ei > hi + 1e-6)
            | (delta < -1e-9) | (delta > DELTA_MAX + 1e-9)
        ))  # fmt: skip
        saturated += sum(s == "saturated" for s in r.status)
        d_ei += list(np.abs(np.diff(ei)))
        d_delta += list(np.abs(np.diff(delta)))
        nan += r.nan_count
    berr = np.abs(np.array(bias_err))
    n_days = len(runs) * len(runs[0].status)
    return {
        "patients": len(runs),
        "plant": runs[0].plant,
        "fat_rms_days_91_180_kg": {k: float(np.sqrt(np.mean(v))) for k, v in sq.items()},
        "bias_error_day_60_kcal": {
            "within_150_share": float(np.mean(berr < 150.0)),
            "median_abs": float(np.median(berr)),
            "p90_abs": float(np.quantile(berr, 0.9)),
        },
        "coverage_90_after_first_dxa": {
            "pooled": float(np.mean(covered)),
            **{k: float(np.mean(v)) for k, v in cover_by.items()},
        },
        "weight_at_plan_date_minus_target_kg": {
            "mean": float(np.mean(plan_err)),
            "mean_abs": float(np.mean(np.abs(plan_err))),
            "within_1_5_share": float(np.mean(np.abs(plan_err) <= 1.5)),
        },
        "advice": {
            "days_out_of_bounds": out_of_bounds,
            "saturated_share": saturated / n_days,
            "mean_daily_change_kcal": float(np.mean(d_ei)),
            "mean_daily_change_delta": float(np.mean(d_delta)),
        },
        "nan_count": nan,
    }


def summary_text(summaries: dict[str, dict[str, Any]], out: Path) -> str:
    """A one-screen summary of :func:`summary` per plant."""
    lines = []
    for plant, s in summaries.items():
        rms = s["fat_rms_days_91_180_kg"]
        bias = s["bias_error_day_60_kcal"]
        cov = s["coverage_90_after_first_dxa"]
        plan = s["weight_at_plan_date_minus_target_kg"]
        adv = s["advice"]
        lines += [
            f"{plant} plant, {s['patients']} patients ({s.get('seconds', '?')} s):",
            f"  fat RMS days 91-180: {rms['service']:.2f} kg with the bias state, "
            f"{rms['plain']:.2f} kg observer fed the logs as logged, "
            f"{rms['filter']:.2f} kg the filter's own mean (target <= 1.0)",
            f"  bias within 150 kcal/day on day 60: {bias['within_150_share']:.0%} "
            f"(median |error| {bias['median_abs']:.0f} kcal/day; target 80%)",
            f"  90% coverage after the first DXA: {cov['pooled']:.1%} pooled (fat "
            f"{cov['fat']:.1%}, lean {cov['lean']:.1%}, ECF {cov['ecf']:.1%}, weight "
            f"{cov['weight']:.1%}; target 85-95%)",
            f"  weight at the plan's date - target: mean {plan['mean']:+.2f} kg, within 1.5 kg "
            f"{plan['within_1_5_share']:.0%}",
            f"  advice: {adv['days_out_of_bounds']} days out of bounds, saturated "
            f"{adv['saturated_share']:.0%}, mean daily change {adv['mean_daily_change_kcal']:.0f} "
            f"kcal and {adv['mean_daily_change_delta']:.2f} delta",
            f"  NaN: {s['nan_count']}",
        ]
    lines.append(f"written to {out}")
    return "\n".join(lines)
