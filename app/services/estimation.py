"""Use cases that call the core for a stored subject: observer replay and the next-day advice.

Rows become core types in the small mappers at the top; nothing here commits (the calling use
case commits once). Days are counted from the subject's baseline date (day 0).
"""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from datetime import date, timedelta
from functools import lru_cache
from typing import Any, cast

from sqlalchemy.orm import Session

from app.core import (
    advisor,
    energy_scale,
    explanation,
    intake_bias,
    observer,
    priors,
    reasons,
    vocabulary,
)
from app.core.allocation import Allocator
from app.core.control import DeltaBounds
from app.core.errors import ParameterError
from app.core.model import ControlModel
from app.core.parameters import Baseline, ModelParameters, ObserverGains
from app.core.trajectory import CubicReference
from app.db import models, repository
from app.db.base import utcnow
from app.services import instruments, webhooks
from app.settings import Settings, get_settings

MODEL_VERSION = "bodycomp-core/1"
PARAMS = ModelParameters()
GAINS = ObserverGains()
# the intake-bias filter's noise model: its defaults are the sourced ones (decision 0023)
NOISE = intake_bias.FilterNoise()
# The a+bF fit covers the fat range a plan traverses: from 40% below the smaller of the
# baseline fat and target to 20% above the larger (see docs/decisions).
_FIT_MARGIN = (0.6, 1.2)


# mappers: rows -> core


def baseline_of(subject: models.Subject) -> Baseline:
    """The subject's baseline in core terms; its intake is the maintenance of the subject's
    energy scale (decision 0026), what the model's body holds its weight at."""
    return _baseline(
        subject.baseline_fat_mass_kg,
        subject.baseline_lean_mass_kg,
        subject.baseline_ecf_kg,
        energy_scale_of(subject).maintenance,
        subject.baseline_activity_delta,
    )


def energy_scale_of(subject: models.Subject) -> energy_scale.EnergyScale:
    """The subject's stored energy scale; a subject from before it (migration 0011) took its
    given intake as measured, and an estimated one as the reference without a bias prior."""
    if subject.maintenance_kcal is not None:
        return energy_scale.EnergyScale(
            source=subject.energy_intake_source or "measured",  # type: ignore[arg-type]
            maintenance=subject.maintenance_kcal,
            maintenance_sd=subject.maintenance_sd_kcal or 0.0,
            bias=subject.intake_bias_prior_kcal or 0.0,
            bias_sd=subject.intake_bias_prior_sd_kcal or energy_scale.MEASURED_LOG_BIAS_SD_KCAL,
        )
    return energy_scale.energy_scale("measured", subject.baseline_energy_intake_kcal, None)


def ecf_source_of(subject: models.Subject) -> priors.EcfSource:
    """How the baseline ECF was obtained (a subject from before migration 0011: measured, or
    the fixed share when derived)."""
    if subject.ecf_source is not None:
        return subject.ecf_source  # type: ignore[return-value]
    return "fixed_share" if subject.ecf_derived else "measured"


def prior_of(
    subject: models.Subject, measurements: Sequence[observer.Measurement]
) -> intake_bias.Prior:
    """The filter's prior by the sources of the subject's baseline (``app.core.priors``); a
    fat that a measurement on the baseline morning brings is not counted twice."""
    measured_on_day0 = any(m.day == 0 for m in measurements)
    fat: priors.FatSource = "estimated" if subject.fat_estimated or measured_on_day0 else "measured"
    return priors.prior_by_source(
        subject.baseline_fat_mass_kg, subject.baseline_lean_mass_kg, subject.baseline_ecf_kg,
        subject.baseline_weight_kg, fat=fat, ecf=ecf_source_of(subject),
        lean_measured=not subject.lean_derived, scale=energy_scale_of(subject), noise=NOISE,
    )  # fmt: skip


# core values are immutable and their checks cost more than a lookup: each one is built once
# per distinct set of values (a write builds the same baseline and plan again and again)
@lru_cache(maxsize=4096)
def _baseline(F: float, L: float, ECF: float, EI: float, delta: float) -> Baseline:
    return Baseline(F=F, L=L, ECF=ECF, EI=EI, delta=delta)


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


def core_measurements(subject: models.Subject, rows: Sequence[Any]) -> list[observer.Measurement]:
    """Measurements (ORM rows or ``repository.measurement_rows``) as observer inputs."""
    return [
        observer.Measurement(day=day_index(subject, m.date), F=m.fat_mass_kg, L=m.lean_mass_kg)
        for m in rows
    ]


def _estimate(base_date: date, row: Any) -> observer.StateEstimate:
    """The observer's state of a stored estimate, as the repository's state rows
    (``_STATE_COLUMNS``) name it."""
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


def _to_row(
    subject_id: uuid.UUID,
    d: date,
    est: observer.StateEstimate,
    memory: float | None,
    extra: dict[str, Any],
    state: list[float | None] | None,
) -> dict[str, Any]:
    return {
        "subject_id": subject_id,
        "date": d,
        **_observer_fields(est),
        "q": est.q,
        "weight_residual_kg": est.weight_residual,
        "controller_memory": memory,
        **extra,
        "filter_state": state,
        "model_version": MODEL_VERSION,  # which model made the row (bodycomp reestimate)
    }


# the public fields of an estimate that the intake-bias filter gives (stored columns of that
# name): the served compartments with their intervals, the bias and the adherence
UNCERTAINTY_FIELDS = (
    "fat_mass_kg", "fat_mass_low_kg", "fat_mass_high_kg",
    "lean_mass_kg", "lean_mass_low_kg", "lean_mass_high_kg",
    "ecf_kg", "ecf_low_kg", "ecf_high_kg", "weight_kg", "weight_low_kg", "weight_high_kg",
    "intake_bias_kcal", "intake_bias_low_kcal", "intake_bias_high_kcal", "adherence",
    "weight_score_sd", "measured_weight_kg",
)  # fmt: skip


def uncertainty_fields(filtered: intake_bias.Filtered, scale_sd: float) -> list[dict[str, Any]]:
    """The served estimate of each morning: the filter's compartments with their 90% intervals
    (``intake_bias.interval_columns``, every morning at once), the bias with its interval
    (widened by the energy scale's ``scale_sd``) and the adherence (decision 0026)."""
    iv = intake_bias.interval_columns(filtered.z, filtered.P, scale_sd)
    adherence = [None if a != a else a for a in filtered.adherence.tolist()]
    score = [None if v != v else v for v in filtered.score.tolist()]
    reading = [None if v != v else v for v in filtered.reading.tolist()]
    columns = [c.tolist() for c in iv]
    return [
        dict(zip(UNCERTAINTY_FIELDS, values, strict=True))
        for values in zip(*columns, adherence, score, reading, strict=True)
    ]


def scale_sd(subject: models.Subject) -> float:
    """The sd of the maintenance the subject's energy scale rests on (kcal/day)."""
    return energy_scale_of(subject).maintenance_sd


def _observer_fields(est: observer.StateEstimate) -> dict[str, Any]:
    """The observer's estimate as stored columns and public fields (beside the served ones)."""
    return {
        "observer_fat_mass_kg": est.F,
        "observer_lean_mass_kg": est.L,
        "observer_ecf_kg": est.ECF,
        "observer_weight_kg": est.measured_weight,
        "measured_weight_kg": est.measured_weight,
        "days_since_dxa": est.days_since_measurement,
        "inputs_assumed": est.inputs_assumed,
    }


@dataclass(frozen=True, slots=True)
class History:
    """A subject's stored history in core terms."""

    logs: list[observer.DayInput]
    measurements: list[observer.Measurement]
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
    meas = core_measurements(subject, repository.measurement_rows(session, subject.id))
    return History(logs, meas, last_day(session, subject))


def replay_all(
    subject: models.Subject, plan: models.Plan | None, history: History
) -> list[observer.StateEstimate]:
    """The observer over the whole history from the baseline (the reference for replays)."""
    return replay_all_filtered(subject, plan, history)[0]


def replay_all_filtered(
    subject: models.Subject, plan: models.Plan | None, history: History
) -> tuple[list[observer.StateEstimate], intake_bias.Filtered]:
    """The filter and the observer over the whole history from the baseline."""
    model = control_model(subject, plan)
    prior = prior_of(subject, history.measurements)
    return filtered_replay(model, history.logs, history.measurements, history.last_day,
                           prior=prior)  # fmt: skip


def filtered_replay(
    model: ControlModel,
    logs: Sequence[observer.DayInput],
    measurements: Sequence[observer.Measurement],
    last_day: int,
    start: observer.StateEstimate | None = None,
    start_filter: intake_bias.FilterState | None = None,
    prior: intake_bias.Prior | None = None,
) -> tuple[list[observer.StateEstimate], intake_bias.Filtered]:
    """The intake-bias filter, then the observer fed what it implies (decision 0023): a logged
    intake plus the estimated bias, and for a day without an intake (or activity) log the
    filter's fill, never the recommendation issued at the time. A function of the logs, the
    measurements and the plan's model alone, so any order of the same writes gives the same
    estimates. ``start`` and ``start_filter`` (both or neither): the stored morning to resume
    from."""
    filtered = intake_bias.run(
        model, NOISE, logs, measurements, last_day, start_filter, None if start_filter else prior
    )
    first = int(filtered.day[0])
    intake = filtered.intake.tolist()
    fed_delta = filtered.delta.tolist()
    weights = filtered.weight.tolist()  # an outlier pulled in to the filter's threshold
    fed = []
    by_day = {}
    for log in logs:
        i = log.day - first
        w = log.weight if log.weight is None or not 0 <= i < len(weights) else weights[i]
        if start is not None and log.day == start.day:
            w = start.measured_weight  # that morning as it was fed when it was run
        if 0 <= i < len(intake) - 1:
            EI = None if log.EI is None or log.EI != log.EI else intake[i]
            fed.append(observer.DayInput(log.day, w, EI, log.delta, log.ci_ratio))
            by_day[log.day] = fed[-1]
        elif log.day == last_day:
            fed.append(observer.DayInput(log.day, w))  # its inputs lead nowhere
    assumed = {
        first + i: (intake[i], fed_delta[i])
        for i in range(len(intake) - 1)
        if _incomplete(by_day.get(first + i))
    }
    estimates = observer.replay(model, GAINS, fed, measurements, last_day, assumed, start)
    return estimates, filtered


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


@dataclass(slots=True)
class Window:
    """What a write's replay computed, kept for the advice that follows in the same request.

    ``estimates`` are consecutive mornings through the advised day, from the replay's first
    morning; ``memories`` the plan controller's memory through each of them.
    """

    plan: models.Plan | None
    model: ControlModel
    spec: advisor.PlanSpec | None
    estimates: list[observer.StateEstimate]
    memories: list[float]
    previous_inputs: tuple[float, float]  # what drove the day before the advised one
    last_weighed: int | None  # the latest weighed morning on or before the advised one
    # the intake-bias filter on the advised morning (None: a subject stored before it)
    filter_state: intake_bias.FilterState | None
    # estimate rows the replay computed, not stored yet: the recommendation's insert stores
    # them (:func:`issue`), or :func:`store` does, after dropping the subject's stored
    # estimates from ``drop_from`` (subject id, date) on (a replay from the baseline, or a
    # shorter history)
    pending: list[dict[str, Any]] = field(default_factory=list)
    drop_from: tuple[uuid.UUID, date] | None = None
    # the intervals, bias and adherence of each of ``estimates`` (empty: read from the store)
    uncertainty: list[dict[str, Any]] = field(default_factory=list)
    # (EI, delta) advised for the day before the advised one, if any (decision 0022)
    previous_advice: tuple[float, float] | None = None
    # the latest day logged when the advised day is later than the day after it (decision 0033)
    last_logged: int | None = None
    # weekly cadence: the advice told this week, which stands for the advised day (decision 0038)
    week_told: models.Recommendation | None = None

    @property
    def advised_day(self) -> int:
        return self.estimates[-1].day

    def estimate_on(self, day: int) -> observer.StateEstimate | None:
        i = day - self.estimates[0].day
        return self.estimates[i] if 0 <= i < len(self.estimates) else None

    def uncertainty_on(self, day: int) -> dict[str, Any] | None:
        i = day - self.estimates[0].day
        return self.uncertainty[i] if 0 <= i < len(self.uncertainty) else None

    @property
    def bias(self) -> float:
        """The estimated intake bias on the advised morning (kcal/day; 0 without the filter)."""
        return 0.0 if self.filter_state is None else self.filter_state.z[3]


StartRows = tuple[Sequence[Any], Any | None, Sequence[Any]]


@dataclass(frozen=True, slots=True)
class KnownLogs:
    """A write's day logs of [first, last] as they are to be stored (ORM rows or anything with
    their attributes), and the replay's start rows read with them (``start_rows``: what
    ``repository.window_start_rows`` gives for :func:`start_dates`; None: read them)."""

    first: date
    last: date
    rows: Sequence[Any]
    start_rows: StartRows | None = None


@dataclass(frozen=True, slots=True)
class _Resume:
    """Where a replay starts: ``day`` (0: the baseline, from nothing stored) and its date
    (``first``, None from the baseline), the stored estimate and controller memory of that
    morning, the stored estimate of the plan's start when it is earlier (``plan_row``), the
    advised day the previous write stored through (``stored_last``) and the subject's
    measurements if they were read with them."""

    day: int
    first: date | None = None
    estimate: observer.StateEstimate | None = None
    memory: float | None = None
    filter_state: intake_bias.FilterState | None = None
    plan_row: Any | None = None
    stored_last: date | None = None
    measurement_rows: Sequence[Any] | None = None


@instruments.timed_replay
def replay(
    session: Session,
    subject: models.Subject,
    plan: models.Plan | None,
    from_date: date,
    known: KnownLogs | None = None,
    through: int | None = None,
) -> Window:
    """Re-run the observer from ``from_date`` through the advised day (``through`` when that is
    later: the days after the latest log run unlogged); reads only. The window
    holds the rows that replace the stored estimates: :func:`store` (or :func:`issue`, with the
    recommendation) writes them.

    The estimate of a morning depends on the day before (its inputs) and its own weight, so the
    replay resumes from the stored estimate (and controller memory) of the day before
    ``from_date``, reading only the history from there on; a stored row without a memory (from
    before it was kept) means a replay from the baseline. ``known``: the caller's day logs,
    which stand in for the stored ones of their span (and spare reading them again when they
    are all there is from the replay's first day on).
    """
    model = control_model(subject, plan)
    resume = _resume_point(session, subject, plan, from_date, known)
    log_rows = _log_rows(session, subject, resume, known)
    measurement_rows = resume.measurement_rows
    if measurement_rows is None:
        measurement_rows = repository.measurement_rows(session, subject.id)
    measurements = core_measurements(subject, measurement_rows)
    logs = _day_inputs_from(session, subject, resume, log_rows)
    advised = _advised_day(session, subject, resume, logs, measurements)
    if through is not None:
        advised = max(advised, through)
    prior = prior_of(subject, measurements) if resume.filter_state is None else None
    estimates, filtered = filtered_replay(
        model, logs, measurements, advised, resume.estimate, resume.filter_state, prior
    )
    spec, memories = _plan_memories(subject, plan, resume, estimates, advised)
    uncertainty = uncertainty_fields(filtered, scale_sd(subject))
    rows, drop_from = _replacing_rows(
        subject, resume, estimates, memories, advised, uncertainty, filtered.state_lists()
    )
    state = filtered.state(len(filtered.day) - 1)
    last_weighed = _last_weighed(session, subject, estimates)
    drop = None if drop_from is None else (subject.id, drop_from)
    advice = advised_on(session, subject, advised - 1)
    return Window(
        plan, model, spec, estimates, memories, _previous_inputs(model, state), last_weighed,
        state, rows, drop, uncertainty, previous_advice=advice,
        week_told=told_this_week(session, subject, plan, spec, advised),
    )  # fmt: skip


def advised_on(session: Session, subject: models.Subject, day: int) -> tuple[float, float] | None:
    """(EI, delta) of the newest recommendation issued for ``day``, None if none was."""
    if day < 0:
        return None
    issued = repository.latest_recommendation(session, subject.id, date_of(subject, day))
    return None if issued is None else (issued.energy_intake_kcal, issued.activity_delta)


def told_this_week(
    session: Session,
    subject: models.Subject,
    plan: models.Plan | None,
    spec: advisor.PlanSpec | None,
    advised: int,
) -> models.Recommendation | None:
    """Weekly cadence: the newest advice told before ``advised`` under this plan version, if it
    was told on or after this week's check-in (:func:`advisor.week_holds`); else None."""
    if plan is None or spec is None or spec.cadence != "weekly":
        return None
    told = repository.latest_recommendation_before(session, subject.id, date_of(subject, advised))
    if told is None or (told.inputs or {}).get("plan_id") != str(plan.id):
        return None
    return told if advisor.week_holds(spec, advised, day_index(subject, told.date)) else None


def _previous_inputs(
    model: ControlModel, state: intake_bias.FilterState | None
) -> tuple[float, float]:
    """The inputs that drove the day before ``state``'s morning as the observer was fed them
    (the filter's implied intake and the activity), or the baseline's before day 1."""
    base = model.baseline
    if state is None or state.implied[-1] != state.implied[-1]:
        return base.EI, base.delta
    return state.implied[-1], state.delta


def _resume_point(
    session: Session,
    subject: models.Subject,
    plan: models.Plan | None,
    from_date: date,
    known: KnownLogs | None,
) -> _Resume:
    """The stored morning before ``from_date`` to resume from, if it is there with its memory
    (and the plan's start, when that is earlier); else the baseline."""
    wanted = start_dates(subject, plan, from_date)
    if not wanted:
        return _Resume(0)
    start_rows = None if known is None else known.start_rows
    if start_rows is None:
        start_rows = repository.window_start_rows(session, subject.id, wanted)
    found, last_row, measurement_rows = start_rows
    rows = {row.date: row for row in found}
    row = rows.get(wanted[0])
    if (
        row is None
        or row.controller_memory is None
        or row.filter_state is None
        or not set(wanted) <= set(rows)
    ):
        return _Resume(0, measurement_rows=measurement_rows)
    return _Resume(
        day=day_index(subject, wanted[0]),
        first=wanted[0],
        estimate=_estimate(subject.baseline_date, row),
        memory=row.controller_memory,
        filter_state=_filter_state(row.filter_state),
        plan_row=rows.get(wanted[-1]) if len(wanted) > 1 else None,
        stored_last=None if last_row is None else last_row.date,
        measurement_rows=measurement_rows,
    )


def _log_rows(
    session: Session, subject: models.Subject, resume: _Resume, known: KnownLogs | None
) -> Sequence[Any]:
    """The day logs from the resumed morning on, the caller's standing in for their span."""
    first = resume.first
    if (
        known is not None
        and first is not None
        and resume.stored_last is not None
        and known.first <= first
        and resume.stored_last - timedelta(days=1) <= known.last
    ):
        # nothing was logged after the known span: the previous write advised the day after
        # its latest log, and that day is within the span
        return [r for r in known.rows if r.date >= first]
    stored = repository.day_input_rows(session, subject.id, first)
    if known is None:
        return stored
    outside = [r for r in stored if not known.first <= r.date <= known.last]
    inside = [r for r in known.rows if r.date >= (first or subject.baseline_date)]
    return sorted([*outside, *inside], key=lambda r: r.date)


def _day_inputs_from(
    session: Session, subject: models.Subject, resume: _Resume, rows: Sequence[Any]
) -> list[observer.DayInput]:
    """``rows`` as observer inputs, with the weight from before them when activity logged in
    kcal needs one."""
    first = resume.first
    carry = None
    if first is not None and _needs_carry(rows):
        carry = repository.latest_weight_on_or_before(
            session, subject.id, first - timedelta(days=1)
        )
    return day_inputs(subject, rows, carry)


def _advised_day(
    session: Session,
    subject: models.Subject,
    resume: _Resume,
    logs: Sequence[observer.DayInput],
    measurements: Sequence[observer.Measurement],
) -> int:
    """The morning after the latest log or measurement."""
    latest = max([log.day for log in logs[-1:]] + [m.day for m in measurements], default=None)
    if not logs and resume.day > 0:  # nothing logged from the window on: ask the store
        latest_date = repository.last_logged_date(session, subject.id)
        latest = None if latest_date is None else day_index(subject, latest_date)
    return (0 if latest is None else latest) + 1


def _filter_state(stored: Any) -> intake_bias.FilterState | None:
    """A stored filter state (a JSON list), or None for a row from before the filter or one
    whose window differs from the noise model's (then the subject replays from the baseline)."""
    if stored is None:
        return None
    try:
        state = intake_bias.FilterState.from_list(stored)
    except ParameterError:  # stored by an earlier filter
        return None
    return state if len(state.logged) == NOISE.window_days else None


def _plan_memories(
    subject: models.Subject,
    plan: models.Plan | None,
    resume: _Resume,
    estimates: Sequence[observer.StateEstimate],
    advised: int,
) -> tuple[advisor.PlanSpec | None, list[float]]:
    """The plan in core terms and the controller's memory through each replayed morning."""
    if plan is None:
        return None, [0.0] * len(estimates)
    ps = plan_start_day(subject, plan, advised)
    if ps >= resume.day:
        y0 = _output_of(plan, estimates[ps - resume.day])
    else:
        assert resume.plan_row is not None
        y0 = _output_of(plan, _estimate(subject.baseline_date, resume.plan_row))
    spec = spec_of(subject, plan, ps, y0)
    memory = resume.memory if resume.memory is not None else 0.0
    if resume.estimate is None or resume.day <= spec.start_day:
        # the memory is zero before the reference starts; at its start it is recomputed
        memory = advisor.memory_after(
            spec, 0.0, resume.day, advisor.output_of(spec.output, estimates[0])
        )
    return spec, [memory, *advisor.memories(spec, estimates[1:], memory)]


def _replacing_rows(
    subject: models.Subject,
    resume: _Resume,
    estimates: Sequence[observer.StateEstimate],
    memories: Sequence[float],
    advised: int,
    uncertainty: Sequence[dict[str, Any]],
    states: Sequence[list[float | None]],
) -> tuple[list[dict[str, Any]], date | None]:
    """The estimate rows that replace the stored ones, and the date from which the stored ones
    are dropped first: every row from the baseline on, or (resuming) the rows from the start
    morning on, with the stored ones after the advised day dropped."""
    rows = [
        _to_row(subject.id, date_of(subject, e.day), e, m, extra, state)
        for e, m, extra, state in zip(estimates, memories, uncertainty, states, strict=True)
    ]
    if resume.estimate is None:
        return rows, subject.baseline_date
    # logs are never deleted, so a shorter history is not expected; stay consistent
    shorter = resume.stored_last is not None and resume.stored_last > date_of(subject, advised)
    drop_from = date_of(subject, advised + 1) if shorter else None
    # the start morning is stored as it is replayed unless its memory was recomputed
    unchanged = estimates[0] == resume.estimate and memories[0] == resume.memory
    return (rows[1:] if unchanged else rows), drop_from


def start_dates(subject: models.Subject, plan: models.Plan | None, from_date: date) -> list[date]:
    """The mornings whose stored estimates a replay from ``from_date`` resumes from: the one
    before it and, when the plan's reference starts earlier, the plan's start (its output
    there is the reference's start). Empty when the replay starts at the baseline."""
    start_day = max(0, day_index(subject, from_date) - 1)
    if start_day == 0:
        return []
    wanted = [date_of(subject, start_day)]
    plan_day = None if plan is None else _plan_day(subject, plan)
    if plan_day is not None and plan_day < start_day:
        wanted.append(date_of(subject, plan_day))
    return wanted


def store(session: Session, window: Window) -> None:
    """Store the estimate rows of ``window``'s replay (after dropping those they replace)."""
    _drop(session, window)
    if window.pending:
        repository.upsert_estimates(session, window.pending)
        window.pending = []


def _drop(session: Session, window: Window) -> None:
    """Drop the stored estimates the replay replaces (``Window.drop_from``)."""
    if window.drop_from is not None:
        repository.delete_estimates_from(session, *window.drop_from)
        window.drop_from = None


def _needs_carry(rows: Sequence[Any]) -> bool:
    """Whether the window's first logs need the weight from before it (activity in kcal)."""
    for row in rows:
        if row.weight_kg is not None:
            return False
        if row.activity_delta is None and row.physical_activity_kcal is not None:
            return True
    return False


def _incomplete(log: observer.DayInput | None) -> bool:
    return log is None or log.EI is None or log.delta is None


def _last_weighed(
    session: Session, subject: models.Subject, estimates: Sequence[observer.StateEstimate]
) -> int | None:
    """The latest weighed morning up to the last of ``estimates`` (consecutive mornings through
    the advised day): among them, else from the stored logs."""
    weighed = [e.day for e in estimates if e.measured_weight is not None]
    if weighed:
        return weighed[-1]
    # none of them weighed: the latest weighed morning is before them (read from before the
    # first, where a write prepared ahead of storing its logs changed nothing)
    if estimates[0].day == 0:
        return None
    before = date_of(subject, estimates[0].day - 1)
    found = repository.last_weighed_date(session, subject.id, before)
    return None if found is None else day_index(subject, found)


def _window_from_store(session: Session, subject: models.Subject) -> Window:
    """The advised day's window from the stored estimates (a read that follows no write): the
    last two mornings with their memories, or a replay from the baseline when the store does not
    reach the advised day or holds no memory."""
    plan = repository.current_plan(session, subject.id)
    advised = last_day(session, subject)
    if plan is None:
        raise LookupError("subject has no plan")
    ps = plan_start_day(subject, plan, advised)
    wanted = sorted({max(0, advised - 1), advised, ps})
    rows = repository.estimate_memory_rows(
        session, subject.id, [date_of(subject, d) for d in wanted]
    )
    by_day = {day_index(subject, row.date): row for row in rows}
    if len(by_day) != len(wanted) or any(
        r.controller_memory is None or r.filter_state is None for r in rows
    ):
        return replay(session, subject, plan, subject.baseline_date)
    base_date = subject.baseline_date
    model = control_model(subject, plan)
    spec = spec_of(subject, plan, ps, _output_of(plan, _estimate(base_date, by_day[ps])))
    days = sorted({max(0, advised - 1), advised})
    estimates = [_estimate(base_date, by_day[d]) for d in days]
    memories = [float(by_day[d].controller_memory) for d in days]
    state = _filter_state(by_day[advised].filter_state)
    if state is None:
        return replay(session, subject, plan, subject.baseline_date)
    previous = _previous_inputs(model, state)
    last_weighed = _last_weighed(session, subject, estimates)
    advice = advised_on(session, subject, advised - 1)
    return Window(plan, model, spec, estimates, memories, previous, last_weighed, state,
                  previous_advice=advice,
                  week_told=told_this_week(session, subject, plan, spec, advised))  # fmt: skip


def plan_start_day(subject: models.Subject, plan: models.Plan, last: int) -> int:
    """The day the plan's reference starts: version 1 on the baseline day, later versions on
    their creation day, but not after the advised day ``last`` (a plan made ahead of the data
    starts from the latest morning)."""
    return max(0, min(_plan_day(subject, plan), last))


def _plan_day(subject: models.Subject, plan: models.Plan) -> int:
    start_date = subject.baseline_date if plan.version == 1 else plan.created_at.date()
    return day_index(subject, start_date)


def _output_of(plan: models.Plan, est: observer.StateEstimate) -> float:
    return advisor.output_of(cast(vocabulary.Output, plan.output), est)


def spec_of(
    subject: models.Subject, plan: models.Plan, start_day: int, y0: float
) -> advisor.PlanSpec:
    """The stored plan in core terms, its reference starting on ``start_day`` from ``y0``."""
    horizon = max(1, day_index(subject, plan.target_date) - start_day)
    return _spec(
        plan.output, plan.controller, y0, plan.initial_slope_kg_per_day, plan.target_kg,
        horizon, start_day, plan.ei_min, plan.ei_max, plan.delta_min, plan.delta_max,
        _change_weights(plan), plan.max_lean_fraction_of_loss, _rails(),
        cast(vocabulary.Cadence, plan.cadence or "daily"),
        plan.maintenance_band_kg or advisor.DEFAULT_MAINTENANCE_BAND_KG,
    )  # fmt: skip


def _change_weights(plan: models.Plan) -> tuple[float, float] | None:
    """The plan's change weights: the defaults when not stated, None (the paper's QP) at 0."""
    if plan.ei_change_weight is None or plan.delta_change_weight is None:
        return advisor.DEFAULT_CHANGE_WEIGHTS
    if plan.ei_change_weight == 0:
        return None
    return (plan.ei_change_weight, plan.delta_change_weight)


def rails_from(settings: Settings) -> advisor.SafetyRails:
    """The safety limits of an app built with ``settings`` (decision 0022)."""
    return _rails_of(
        settings.clinical_floor_kcal, settings.max_weekly_loss_fraction, settings.stale_log_days
    )


def _rails() -> advisor.SafetyRails:
    """The safety limits from the process settings: the plan's spec carries them until an app's
    own are put in at advice time (:func:`advise`)."""
    return rails_from(get_settings())


@lru_cache(maxsize=16)
def _rails_of(floor: float, weekly: float, stale_log_days: int) -> advisor.SafetyRails:
    return advisor.SafetyRails(
        clinical_floor=floor, max_weekly_loss=weekly, stale_log_days=stale_log_days
    )


@lru_cache(maxsize=4096)
def _spec(
    output: str,
    controller: str,
    y0: float,
    slope: float,
    target: float,
    horizon: int,
    start_day: int,
    ei_min: float,
    ei_max: float,
    delta_min: float,
    delta_max: float,
    change_weights: tuple[float, float] | None = advisor.DEFAULT_CHANGE_WEIGHTS,
    max_lean_fraction_of_loss: float | None = None,
    rails: advisor.SafetyRails | None = None,
    cadence: vocabulary.Cadence = "daily",
    maintenance_band: float = advisor.DEFAULT_MAINTENANCE_BAND_KG,
) -> advisor.PlanSpec:
    reference = CubicReference(y0, slope, target, 0.0, float(horizon), float(start_day))
    return advisor.PlanSpec(
        output=cast(vocabulary.Output, output),
        controller=cast(vocabulary.Controller, controller),
        reference=reference,
        ei_min=ei_min,
        ei_max=ei_max,
        delta_bounds=DeltaBounds(delta_min, delta_max),
        rails=rails or advisor.SafetyRails(),
        change_weights=change_weights,
        max_lean_fraction_of_loss=max_lean_fraction_of_loss,
        cadence=cadence,
        maintenance_band=maintenance_band,
    )


def plan_spec(
    subject: models.Subject, plan: models.Plan, estimates: Sequence[observer.StateEstimate]
) -> advisor.PlanSpec:
    """The stored plan in core terms; it starts on its creation day from the output then."""
    start_day = plan_start_day(subject, plan, estimates[-1].day)
    first = estimates[0].day
    est = estimates[start_day - first] if start_day >= first else estimates[0]
    return spec_of(subject, plan, start_day, _output_of(plan, est))


def applied_on(session: Session, subject: models.Subject, day: int) -> tuple[float, float]:
    """The inputs that drove ``day`` as the observer was fed them (the intake-bias filter's
    implied intake and the activity), from the stored estimate of the next morning; the
    baseline intake and activity before day 0 or when that morning is not stored."""
    base = baseline_of(subject)
    rows = [] if day < 0 else repository.estimate_memory_rows(
        session, subject.id, [date_of(subject, day + 1)]
    )  # fmt: skip
    state = _filter_state(rows[0].filter_state) if rows else None
    if state is None:
        return base.EI, base.delta
    return _previous_inputs(control_model(subject, None), state)


def inputs_before(
    subject: models.Subject, state: intake_bias.FilterState | None
) -> tuple[float, float]:
    """:func:`applied_on` for the day before ``state``'s morning, from that state (no read)."""
    return _previous_inputs(control_model(subject, None), state)


def filter_state_on(
    session: Session, subject: models.Subject, day: int
) -> intake_bias.FilterState | None:
    """The stored intake-bias filter state of morning ``day`` (None when not stored)."""
    rows = repository.estimate_memory_rows(session, subject.id, [date_of(subject, day)])
    return _filter_state(rows[0].filter_state) if rows else None


def current_recommendation(
    session: Session,
    subject: models.Subject,
    allocator: Allocator | None,
    window: Window | None = None,
    rails: advisor.SafetyRails | None = None,
) -> dict[str, Any]:
    """The recommendation for the day after the latest log, in its public shape: the stored
    record if its inputs are unchanged, else a newly issued version. ``window`` is what this
    request's write replayed (None: read it from the store). Callers hold the subject's write
    lock and commit."""
    if window is None:
        window = _window_from_store(session, subject)
    return issue(session, subject, advise(subject, allocator, window, rails), window)


def recommendation_on(
    session: Session,
    subject: models.Subject,
    allocator: Allocator | None,
    day: int,
    advised: int,
    rails: advisor.SafetyRails | None = None,
) -> dict[str, Any]:
    """The recommendation for ``day``, later than the day after the latest log (decision
    0033): the days between run unlogged, what the subject was last told stands for the day
    before, and more than the gap limit after the latest log it is ``stale``. The estimates of
    those days are not stored (the next log changes them). ``advised``: the day after the
    latest log (:func:`last_day`). Callers hold the write lock."""
    plan = repository.current_plan(session, subject.id)
    if plan is None:
        raise LookupError("subject has no plan")
    window = replay(session, subject, plan, date_of(subject, advised), through=day)
    window.pending, window.drop_from = [], None
    told = repository.latest_recommendation_before(session, subject.id, date_of(subject, day))
    if window.previous_advice is None and told is not None:
        window.previous_advice = (told.energy_intake_kcal, told.activity_delta)
    window.last_logged = advised - 1
    return issue(session, subject, advise(subject, allocator, window, rails), window)


def advise(
    subject: models.Subject,
    allocator: Allocator | None,
    window: Window,
    rails: advisor.SafetyRails | None = None,
) -> dict[str, Any]:
    """The column values of the recommendation for the day after ``window``'s advised morning,
    computed without the database (:func:`issue` stores them); LookupError without a plan.
    ``rails``: the app's safety limits (None: the process settings')."""
    plan, spec = window.plan, window.spec
    if plan is None or spec is None:
        raise LookupError("subject has no plan")
    if rails is not None:
        spec = replace(spec, rails=rails)
    last = window.estimates[-1]
    advised = last.day
    if window.week_told is not None:
        return _week_held(subject, plan, spec, last, window.week_told)
    prior = window.estimates[-2] if len(window.estimates) > 1 else None
    inputs = advisor.AdviceInputs(
        estimate=last,
        previous_output=None if prior is None else advisor.output_of(spec.output, prior),
        memory=window.memories[-2] if prior is not None else 0.0,
        last_weighed=window.last_weighed,
        previous_inputs=window.previous_inputs,
        previous_advice=window.previous_advice,
        last_logged=window.last_logged,
    )
    bias = window.bias
    fingerprint = _fingerprint(plan, spec, inputs, bias)
    day = date_of(subject, advised)
    # the model works in what the body takes in, the subject in what it logs: the plan's
    # intake bounds are in logged terms, so the advice is solved with them moved by the bias
    # and the intake told to the subject is the model's minus the bias (decision 0023)
    advice = advisor.advise_from(window.model, eaten_spec(spec, bias), eaten(inputs, bias),
                                 allocator)  # fmt: skip
    previous = inputs.previous_inputs
    lo, hi, dlo, dhi = advice.limits
    told = (told_intake(spec, lo, bias), told_intake(spec, hi, bias), dlo, dhi)
    energy_intake = told_intake(spec, advice.energy_intake, bias)
    values: dict[str, Any] = {
        "id": uuid.uuid4(),
        "subject_id": subject.id,
        "date": day,
        "energy_intake_kcal": energy_intake,
        "activity_delta": advice.delta,
        "physical_activity_kcal": advice.physical_activity,
        "reference_kg": advice.reference,
        "output_kg": advice.output,
        "controller": advice.controller,
        "status": advice.status,
        "active_bounds": list(advice.active_bounds),
        "residual_slope_kg_per_day": advice.residual_slope,
        "inputs_fingerprint": fingerprint,
        "inputs": {
            "plan_id": str(plan.id),
            "plan_version": plan.version,
            "estimate": {
                "fat_mass_kg": last.F,
                "lean_mass_kg": last.L,
                "ecf_kg": last.ECF,
                "measured_weight_kg": last.measured_weight,
            },
            "previous_inputs": list(previous),
            "previous_advice": None
            if inputs.previous_advice is None
            else list(inputs.previous_advice),
            "controller_memory": inputs.memory,
            "reference_slope_kg_per_day": spec.reference.slope(advised),
            "bounds": _bounds_dict(told),
            "intake_bias_kcal": bias,
            "model_energy_intake_kcal": advice.energy_intake,
            **({"check_in": day.isoformat()} if spec.cadence == "weekly" else {}),
        },
        "reasons": reasons.as_json(
            reasons.reasons_of(_facts(window, spec, advice, bias, energy_intake, told))
        ),
        "model_version": MODEL_VERSION,
        "issued_at": utcnow(),
    }
    return values


def _week_held(
    subject: models.Subject,
    plan: models.Plan,
    spec: advisor.PlanSpec,
    last: observer.StateEstimate,
    told: models.Recommendation,
) -> dict[str, Any]:
    """The column values of a weekly plan's advice for ``last``'s morning: what was told this
    week (``told``), its targets, status and bounds unchanged; the reference and output of the
    day. The record stands until the next check-in, whatever is logged meanwhile."""
    advised = last.day
    key = (str(plan.id), plan.version, MODEL_VERSION, "week", str(told.id), told.version,
           advised, spec.rails)  # fmt: skip
    held = {"id": str(told.id), "date": told.date.isoformat(), "version": told.version}
    return {
        "id": uuid.uuid4(),
        "subject_id": subject.id,
        "date": date_of(subject, advised),
        "energy_intake_kcal": told.energy_intake_kcal,
        "activity_delta": told.activity_delta,
        "physical_activity_kcal": told.physical_activity_kcal,
        "reference_kg": spec.reference.value(advised),
        "output_kg": advisor.output_of(spec.output, last, spec.cadence),
        "controller": told.controller,
        "status": told.status,
        "active_bounds": list(told.active_bounds),
        "residual_slope_kg_per_day": told.residual_slope_kg_per_day,
        "inputs_fingerprint": hashlib.sha256(repr(key).encode()).hexdigest(),
        "inputs": {**told.inputs, "held_from": told.inputs.get("held_from", held)},
        # why the week's targets are what they are: the check-in's reasons
        "reasons": told.reasons,
        "model_version": MODEL_VERSION,
        "issued_at": utcnow(),
    }


def _facts(
    window: Window,
    spec: advisor.PlanSpec,
    advice: advisor.Advice,
    bias: float,
    energy_intake: float,
    told: tuple[float, float, float, float],
) -> reasons.Facts:
    """What the advice for ``window``'s advised morning rests on, for its reasons: the intakes
    as told (``energy_intake``, the bounds ``told``), the model's expenditure under the advice,
    the latest weigh-in's flags (when this request's replay scored it) and the gaps."""
    last = window.estimates[-1]
    weight = last.measured_weight if last.measured_weight is not None else last.weight
    weighed = window.last_weighed
    scored = None if weighed is None else window.uncertainty_on(weighed)
    score = None if scored is None else scored.get("weight_score_sd")
    gap = 0 if window.last_logged is None else max(0, last.day - window.last_logged - 1)
    return reasons.Facts(
        status=advice.status,
        active_bounds=advice.active_bounds,
        output=spec.output,
        output_kg=advice.output,
        reference_kg=advice.reference,
        body_mass_kg=weight,
        energy_intake_kcal=energy_intake,
        model_energy_intake_kcal=advice.energy_intake,
        intake_bias_kcal=None if window.filter_state is None else bias,
        activity_delta=advice.delta,
        physical_activity_kcal=advice.physical_activity,
        limits=told,
        clinical_floor_kcal=spec.rails.clinical_floor,
        max_weekly_loss_fraction=spec.rails.max_weekly_loss,
        max_lean_fraction_of_loss=spec.max_lean_fraction_of_loss,
        expenditure_kcal=window.model.expenditure(
            last.x, weight, advice.energy_intake, advice.delta
        ),
        residual_slope_kg_per_day=advice.residual_slope,
        flags=weight_flags(score),
        weight_score_sd=score,
        days_since_log=gap,
        days_since_weigh_in=None if weighed is None else last.day - weighed,
        inputs_assumed=last.inputs_assumed,
    )


def told_intake(spec: advisor.PlanSpec, eaten_kcal: float, bias: float) -> float:
    """The intake told to the subject (in what it logs): the model's minus the bias, inside the
    plan's bounds and above the clinical floor whatever the bias (a bias so negative that no
    intake the body can take in meets the plan's maximum: the plan's bounds still win)."""
    floor = spec.rails.clinical_floor
    low, high = max(spec.ei_min, floor), max(spec.ei_max, floor)
    return min(max(eaten_kcal - bias, low), high)


def eaten_spec(spec: advisor.PlanSpec, bias: float) -> advisor.PlanSpec:
    """The plan with its intake bounds (in what the subject logs) moved into what the body
    takes in: by the intake bias ``bias`` (kcal/day). The clinical floor holds for both: the
    intake told (the model's minus the bias) and the intake the model expects to be eaten, so
    it moves up by a positive bias and never down by a negative one. The advice told then
    keeps the plan's bounds in the subject's own terms."""
    floor = spec.rails.clinical_floor
    rails = replace(spec.rails, clinical_floor=floor + max(bias, 0.0))
    return replace(spec, ei_min=spec.ei_min + bias, ei_max=spec.ei_max + bias, rails=rails)


def eaten(inputs: advisor.AdviceInputs, bias: float) -> advisor.AdviceInputs:
    """``inputs`` with yesterday's issued advice (told in logged terms) in what the body takes
    in, as the daily rails around it and the change penalty compare it with the model's
    intake."""
    if inputs.previous_advice is None:
        return inputs
    ei, delta = inputs.previous_advice
    return replace(inputs, previous_advice=(ei + bias, delta))


def issue(
    session: Session, subject: models.Subject, values: dict[str, Any], window: Window
) -> dict[str, Any]:
    """Store the recommendation :func:`advise` computed from ``window`` (with the estimates
    ``window`` left to store), or find the stored record that stands for the same inputs; its
    public shape. A new version is counted by its status in the request's recorder. Callers
    hold the subject's write lock and commit."""
    day = values["date"]
    _drop(session, window)
    version = repository.issue_recommendation(session, values, window.pending)
    window.pending = []
    if version is None:  # the newest record already stands for these inputs
        issued = repository.latest_recommendation(session, subject.id, day)
        assert issued is not None
        return recommendation_dict(issued)
    instruments.current().issued(values["status"])
    view = _recommendation_view({**values, "version": version})
    webhooks.enqueue(session, subject, "recommendation.issued", {
        "recommendation_id": view["id"], "date": view["date"], "version": version,
        "status": values["status"],
    })  # fmt: skip
    return view


def _bounds_dict(limits: tuple[float, float, float, float]) -> dict[str, dict[str, float]]:
    return {
        "energy_intake_kcal": {"min": limits[0], "max": limits[1]},
        "activity_delta": {"min": limits[2], "max": limits[3]},
    }


def _fingerprint(
    plan: models.Plan, spec: advisor.PlanSpec, inputs: advisor.AdviceInputs, bias: float
) -> str:
    """A hash of everything the advice depends on: the plan version and its reference, the
    model, and the advice inputs (the advised morning, the one before, the controller memory,
    the latest weigh-in and log and the inputs applied the day before), the intake bias and
    the safety limits advised under."""
    e = inputs.estimate
    ref = spec.reference
    key = (
        str(plan.id), plan.version, MODEL_VERSION, ref.y0, ref.start_day,
        e.day, e.F, e.L, e.ECF, e.measured_weight,
        inputs.previous_output, inputs.memory, inputs.last_weighed, inputs.previous_inputs,
        inputs.previous_advice, bias, spec.rails, inputs.last_logged,
    )  # fmt: skip
    return hashlib.sha256(repr(key).encode()).hexdigest()


def estimate_dict(row: models.Estimate) -> dict[str, Any]:
    """The public shape of a stored estimate."""
    extra = {name: getattr(row, name) for name in UNCERTAINTY_FIELDS}
    est = observer.StateEstimate(
        0, _or(row.observer_fat_mass_kg, row.fat_mass_kg),
        _or(row.observer_lean_mass_kg, row.lean_mass_kg), _or(row.observer_ecf_kg, row.ecf_kg),
        row.measured_weight_kg if row.observer_weight_kg is None else row.observer_weight_kg,
        row.q, row.days_since_dxa,
        row.inputs_assumed, row.weight_residual_kg,
    )  # fmt: skip
    return estimate_view(row.date, est, extra)


def _or(value: float | None, default: float) -> float:
    return default if value is None else value


# the stored columns a recommendation's public shape is made of
_VIEW_COLUMNS = (
    "id", "date", "version", "energy_intake_kcal", "activity_delta", "physical_activity_kcal",
    "reference_kg", "output_kg", "controller", "status", "active_bounds", "inputs",
    "residual_slope_kg_per_day", "reasons", "model_version", "issued_at",
)  # fmt: skip


def recommendation_dict(rec: models.Recommendation) -> dict[str, Any]:
    """The public shape of an issued recommendation."""
    return _recommendation_view({name: getattr(rec, name) for name in _VIEW_COLUMNS})


def _recommendation_view(v: dict[str, Any]) -> dict[str, Any]:
    """The public shape of a recommendation from its column values (a stored row's, or those
    just inserted: no ORM object is built for them)."""
    return {
        "id": str(v["id"]),
        "date": v["date"].isoformat(),
        "version": v["version"],
        "energy_intake_kcal": v["energy_intake_kcal"],
        "activity_delta": v["activity_delta"],
        "physical_activity_kcal": v["physical_activity_kcal"],
        "reference_kg": v["reference_kg"],
        "output_kg": v["output_kg"],
        "controller": v["controller"],
        "status": v["status"],
        "active_bounds": list(v["active_bounds"]),
        "bounds": v["inputs"].get("bounds"),
        "intake_bias_kcal": v["inputs"].get("intake_bias_kcal"),
        "model_energy_intake_kcal": v["inputs"].get("model_energy_intake_kcal"),
        "residual_slope_kg_per_day": v["residual_slope_kg_per_day"],
        "check_in_date": v["inputs"].get("check_in"),
        "reasons": v["reasons"] or [],
        "explanation": explanation.explain(reasons.from_json(v["reasons"])),
        "model_version": v["model_version"],
        "issued_at": v["issued_at"].isoformat(),
    }


def day_response_extras(
    session: Session,
    subject: models.Subject,
    day: date,
    allocator: Allocator | None,
    window: Window,
    rails: advisor.SafetyRails | None = None,
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The stored estimate for ``day`` and the next recommendation, for a day write's response
    (``window``: what the write's replay computed): :func:`advise_if_planned`, then
    :func:`store_day_extras`."""
    advice = advise_if_planned(subject, allocator, window, rails)
    return store_day_extras(session, subject, day, window, advice)


def advise_if_planned(
    subject: models.Subject,
    allocator: Allocator | None,
    window: Window,
    rails: advisor.SafetyRails | None = None,
) -> dict[str, Any] | None:
    """:func:`advise`, or None when the subject has no plan yet."""
    try:
        return advise(subject, allocator, window, rails)
    except LookupError:
        return None


def store_day_extras(
    session: Session,
    subject: models.Subject,
    day: date,
    window: Window,
    advice: dict[str, Any] | None,
) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """Store what a day write's replay left in ``window`` with the recommendation ``advice``
    (from :func:`advise`; None without a plan), and return the estimate for ``day`` and the
    recommendation's public shape. Callers hold the subject's write lock and commit."""
    recommendation = None
    if advice is not None:
        recommendation = issue(session, subject, advice, window)
    else:
        store(session, window)
    est = window.estimate_on(day_index(subject, day))
    extra = window.uncertainty_on(day_index(subject, day))
    if est is not None and extra is not None:
        return estimate_view(day, est, extra), recommendation
    rows = repository.list_estimates(session, subject.id, day, day)
    return (estimate_dict(rows[0]) if rows else None), recommendation


def estimate_view(
    day: date, est: observer.StateEstimate, uncertainty: dict[str, Any] | None = None
) -> dict[str, Any]:
    """An estimate's public shape: the served (filter's) fields from ``uncertainty``, the
    observer's beside them. A stored row from before the filter served has none: its
    compartments are the observer's."""
    observed = _observer_fields(est)
    served = {"fat_mass_kg": est.F, "lean_mass_kg": est.L, "ecf_kg": est.ECF,
              "weight_kg": est.weight}  # fmt: skip
    given = {k: v for k, v in (uncertainty or {}).items() if v is not None or k not in served}
    flags = weight_flags(given.get("weight_score_sd"))
    return {"date": day.isoformat(), **observed, **served, **given, "flags": flags}


SUSPECT_SD = 3.0  # a weigh-in this far from the filter's prediction is an outlier
WRONG_PERSON_SD = 8.0  # this far, not a body's overnight change (about 5 kg)


def weight_flags(score: float | None) -> list[str]:
    """What a morning's weigh-in suggests from its innovation in standard deviations: beyond
    3 sd a fluid shift (a salty meal, a weekend), beyond 8 sd someone else on the scale or a
    typo; the flag clears when the weight returns."""
    if score is None or abs(score) <= SUSPECT_SD:
        return []
    return ["suspected_wrong_person" if abs(score) >= WRONG_PERSON_SD else "suspected_fluid_shift"]
