"""Subjects and their plans: create, read, change (a new plan version), soft-delete."""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable, Mapping, Sequence
from datetime import date

from sqlalchemy.orm import Session

from app import limits
from app.core import advisor, anthropometry, energy_scale
from app.core.errors import ParameterError, PlanError
from app.core.parameters import Baseline
from app.core.trajectory import CubicReference
from app.db import repository
from app.db.base import utcnow
from app.db.models import Plan, Principal, Subject
from app.db.session import write_transaction
from app.errors import (
    Conflict,
    InvalidPlan,
    PreconditionFailed,
    PreconditionRequired,
    ValidationProblem,
)
from app.schemas.common import Page
from app.schemas.subject import (
    BaselineRead,
    BaselineSources,
    BoundsRead,
    FigureSource,
    PlanIn,
    PlanRead,
    PreferredUnits,
    PreferredUnitsRead,
    Range,
    SubjectCreate,
    SubjectRead,
    SubjectUpdate,
)
from app.services import alerts, estimation, idempotency

# the paper's values where a plan leaves them out
DEFAULT_SLOPE_KG_PER_DAY = {"body_mass": 0.05, "fat_mass": 0.02}
DEFAULT_INTAKE_CUT_KCAL = 500.0  # rho1: the intake floor is EI_bar - 500
DEFAULT_DELTA_BOUNDS = (0.0, 20.0)
# core symbols -> request fields, for errors raised by Baseline
_BASELINE_FIELDS = {
    "F": "fat_mass_kg",
    "L": "lean_mass_kg",
    "ECF": "ecf_kg",
    "EI": "energy_intake_kcal",
    "delta": "activity_delta",
}

_PLAN_FIELDS = {"y1": "target_kg", "s0": "initial_slope_kg_per_day", "horizon": "target_date"}


def etag(subject: Subject, plan: Plan) -> str:
    """Strong ETag of a subject: its plan version and last change (microseconds). Every write
    to what a subject's JSON shows sets ``updated_at`` or adds a plan version, and that JSON is
    serialised deterministically, so equal tags mean byte-equal bodies (decision 0020)."""
    stamp = round(subject.updated_at.timestamp() * 1_000_000)
    return f'"{plan.version}-{stamp}"'


def _tags(header: str) -> list[str]:
    # the ETags here never hold a comma, so a list splits on commas
    return [tag.strip() for tag in header.split(",") if tag.strip()]


def check_if_match(if_match: str | None, current: str, *, required: bool) -> None:
    """428 when ``required`` and ``If-Match`` is absent; 412 unless it is ``*`` or lists the
    current ETag under strong comparison (RFC 9110, 13.1.1: a weak ``W/`` tag never matches)."""
    if if_match is None:
        if required:
            raise PreconditionRequired(
                "A plan change needs If-Match with the ETag from a GET of the subject."
            )
        return
    given = _tags(if_match)
    if "*" not in given and current not in given:
        raise PreconditionFailed(
            "The subject changed since it was read (ETag mismatch); read it again and retry."
        )


def not_modified(if_none_match: str | None, current: str) -> bool:
    """True (a GET answers 304) when ``If-None-Match`` is ``*`` or lists the current ETag under
    weak comparison (RFC 9110, 13.1.2: ``W/`` ignored)."""
    if if_none_match is None:
        return False
    given = [tag.removeprefix("W/") for tag in _tags(if_none_match)]
    return "*" in given or current in given


_MEASURED = FigureSource(source="measured")
_DERIVED_LEAN = FigureSource(source="derived", equation="weight-minus-fat-and-ecf")
_DERIVED_ECF = FigureSource(source="derived", equation="ecf-25/70-of-fat-free-mass")
_SILVA_ECF = FigureSource(source="estimated", equation="silva-ecf")
_REMAINDER_ECF = FigureSource(source="derived", equation="weight-minus-fat-and-lean")
_ESTIMATED_FAT = FigureSource(source="estimated", equation=anthropometry.FAT_EQUATION)
_ESTIMATED_INTAKE = FigureSource(source="estimated", equation=anthropometry.INTAKE_EQUATION)


def _sources(subject: Subject) -> BaselineSources:
    return BaselineSources(
        fat_mass_kg=_ESTIMATED_FAT if subject.fat_estimated else _MEASURED,
        lean_mass_kg=_DERIVED_LEAN if subject.lean_derived else _MEASURED,
        ecf_kg=_ecf_figure(subject),
        energy_intake_kcal=_ESTIMATED_INTAKE if subject.intake_estimated else _MEASURED,
    )


def _ecf_figure(subject: Subject) -> FigureSource:
    source = estimation.ecf_source_of(subject)
    return {"silva": _SILVA_ECF, "fixed_share": _DERIVED_ECF, "remainder": _REMAINDER_ECF}.get(
        source, _MEASURED
    )


def _weight(stored: float | None, i: int) -> float:
    return advisor.DEFAULT_CHANGE_WEIGHTS[i] if stored is None else stored


def view(subject: Subject, plan: Plan) -> SubjectRead:
    scale = estimation.energy_scale_of(subject)
    return SubjectRead(
        id=subject.id,
        external_id=subject.external_id,
        sex=subject.sex,
        birth_date=subject.birth_date,
        height_cm=subject.height_cm,
        preferred_units=PreferredUnitsRead(mass=subject.mass_unit, energy=subject.energy_unit),
        baseline=BaselineRead(
            date=subject.baseline_date,
            weight_kg=subject.baseline_weight_kg,
            fat_mass_kg=subject.baseline_fat_mass_kg,
            lean_mass_kg=subject.baseline_lean_mass_kg,
            ecf_kg=subject.baseline_ecf_kg,
            lean_derived=subject.lean_derived,
            ecf_derived=subject.ecf_derived,
            energy_intake_kcal=subject.baseline_energy_intake_kcal,
            physical_activity_level=subject.baseline_physical_activity_level,
            activity_delta=subject.baseline_activity_delta,
            energy_intake_source=scale.source,
            maintenance_kcal=scale.maintenance,
            maintenance_sd_kcal=scale.maintenance_sd,
            sources=_sources(subject),
        ),
        plan=PlanRead(
            version=plan.version,
            output=plan.output,
            controller=plan.controller,
            target_kg=plan.target_kg,
            target_date=plan.target_date,
            initial_slope_kg_per_day=plan.initial_slope_kg_per_day,
            bounds=BoundsRead(
                energy_intake_kcal=Range(min=plan.ei_min, max=plan.ei_max),
                activity_delta=Range(min=plan.delta_min, max=plan.delta_max),
            ),
            ei_change_weight=_weight(plan.ei_change_weight, 0),
            delta_change_weight=_weight(plan.delta_change_weight, 1),
            max_lean_fraction_of_loss=plan.max_lean_fraction_of_loss,
            cadence=plan.cadence,
            maintenance_band_kg=_band(plan.maintenance_band_kg),
            created_at=plan.created_at,
        ),
        created_at=subject.created_at,
        updated_at=subject.updated_at,
    )


def _band(band_kg: float | None) -> float:
    """A plan's maintenance band in use (kg): its own, else the default."""
    return advisor.DEFAULT_MAINTENANCE_BAND_KG if band_kg is None else band_kg


def _age_years(birth_date: date, on: date) -> float:
    return (on - birth_date).days / 365.25


Person = tuple[anthropometry.Sex, float, float, float]


def _person(payload: SubjectCreate) -> Person | None:
    """(sex, age at the baseline date, height m, weight kg), None without age or height."""
    if payload.birth_date is None or payload.height_cm is None:
        return None
    b = payload.baseline
    return payload.sex, _age_years(payload.birth_date, b.date), payload.height_cm / 100, b.weight_kg


def _require_person(payload: SubjectCreate, missing: str) -> Person:
    for name in ("birth_date", "height_cm"):
        if getattr(payload, name) is None:
            raise ValidationProblem.single(["body", name], f"required when {missing}")
    person = _person(payload)
    assert person is not None
    return person


def _estimated_fat(payload: SubjectCreate) -> float:
    """The given fat, or the missing one by the published equation (app.core.anthropometry)
    from sex, age at the baseline date, height and weight."""
    b = payload.baseline
    if b.fat_mass_kg is not None:
        return b.fat_mass_kg
    person = _require_person(payload, "baseline.fat_mass_kg is not given (it is estimated)")
    try:
        return anthropometry.fat_mass(*person)
    except ParameterError as exc:
        raise ValidationProblem.single(["body", "baseline", exc.field], exc.message) from exc


def _energy_scale(payload: SubjectCreate) -> energy_scale.EnergyScale:
    """The subject's energy scale (decision 0026): its maintenance from the expenditure
    reference, the given intake by its source."""
    b = payload.baseline
    person: Person | None
    if b.energy_intake_kcal is None:
        source: energy_scale.IntakeSource = "estimated"
        person = _require_person(
            payload, "baseline.energy_intake_kcal is not given (it is estimated)"
        )
    else:
        source = b.energy_intake_source or "measured"
        person = _person(payload)
    if b.resting_energy_kcal is not None and person is None:
        _require_person(payload, "baseline.resting_energy_kcal is given")
    try:
        reference = None if person is None else energy_scale.reference_expenditure(
            *person, pal=b.physical_activity_level, resting_kcal=b.resting_energy_kcal
        )  # fmt: skip
        return energy_scale.energy_scale(source, b.energy_intake_kcal, reference)
    except ParameterError as exc:
        raise ValidationProblem.single(["body", "baseline", exc.field], exc.message) from exc


def _ecf_of(payload: SubjectCreate, fat: float) -> tuple[float | None, str]:
    """The baseline ECF to build with (None: derived by Baseline.from_weight) and its source:
    measured, the remainder of a given lean, Silva's equation when age and height are known and
    it leaves room for lean, else the fixed share."""
    b = payload.baseline
    if b.ecf_kg is not None:
        return b.ecf_kg, "measured"
    if b.lean_mass_kg is not None:
        return None, "remainder"
    person = _person(payload)
    if person is not None:
        ecf = anthropometry.ecf_silva(*person)
        ffm = b.weight_kg - fat
        if 0.15 * ffm < ecf < 0.6 * ffm:
            return ecf, "silva"
    return None, "fixed_share"


def _baseline(payload: SubjectCreate) -> tuple[Baseline, energy_scale.EnergyScale, str]:
    b = payload.baseline
    _check_birth_date(payload.birth_date, b.date)
    fat = _estimated_fat(payload)
    scale = _energy_scale(payload)
    ecf, ecf_source = _ecf_of(payload, fat)
    try:
        baseline = Baseline.from_weight(
            b.weight_kg, fat,
            scale.maintenance if b.energy_intake_kcal is None else b.energy_intake_kcal,
            b.activity_delta, L=b.lean_mass_kg, ECF=ecf,
        )  # fmt: skip
    except ParameterError as exc:
        field = _BASELINE_FIELDS.get(exc.field, exc.field)
        raise ValidationProblem.single(["body", "baseline", field], exc.message) from exc
    return baseline, scale, ecf_source


def measured_baseline_fat(subject: Subject, fat_kg: float, lean_kg: float | None) -> bool:
    """A DXA on the baseline date replaces an estimated baseline fat (and lean, if measured);
    derived lean/ECF are derived again. False (nothing changed) when the fat was measured.

    Raises ValidationProblem at ``fat_mass_kg``/``lean_mass_kg`` when the compartments no longer
    fit the baseline weight."""
    if not subject.fat_estimated:
        return False
    given_lean = lean_kg if lean_kg is not None else (
        None if subject.lean_derived else subject.baseline_lean_mass_kg
    )  # fmt: skip
    # an ECF by Silva's equation does not depend on the fat; the fixed share and the remainder do
    keeps_ecf = estimation.ecf_source_of(subject) in ("measured", "silva")
    given_ecf = subject.baseline_ecf_kg if keeps_ecf else None
    try:
        baseline = Baseline.from_weight(
            subject.baseline_weight_kg, fat_kg, subject.baseline_energy_intake_kcal,
            subject.baseline_activity_delta, L=given_lean, ECF=given_ecf,
        )  # fmt: skip
    except ParameterError as exc:
        field = "lean_mass_kg" if exc.field in ("L", "lean_mass_kg") else "fat_mass_kg"
        raise ValidationProblem.single(["body", field], exc.message) from exc
    subject.baseline_fat_mass_kg = baseline.F
    subject.baseline_lean_mass_kg = baseline.L
    subject.baseline_ecf_kg = baseline.ECF
    subject.lean_derived = given_lean is None
    subject.fat_estimated = False
    subject.updated_at = utcnow()
    return True


def _default_slope(output: str, gap_kg: float, horizon_days: int) -> float:
    # The paper's start slope, flattened when the gap is small: a cubic with an end slope of 0
    # stays monotone only while |s0| <= 3 |gap| / H.
    if gap_kg == 0:
        return 0.0
    magnitude = min(DEFAULT_SLOPE_KG_PER_DAY[output], 1.5 * abs(gap_kg) / horizon_days)
    return math.copysign(magnitude, gap_kg)


def _check_plan(y0_kg: float, slope: float, spec: PlanIn, horizon: int, weight_kg: float) -> None:
    """The core's checks: a monotone trajectory within the safe rate (1% of weight a week)."""
    try:
        reference = CubicReference(y0_kg, slope, spec.target_kg, 0.0, float(horizon))
        reference.check_rate(min(weight_kg, weight_kg + spec.target_kg - y0_kg))
    except PlanError as exc:
        field = _PLAN_FIELDS.get(exc.field, exc.field)
        raise InvalidPlan(
            str(exc), field=field, errors=[{"loc": ["body", "plan", field], "msg": exc.message}]
        ) from exc


def _new_plan(
    subject: Subject, spec: PlanIn, version: int, start: date, y0_kg: float, weight_kg: float
) -> Plan:
    """A checked plan row starting on ``start`` from ``y0_kg``, with defaults filled in."""
    horizon = (spec.target_date - start).days
    if horizon <= 0:
        raise ValidationProblem.single(
            ["body", "plan", "target_date"], f"must be after {start.isoformat()}"
        )
    last = limits.last_history_date(subject.baseline_date)
    if spec.target_date > last:
        raise ValidationProblem.single(
            ["body", "plan", "target_date"],
            f"must not be after {last.isoformat()} (the baseline date + "
            f"{limits.MAX_HISTORY_DAYS} days)",
        )
    slope = spec.initial_slope_kg_per_day
    if slope is None:
        slope = _default_slope(spec.output, spec.target_kg - y0_kg, horizon)
    _check_plan(y0_kg, slope, spec, horizon, weight_kg)
    intake_max = subject.baseline_energy_intake_kcal
    intake = (max(0.0, intake_max - DEFAULT_INTAKE_CUT_KCAL), intake_max)
    delta = DEFAULT_DELTA_BOUNDS
    if spec.bounds is not None and spec.bounds.energy_intake_kcal is not None:
        intake = (spec.bounds.energy_intake_kcal.min, spec.bounds.energy_intake_kcal.max)
    if spec.bounds is not None and spec.bounds.activity_delta is not None:
        delta = (spec.bounds.activity_delta.min, spec.bounds.activity_delta.max)
    return Plan(
        subject_id=subject.id, version=version, output=spec.output,
        controller=spec.controller, target_kg=spec.target_kg, target_date=spec.target_date,
        initial_slope_kg_per_day=slope, ei_min=intake[0], ei_max=intake[1],
        delta_min=delta[0], delta_max=delta[1], ei_change_weight=spec.ei_change_weight,
        delta_change_weight=spec.delta_change_weight,
        max_lean_fraction_of_loss=spec.max_lean_fraction_of_loss, cadence=spec.cadence,
        maintenance_band_kg=spec.maintenance_band_kg,
    )  # fmt: skip


def _check_birth_date(birth_date: date | None, baseline_date: date) -> None:
    if birth_date is not None and birth_date >= baseline_date:
        raise ValidationProblem.single(["body", "birth_date"], "must be before the baseline date")


def _check_external_id(session: Session, owner_id: uuid.UUID, external_id: str | None) -> None:
    if external_id is None:
        return
    if repository.subject_by_external_id(session, owner_id, external_id) is not None:
        raise Conflict(f"A subject with external_id {external_id!r} already exists.")


def _no_headers(_view: SubjectRead, _tag: str) -> Mapping[str, str]:
    return {}


def create_subject(
    session: Session,
    owner: Principal,
    payload: SubjectCreate,
    key: str | None,
    headers: Callable[[SubjectRead, str], Mapping[str, str]] = _no_headers,
) -> tuple[SubjectRead, str] | idempotency.Replay:
    """Store a subject (missing lean/ECF derived and marked) with plan version 1. Commits; a
    retry with the same ``key`` answers the stored response, with the ``headers`` the first
    answer had (given its body and ETag)."""
    baseline, scale, ecf_source = _baseline(payload)
    with write_transaction(session):
        claim = idempotency.claim(session, owner.id, None, key, "subjects", payload)
        if claim is not None and claim.replay is not None:
            return claim.replay
        _check_external_id(session, owner.id, payload.external_id)
        subject, plan = _store_subject(session, owner, payload, baseline, scale, ecf_source)
        result, tag = view(subject, plan), etag(subject, plan)
        idempotency.record(session, claim, 201, result, headers(result, tag))
    return result, tag


def _store_subject(
    session: Session,
    owner: Principal,
    payload: SubjectCreate,
    baseline: Baseline,
    scale: energy_scale.EnergyScale,
    ecf_source: str,
) -> tuple[Subject, Plan]:
    b = payload.baseline
    subject = Subject(
        owner_id=owner.id, external_id=payload.external_id, sex=payload.sex,
        birth_date=payload.birth_date, height_cm=payload.height_cm, baseline_date=b.date,
        baseline_weight_kg=b.weight_kg, baseline_fat_mass_kg=baseline.F,
        baseline_lean_mass_kg=baseline.L, baseline_ecf_kg=baseline.ECF,
        lean_derived=b.lean_mass_kg is None, ecf_derived=b.ecf_kg is None,
        baseline_energy_intake_kcal=baseline.EI, baseline_activity_delta=baseline.delta,
        fat_estimated=b.fat_mass_kg is None, intake_estimated=b.energy_intake_kcal is None,
        baseline_physical_activity_level=(
            None if scale.source == "measured" else b.physical_activity_level
        ),
        energy_intake_source=scale.source, ecf_source=ecf_source,
        baseline_resting_energy_kcal=b.resting_energy_kcal,
        maintenance_kcal=scale.maintenance, maintenance_sd_kcal=scale.maintenance_sd,
        intake_bias_prior_kcal=scale.bias, intake_bias_prior_sd_kcal=scale.bias_sd,
        **_units_columns(payload.preferred_units),
    )  # fmt: skip
    session.add(subject)
    session.flush()
    y0 = b.weight_kg if payload.plan.output == "body_mass" else baseline.F
    plan = _new_plan(subject, payload.plan, 1, b.date, y0, b.weight_kg)
    session.add(plan)
    session.flush()
    repository.add_audit(session, owner.id, "subject.create", subject.id, {"plan_version": 1})
    return subject, plan


def _units_columns(units: PreferredUnits | None) -> dict[str, str]:
    given = units or PreferredUnits()
    return {"mass_unit": given.mass, "energy_unit": given.energy}


def read_subject(session: Session, subject: Subject) -> tuple[SubjectRead, str]:
    """The subject with its current plan, and its ETag."""
    plan = repository.current_plan(session, subject.id)
    assert plan is not None, "every subject is created with a plan"
    return view(subject, plan), etag(subject, plan)


def list_subjects(
    session: Session, owner: Principal, limit: int, offset: int, external_id: str | None = None
) -> Page[SubjectRead]:
    if external_id is not None:
        found = repository.subject_by_external_id(session, owner.id, external_id)
        rows: Sequence[Subject] = [found] if found is not None and offset == 0 else []
        total = 0 if found is None else 1
    else:
        rows, total = repository.list_subjects(session, owner.id, limit, offset)
    plans = repository.current_plans(session, [row.id for row in rows])
    items = [view(row, plans[row.id]) for row in rows]
    return Page[SubjectRead](items=items, total=total, limit=limit, offset=offset)


def update_subject(
    session: Session,
    principal: Principal,
    subject: Subject,
    payload: SubjectUpdate,
    if_match: str | None,
) -> tuple[SubjectRead, str]:
    """Change descriptive fields and/or add a plan version, under If-Match (required for a
    plan: a new plan replaces the whole plan read before). Commits."""
    with write_transaction(session, subject) as plan:
        assert plan is not None, "every subject is created with a plan"
        check_if_match(if_match, etag(subject, plan), required=payload.plan is not None)
        fields = payload.model_fields_set
        if "external_id" in fields and payload.external_id != subject.external_id:
            _check_external_id(session, subject.owner_id, payload.external_id)
            subject.external_id = payload.external_id
        if "birth_date" in fields:
            _check_birth_date(payload.birth_date, subject.baseline_date)
            subject.birth_date = payload.birth_date
        if "height_cm" in fields:
            subject.height_cm = payload.height_cm
        if payload.preferred_units is not None:  # the members sent; the others are kept
            sent = payload.preferred_units.model_fields_set
            if "mass" in sent:
                subject.mass_unit = payload.preferred_units.mass
            if "energy" in sent:
                subject.energy_unit = payload.preferred_units.energy
        if payload.sex is not None:
            subject.sex = payload.sex
        detail: dict[str, object] = {"fields": sorted(fields)}
        if payload.plan is not None:
            # a new version starts today (the baseline day at the earliest) from the latest
            # estimate
            start = max(subject.baseline_date, limits.today_utc())
            known = repository.list_estimates(session, subject.id, to_date=start)
            weight = known[-1].weight_kg if known else subject.baseline_weight_kg
            fat = known[-1].fat_mass_kg if known else subject.baseline_fat_mass_kg
            y0 = weight if payload.plan.output == "body_mass" else fat
            plan = _new_plan(subject, payload.plan, plan.version + 1, start, y0, weight)
            session.add(plan)
            detail["plan_version"] = plan.version
        subject.updated_at = utcnow()
        session.flush()
        if payload.plan is not None:
            # the estimates and the controller memories they carry depend on the plan:
            # rebuild them
            replayed = estimation.replay(session, subject, plan, subject.baseline_date)
            estimation.store(session, replayed)
            alerts.evaluate(session, subject, subject.baseline_date)
        repository.add_audit(session, principal.id, "subject.update", subject.id, detail)
    return view(subject, plan), etag(subject, plan)


def delete_subject(session: Session, principal: Principal, subject: Subject) -> None:
    """Hide the subject (soft delete: its health records are kept). Commits."""
    with write_transaction(session, subject):
        now = utcnow()
        subject.deleted_at = now
        subject.updated_at = now
        repository.add_audit(session, principal.id, "subject.delete", subject.id)


def plans_of(session: Session, subject: Subject) -> Sequence[Plan]:
    return repository.list_plans(session, subject.id)
