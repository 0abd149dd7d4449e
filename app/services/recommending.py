"""Use cases that read derived data: estimates, recommendations and subject forecasts."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from datetime import date
from typing import Any

from sqlalchemy.orm import Session

from app import limits
from app.core import advisor, hall_plant, intake_bias, model
from app.core.allocation import Allocator
from app.db import repository
from app.db.models import Plan, Subject
from app.db.session import write_transaction
from app.errors import NotFound, ValidationProblem
from app.schemas.common import Page
from app.schemas.estimate import EstimateRead, RecommendationRead, ReferencePoint
from app.schemas.forecast import SubjectForecastRequest, SubjectForecastResponse
from app.services import estimation, forecasting, logs


def list_estimates(
    session: Session,
    subject: Subject,
    from_date: date | None,
    to_date: date | None,
    limit: int | None = None,
    offset: int = 0,
) -> Page[EstimateRead]:
    """One page of the daily estimates in date order (every one when ``limit`` is None)."""
    rows, total = repository.page_estimates(session, subject.id, from_date, to_date, limit, offset)
    items = [EstimateRead.model_validate(estimation.estimate_dict(r)) for r in rows]
    return Page[EstimateRead](
        items=items, total=total, limit=total if limit is None else limit, offset=offset
    )


def list_recommendations(
    session: Session,
    subject: Subject,
    from_date: date | None = None,
    to_date: date | None = None,
    limit: int | None = None,
    offset: int = 0,
) -> Page[RecommendationRead]:
    """One page of the issued recommendations in date and version order."""
    rows, total = repository.page_recommendations(
        session, subject.id, from_date, to_date, limit, offset
    )
    items = [RecommendationRead.model_validate(estimation.recommendation_dict(r)) for r in rows]
    return Page[RecommendationRead](
        items=items, total=total, limit=total if limit is None else limit, offset=offset
    )


def reference(
    session: Session, subject: Subject, from_date: date | None, to_date: date | None
) -> Sequence[ReferencePoint]:
    """The current plan's reference per morning over [from, to] (default: the plan's start to
    its target date); empty without a plan. 422 for a span over ten years."""
    plan = repository.current_plan(session, subject.id)
    if plan is None:
        return []
    estimates = estimation.stored_estimates(session, subject, plan)
    ref = estimation.plan_spec(subject, plan, estimates).reference
    first = estimation.day_index(subject, from_date) if from_date else int(ref.start_day)
    last = estimation.day_index(subject, to_date) if to_date else int(ref.start_day + ref.horizon)
    first = max(first, 0)
    if last - first > limits.MAX_REFERENCE_DAYS:
        raise ValidationProblem.single(
            ["query", "to"], f"at most {limits.MAX_REFERENCE_DAYS} days per request"
        )
    return [
        ReferencePoint(date=estimation.date_of(subject, d), day=d, reference_kg=ref.value(d))
        for d in range(first, last + 1)
    ]


def current(
    session: Session,
    subject: Subject,
    allocator: Allocator,
    on: date | None = None,
    rails: advisor.SafetyRails | None = None,
) -> RecommendationRead:
    """The recommendation for ``on`` (default: the day after the latest log): the stored record,
    or a new version issued and committed. ``on`` before the day after the latest log is a 422
    (past advice is in the history); after it, the advice is for ``on`` and says ``stale`` once
    nothing was logged for more than the gap limit (decision 0033).

    A read may issue a record, so it runs in a write transaction under the subject's lock.
    """
    with write_transaction(session, subject):
        try:
            if on is None:
                rec = estimation.current_recommendation(session, subject, allocator, rails=rails)
            else:
                rec = _recommendation_on(session, subject, allocator, on, rails)
        except LookupError as exc:
            raise NotFound("The subject has no plan.") from exc
    return RecommendationRead.model_validate(rec)


def _recommendation_on(
    session: Session,
    subject: Subject,
    allocator: Allocator,
    on: date,
    rails: advisor.SafetyRails | None,
) -> dict[str, Any]:
    """The recommendation for ``on``: 422 before the day after the latest log, the current
    one on it, a later day's after it."""
    advised = estimation.last_day(session, subject)
    day = estimation.day_index(subject, on)
    if day == advised:
        return estimation.current_recommendation(session, subject, allocator, rails=rails)
    if day < advised:
        first = estimation.date_of(subject, advised).isoformat()
        raise ValidationProblem.single(
            ["query", "date"],
            f"advice is issued from {first}, the day after the latest log; earlier advice is "
            "in GET .../recommendations",
        )
    logs.check_date(subject, on, ["query", "date"])
    return estimation.recommendation_on(session, subject, allocator, day, advised, rails)


@dataclass(frozen=True, slots=True)
class ForecastInputs:
    """Everything a subject's forecast reads from the store; computing from it reads nothing."""

    subject: Subject
    request: SubjectForecastRequest
    plan: Plan | None
    estimates: Sequence[Any]
    state: intake_bias.FilterState | None


def forecast(
    session: Session,
    subject: Subject,
    request: SubjectForecastRequest,
    allocator: Allocator,
    rails: advisor.SafetyRails | None = None,
) -> SubjectForecastResponse:
    """Forecast from the latest estimate, under a schedule or under the plan's controller, on
    the paper's model or Hall's (422 when the subject lacks what Hall's needs)."""
    return compute_forecast(read_forecast(session, subject, request), allocator, rails)


def read_forecast(
    session: Session, subject: Subject, request: SubjectForecastRequest
) -> ForecastInputs:
    """Every read of a subject's forecast (the caller may give its session back afterwards:
    the computing may take seconds)."""
    plan = repository.current_plan(session, subject.id)
    estimates = estimation.stored_estimates(session, subject, plan)
    start = estimates[-1]
    _check_calendar(subject, start.day + request.days)
    state = estimation.filter_state_on(session, subject, start.day)
    return ForecastInputs(subject, request, plan, estimates, state)


def compute_forecast(
    inputs: ForecastInputs, allocator: Allocator, rails: advisor.SafetyRails | None = None
) -> SubjectForecastResponse:
    """A subject's forecast from what :func:`read_forecast` read; touches no database."""
    subject, request, plan, estimates, state = (
        inputs.subject, inputs.request, inputs.plan, inputs.estimates, inputs.state
    )  # fmt: skip
    start = estimates[-1]
    plant = model.Plant(estimation.PARAMS, estimation.baseline_of(subject))
    person = (
        _hall_person(subject, estimation.date_of(subject, start.day))
        if request.model == "hall"
        else None
    )
    if request.schedule is not None:
        schedule = [
            model.ScheduleEntry(s.from_day, s.energy_intake_kcal, s.activity_delta)
            for s in request.schedule
        ]
        if not schedule or schedule[0].from_day > 0:
            # until the schedule's first entry, the inputs of the latest day hold
            last = estimation.inputs_before(subject, state)
            schedule.insert(0, model.ScheduleEntry(0, *last))
        traj = (
            model.forecast(plant, request.days, schedule, x0=start.x)
            if person is None
            else hall_plant.forecast(person, request.days, schedule, x0=person.state_of(start.x))
        )
        days = [start.day + int(d) for d in traj.day]
        first = schedule[0]
        EI, delta = forecasting.daily_inputs(schedule, request.days, first.EI, first.delta)
        spread = _spread(subject, plan, start, state, EI, delta)
        return SubjectForecastResponse(
            mode="schedule",
            day=days,
            date=[estimation.date_of(subject, d).isoformat() for d in days],
            weight_kg=traj.weight.tolist(),
            fat_mass_kg=traj.F.tolist(),
            lean_mass_kg=traj.L.tolist(),
            ecf_kg=traj.ECF.tolist(),
            model=request.model,
            **forecasting.bands(traj.F, traj.L, traj.ECF, spread),
        )
    if plan is None:
        raise NotFound("The subject has no plan to forecast under.")
    # the plan's intake bounds are in what the subject logs; the body takes in the bias more
    bias = 0.0 if state is None else state.z[3]
    spec = estimation.plan_spec(subject, plan, estimates)
    if rails is not None:
        spec = replace(spec, rails=rails)
    spec = estimation.eaten_spec(spec, bias)
    body: advisor.DayPlant[Any] = plant if person is None else person
    states, advice = advisor.project(
        estimation.control_model(subject, plan), body, spec, estimates,
        {start.day - 1: estimation.inputs_before(subject, state)},
        request.days, allocator,
    )  # fmt: skip
    spread = _spread(
        subject, plan, start, state,
        [a.energy_intake for a in advice], [a.delta for a in advice],
    )  # fmt: skip
    return SubjectForecastResponse(
        mode="plan",
        day=[s.day for s in states],
        date=[estimation.date_of(subject, s.day).isoformat() for s in states],
        weight_kg=[s.weight for s in states],
        fat_mass_kg=[s.F for s in states],
        lean_mass_kg=[s.L for s in states],
        ecf_kg=[s.ECF for s in states],
        energy_intake_kcal=[a.energy_intake for a in advice],
        activity_delta=[a.delta for a in advice],
        model=request.model,
        **forecasting.bands(
            [s.F for s in states], [s.L for s in states], [s.ECF for s in states], spread
        ),
    )


def _check_calendar(subject: Subject, last_day: int) -> None:
    """422 at ``body.days`` when the forecast's last day falls after 9999-12-31 (a subject
    stored before the baseline bounds of decision 0019 may sit near the calendar's end)."""
    if subject.baseline_date.toordinal() + last_day > date.max.toordinal():
        raise ValidationProblem.single(
            ["body", "days"],
            f"the forecast would end after {date.max.isoformat()}, the calendar's last day",
        )


def _spread(
    subject: Subject,
    plan: Any,
    start: Any,
    state: intake_bias.FilterState | None,
    EI: Sequence[float],
    delta: Sequence[float],
) -> Any:
    """The forecast's deviations per morning from the stored filter state ``state`` of its
    first morning (the baseline's uncertainty when none is stored)."""
    control = estimation.control_model(subject, plan)
    if state is None:
        z0: tuple[float, ...] = (*start.x, 0.0, 0.0)
        P0 = intake_bias.baseline_covariance(estimation.prior_of(subject, []))
    else:
        z0, P0 = state.z, state.covariance
    return intake_bias.forecast_spread(control, forecasting.NOISE, z0, P0, EI, delta)


_ADULT_AGE = 18


def _hall_person(subject: Subject, on: date) -> hall_plant.HallPlant:
    """Hall's person for ``subject``: its sex, age on ``on`` (completed years) and height, in
    balance at the baseline's weight, fat, intake and activity. 422 at ``body.model`` when the
    subject lacks any of the three or is not an adult on ``on``."""
    sex, birth, height = subject.sex, subject.birth_date, subject.height_cm
    known = {"sex": sex in ("male", "female"), "birth_date": birth is not None,
             "height_cm": height is not None}  # fmt: skip
    missing = [name for name, ok in known.items() if not ok]
    if missing or birth is None or height is None:
        raise ValidationProblem.single(
            ["body", "model"],
            "Hall's adult model needs the subject's sex, birth_date and height_cm; "
            f"missing: {', '.join(missing)}",
        )
    age = on.year - birth.year - ((on.month, on.day) < (birth.month, birth.day))
    if age < _ADULT_AGE:
        raise ValidationProblem.single(
            ["body", "model"],
            f"Hall's adult model is for adults; the subject is {age} on {on.isoformat()}",
        )
    base = estimation.baseline_of(subject)
    who = hall_plant.HallSubject("male" if sex == "male" else "female", float(age), height / 100)
    return hall_plant.HallPlant.for_subject(who, base.weight, base.F, base.EI, base.delta)
