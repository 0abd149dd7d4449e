"""Use cases that call the core for a stored subject: observer replay and the next-day advice.

Rows become core types in the small mappers at the top; nothing here commits (the calling use
case commits once). Days are counted from the subject's baseline date (day 0).
"""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import date, timedelta
from functools import lru_cache
from typing import Any

import numpy as np
from sqlalchemy import insert
from sqlalchemy.orm import Session

from app.core import advisor, observer
from app.core.allocation import Allocator
from app.core.control import DeltaBounds
from app.core.model import ControlModel
from app.core.parameters import Baseline, ModelParameters, ObserverGains
from app.core.trajectory import CubicReference
from app.db import models, repository

MODEL_VERSION = "bodycomp-core/1"
PARAMS = ModelParameters()
GAINS = ObserverGains()
# The a+bF fit covers the fat range a plan traverses: from 40% below the smaller of the
# baseline fat and target to 20% above the larger (see docs/decisions).
_FIT_MARGIN = (0.6, 1.2)


# mappers: rows -> core


def baseline_of(subject: models.Subject) -> Baseline:
    return Baseline(
        F=subject.baseline_fat_mass_kg,
        L=subject.baseline_lean_mass_kg,
        ECF=subject.baseline_ecf_kg,
        EI=subject.baseline_energy_intake_kcal,
        delta=subject.baseline_activity_delta,
    )


def control_model(subject: models.Subject, plan: models.Plan | None) -> ControlModel:
    base = baseline_of(subject)
    target_fat = base.F
    if plan is not None:
        target_fat = (
            plan.target_kg if plan.output == "fat_mass" else base.F * plan.target_kg / base.weight
        )
    low = max(1.0, _FIT_MARGIN[0] * min(base.F, target_fat))
    high = _FIT_MARGIN[1] * max(base.F, target_fat)
    return _fitted(base, low, high)


@lru_cache(maxsize=4096)
def _fitted(base: Baseline, low: float, high: float) -> ControlModel:
    # the least-squares fit is the same for the same subject and plan: compute it once
    return ControlModel.fitted(PARAMS, base, low, high)


def day_index(subject: models.Subject, day: date) -> int:
    return (day - subject.baseline_date).days


def date_of(subject: models.Subject, day: int) -> date:
    return subject.baseline_date + timedelta(days=day)


def _delta_of(log: Any, weight: float | None) -> float | None:
    delta: float | None = log.activity_delta
    kcal: float | None = log.physical_activity_kcal
    if delta is None and kcal is not None and weight:
        delta = kcal / weight
    return delta


def day_inputs(
    subject: models.Subject, logs: Sequence[Any], weight: float | None = None
) -> list[observer.DayInput]:
    """Logged days (ORM rows or column rows) as observer inputs; activity in kcal becomes delta
    over that day's weight, or the latest before it (``weight`` carries it into the first)."""
    out = []
    base_date = subject.baseline_date
    weight = subject.baseline_weight_kg if weight is None else weight
    for log in logs:
        weight = log.weight_kg if log.weight_kg is not None else weight
        out.append(
            observer.DayInput(
                day=(log.date - base_date).days,
                weight=log.weight_kg,
                EI=log.energy_intake_kcal,
                delta=_delta_of(log, weight),
            )
        )
    return out


def core_measurements(
    subject: models.Subject, rows: Sequence[models.Measurement]
) -> list[observer.Measurement]:
    return [
        observer.Measurement(day=day_index(subject, m.date), F=m.fat_mass_kg, L=m.lean_mass_kg)
        for m in rows
    ]


def from_row(subject: models.Subject, row: Any) -> observer.StateEstimate:
    """A stored estimate (ORM row or ``repository.estimate_rows`` row) in core terms."""
    return _estimate(subject.baseline_date, row)


def _estimate(base_date: date, row: Any) -> observer.StateEstimate:
    return observer.StateEstimate(
        day=(row.date - base_date).days,
        F=row.fat_mass_kg,
        L=row.lean_mass_kg,
        ECF=row.ecf_kg,
        measured_weight=row.measured_weight_kg,
        q=row.q,
        days_since_measurement=row.days_since_dxa,
        inputs_assumed=row.inputs_assumed,
        weight_residual=row.weight_residual_kg,
    )


def _to_row(subject_id: uuid.UUID, d: date, est: observer.StateEstimate) -> dict[str, Any]:
    return {
        "subject_id": subject_id,
        "date": d,
        "fat_mass_kg": est.F,
        "lean_mass_kg": est.L,
        "ecf_kg": est.ECF,
        "weight_kg": est.weight,
        "measured_weight_kg": est.measured_weight,
        "days_since_dxa": est.days_since_measurement,
        "inputs_assumed": est.inputs_assumed,
        "q": est.q,
        "weight_residual_kg": est.weight_residual,
    }


@dataclass(frozen=True, slots=True)
class History:
    """A subject's stored history in core terms."""

    logs: list[observer.DayInput]
    measurements: list[observer.Measurement]
    assumed: dict[int, tuple[float, float]]
    last_day: int  # the advised day: the morning after the latest log


def last_day(session: Session, subject: models.Subject) -> int:
    """The advised day: the morning after the latest log or measurement (day 1 without any)."""
    latest = repository.last_logged_date(session, subject.id)
    return (0 if latest is None else day_index(subject, latest)) + 1


def load_history(session: Session, subject: models.Subject, from_day: int = 0) -> History:
    """The history from ``from_day`` on (all measurements: the latest before counts)."""
    from_date = date_of(subject, from_day) if from_day > 0 else None
    carry = None
    if from_date is not None:
        carry = repository.latest_weight_on_or_before(
            session, subject.id, from_date - timedelta(days=1)
        )
    logs = day_inputs(subject, repository.day_input_rows(session, subject.id, from_date), carry)
    meas = core_measurements(subject, repository.list_measurements(session, subject.id))
    base_date = subject.baseline_date
    # versions come oldest first, so the newest issued for a day wins
    assumed = {
        (row.date - base_date).days: (row.energy_intake_kcal, row.activity_delta)
        for row in repository.issued_input_rows(session, subject.id, from_date)
    }
    return History(logs, meas, assumed, last_day(session, subject))


def replay_all(
    subject: models.Subject, plan: models.Plan | None, history: History
) -> list[observer.StateEstimate]:
    """The observer over the whole history from the baseline (the reference for replays)."""
    return observer.replay(
        control_model(subject, plan), GAINS, history.logs, history.measurements,
        history.last_day, history.assumed,
    )  # fmt: skip


def stored_estimates(
    session: Session, subject: models.Subject, plan: models.Plan | None
) -> list[observer.StateEstimate]:
    """The stored estimates in core terms, or a fresh replay when they do not reach the advised
    day (a subject with no logs yet)."""
    base_date = subject.baseline_date
    # positional unpacking of the column rows: a year of them converts in under a millisecond
    estimates = [
        observer.StateEstimate((d - base_date).days, F, L, E, mw, q, ds, assumed, res)
        for d, F, L, E, mw, q, ds, assumed, res in repository.estimate_rows(session, subject.id)
    ]
    if not estimates or estimates[-1].day != last_day(session, subject):
        estimates = replay_all(subject, plan, load_history(session, subject))
    return estimates


def refresh(
    session: Session, subject: models.Subject, from_date: date, allocator: Allocator | None
) -> None:
    """Re-run the observer from ``from_date`` and replace the stored estimates from there on.

    The estimate of a morning depends on the day before (its inputs) and its own weight, so the
    replay resumes from the stored estimate of the day before ``from_date``, reading only the
    history from there on.
    """
    plan = repository.current_plan(session, subject.id)
    start_day = max(0, day_index(subject, from_date) - 1)
    start = None
    if start_day > 0:
        day = date_of(subject, start_day)
        rows = repository.estimate_rows(session, subject.id, day, day)
        start = from_row(subject, rows[0]) if rows else None
    if start is None:
        start_day = 0
    history = load_history(session, subject, start_day)
    estimates = observer.replay(
        control_model(subject, plan), GAINS, history.logs, history.measurements,
        history.last_day, history.assumed, start=start,
    )  # fmt: skip
    # a resumed replay re-emits its starting morning unchanged; keep the stored row
    first_new = start_day + 1 if start is not None else 0
    repository.delete_estimates_from(session, subject.id, date_of(subject, first_new))
    rows_new = [
        _to_row(subject.id, date_of(subject, e.day), e) for e in estimates if e.day >= first_new
    ]
    if rows_new:
        session.execute(insert(models.Estimate), rows_new)


def plan_spec(
    subject: models.Subject, plan: models.Plan, estimates: Sequence[observer.StateEstimate]
) -> advisor.PlanSpec:
    """The stored plan in core terms; it starts on its creation day from the output then."""
    start_date = subject.baseline_date if plan.version == 1 else plan.created_at.date()
    start_day = max(0, min(day_index(subject, start_date), estimates[-1].day))
    ys = advisor.output_series(plan.output, estimates)  # type: ignore[arg-type]
    y0 = ys[start_day - estimates[0].day] if start_day >= estimates[0].day else ys[0]
    horizon = max(1, day_index(subject, plan.target_date) - start_day)
    reference = CubicReference(y0, plan.initial_slope_kg_per_day, plan.target_kg, 0.0,
                               float(horizon), float(start_day))  # fmt: skip
    return advisor.PlanSpec(
        output=plan.output,  # type: ignore[arg-type]
        controller=plan.controller,  # type: ignore[arg-type]
        reference=reference,
        ei_min=plan.ei_min,
        ei_max=plan.ei_max,
        delta_bounds=DeltaBounds(plan.delta_min, plan.delta_max),
    )


def applied_on(session: Session, subject: models.Subject, day: int) -> tuple[float, float]:
    """The inputs that drove ``day``: as logged, else the newest recommendation issued for it,
    else the baseline intake and activity."""
    base = baseline_of(subject)
    d = date_of(subject, day)
    ei, delta = base.EI, base.delta
    issued = repository.latest_recommendation(session, subject.id, d) if day >= 0 else None
    if issued is not None:
        ei, delta = issued.energy_intake_kcal, issued.activity_delta
    log = repository.get_day(session, subject.id, d)
    if log is not None:
        weight = log.weight_kg or repository.latest_weight_on_or_before(session, subject.id, d)
        logged_delta = _delta_of(log, weight or base.weight)
        ei = log.energy_intake_kcal if log.energy_intake_kcal is not None else ei
        delta = logged_delta if logged_delta is not None else delta
    return ei, delta


def current_recommendation(
    session: Session, subject: models.Subject, allocator: Allocator | None
) -> models.Recommendation:
    """The recommendation for the day after the latest log: the stored record if its inputs are
    unchanged, else a newly issued version. Callers hold the subject's write lock and commit."""
    plan = repository.current_plan(session, subject.id)
    if plan is None:
        raise LookupError("subject has no plan")
    estimates = stored_estimates(session, subject, plan)
    advised = estimates[-1].day
    previous = applied_on(session, subject, advised - 1)
    applied = {advised - 1: previous}
    spec = plan_spec(subject, plan, estimates)
    fingerprint = _fingerprint(plan, estimates, previous)
    day = date_of(subject, advised)
    latest = repository.latest_recommendation(session, subject.id, day)
    if latest is not None and latest.inputs_fingerprint == fingerprint:
        return latest
    advice = advisor.advise(control_model(subject, plan), spec, estimates, applied, allocator)
    last = estimates[-1]
    rec = models.Recommendation(
        subject_id=subject.id,
        date=day,
        version=1 if latest is None else latest.version + 1,
        energy_intake_kcal=advice.energy_intake,
        activity_delta=advice.delta,
        physical_activity_kcal=advice.physical_activity,
        reference_kg=advice.reference,
        output_kg=advice.output,
        controller=advice.controller,
        status=advice.status,
        active_bounds=list(advice.active_bounds),
        residual_slope_kg_per_day=advice.residual_slope,
        inputs_fingerprint=fingerprint,
        inputs={
            "plan_id": str(plan.id),
            "plan_version": plan.version,
            "estimate": {
                "fat_mass_kg": last.F,
                "lean_mass_kg": last.L,
                "ecf_kg": last.ECF,
                "measured_weight_kg": last.measured_weight,
            },
            "previous_inputs": list(previous),
            "reference_slope_kg_per_day": spec.reference.slope(advised),
            "bounds": _bounds_dict(advice.limits),
        },
        model_version=MODEL_VERSION,
    )
    session.add(rec)
    session.flush()
    return rec


def _bounds_dict(limits: tuple[float, float, float, float]) -> dict[str, dict[str, float]]:
    return {
        "energy_intake_kcal": {"min": limits[0], "max": limits[1]},
        "activity_delta": {"min": limits[2], "max": limits[3]},
    }


def _fingerprint(
    plan: models.Plan,
    estimates: Sequence[observer.StateEstimate],
    previous: tuple[float, float],
) -> str:
    """A hash of everything the advice depends on: the plan version, the model, the estimated
    history (controller memories come from it) and the inputs applied the day before."""
    digest = hashlib.sha256(f"{plan.id}|{MODEL_VERSION}|{previous!r}".encode())
    nan = float("nan")
    table = [
        (e.day, e.F, e.L, e.ECF, nan if e.measured_weight is None else e.measured_weight)
        for e in estimates
    ]
    digest.update(np.asarray(table, dtype=np.float64).tobytes())
    return digest.hexdigest()


def estimate_dict(row: models.Estimate) -> dict[str, Any]:
    """The public shape of a stored estimate."""
    return {
        "date": row.date.isoformat(),
        "fat_mass_kg": row.fat_mass_kg,
        "lean_mass_kg": row.lean_mass_kg,
        "ecf_kg": row.ecf_kg,
        "weight_kg": row.weight_kg,
        "measured_weight_kg": row.measured_weight_kg,
        "days_since_dxa": row.days_since_dxa,
        "inputs_assumed": row.inputs_assumed,
    }


def recommendation_dict(rec: models.Recommendation) -> dict[str, Any]:
    """The public shape of an issued recommendation."""
    return {
        "id": str(rec.id),
        "date": rec.date.isoformat(),
        "version": rec.version,
        "energy_intake_kcal": rec.energy_intake_kcal,
        "activity_delta": rec.activity_delta,
        "physical_activity_kcal": rec.physical_activity_kcal,
        "reference_kg": rec.reference_kg,
        "output_kg": rec.output_kg,
        "controller": rec.controller,
        "status": rec.status,
        "active_bounds": list(rec.active_bounds),
        "bounds": rec.inputs.get("bounds"),
        "residual_slope_kg_per_day": rec.residual_slope_kg_per_day,
        "model_version": rec.model_version,
        "issued_at": rec.issued_at.isoformat(),
    }


def day_response_extras(
    session: Session, subject: models.Subject, day: date, allocator: Allocator | None
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The stored estimate for ``day`` and the next recommendation, for a day write's response."""
    rows = repository.list_estimates(session, subject.id, day, day)
    estimate = estimate_dict(rows[0]) if rows else None
    try:
        recommendation = current_recommendation(session, subject, allocator)
    except LookupError:  # no plan yet
        return estimate, None
    return estimate, recommendation_dict(recommendation)
