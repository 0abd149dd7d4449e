"""Typed query functions. They may flush, never commit: the use case commits once."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import date
from typing import Any

from sqlalchemy import (
    BindParameter,
    DateTime,
    Table,
    and_,
    bindparam,
    cast,
    delete,
    func,
    insert,
    literal,
    null,
    select,
    union_all,
    update,
)
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session, aliased, make_transient_to_detached

from app.db.base import utcnow
from app.db.models import (
    ApiToken,
    AuditEntry,
    DayLog,
    Estimate,
    IdempotencyKey,
    Measurement,
    Plan,
    Principal,
    Recommendation,
    Subject,
)
from app.db.prepared import Prepared


def lock_subject_with_plan(session: Session, subject: Subject) -> Plan | None:
    """Take the subject's write lock (as :func:`lock_subject`), then re-read its row into
    ``subject`` and read its current plan, in one statement. Returns the plan (None without
    one); raises LookupError if the row is gone."""
    if session.get_bind().dialect.name == "postgresql":  # the lock in the same statement
        statement = _LOCK_WITH_PLAN
    else:
        lock_subject(session, subject.id)
        statement = _WITH_PLAN
    row = session.execute(
        statement, {"sid": subject.id}, execution_options={"populate_existing": True}
    ).first()
    if row is None:
        raise LookupError("no such subject")
    plan: Plan | None = row[1]
    return plan


def lock_subject(session: Session, subject_id: uuid.UUID) -> None:
    """Take the per-subject write lock for the rest of the transaction and bump the subject's
    ``revision``, in one ``UPDATE``: on PostgreSQL it locks the row; SQLite has no row locks,
    and there the write transaction's ``BEGIN IMMEDIATE`` already serialises writers."""
    session.connection().execute(_BUMP, {"sid": subject_id})


# principals and tokens


def get_principal(session: Session, principal_id: uuid.UUID) -> Principal | None:
    return session.get(Principal, principal_id)


def find_principal(session: Session, role: str, name: str) -> Principal | None:
    query = (
        select(Principal)
        .where(Principal.role == role, Principal.name == name)
        .order_by(Principal.created_at)
        .limit(1)
    )
    return session.scalars(query).first()


def token_by_hash(session: Session, token_hash: str) -> tuple[ApiToken, Principal] | None:
    """The token with ``token_hash`` and its principal (every authenticated request reads it:
    the statement is built once, ``_TOKEN_BY_HASH``)."""
    row = session.execute(_TOKEN_BY_HASH, {"token_hash": token_hash}).first()
    return None if row is None else (row[0], row[1])


def claim_token_row(session: Session, token_id: uuid.UUID) -> bool:
    """Lock the token's row unless another transaction holds it (PostgreSQL ``FOR UPDATE
    SKIP LOCKED``; on SQLite, where writers are serialised, always True)."""
    query = select(ApiToken.id).where(ApiToken.id == token_id).with_for_update(skip_locked=True)
    return session.scalar(query) is not None


def get_token(session: Session, token_id: uuid.UUID) -> tuple[ApiToken, Principal] | None:
    query = (
        select(ApiToken, Principal)
        .join(Principal, ApiToken.principal_id == Principal.id)
        .where(ApiToken.id == token_id)
    )
    row = session.execute(query).first()
    return None if row is None else (row[0], row[1])


# subjects and plans


def get_subject(session: Session, subject_id: uuid.UUID) -> Subject | None:
    """The subject unless soft-deleted (read by every subject route: ``_LIVE_SUBJECT``)."""
    return session.scalars(_LIVE_SUBJECT, {"sid": subject_id}).first()


def subject_by_external_id(
    session: Session, owner_id: uuid.UUID, external_id: str
) -> Subject | None:
    query = select(Subject).where(
        Subject.owner_id == owner_id,
        Subject.external_id == external_id,
        Subject.deleted_at.is_(None),
    )
    return session.scalars(query).first()


def list_subjects(
    session: Session, owner_id: uuid.UUID, limit: int, offset: int
) -> tuple[Sequence[Subject], int]:
    """One page of an owner's live subjects, oldest first, and the total count."""
    where = (Subject.owner_id == owner_id, Subject.deleted_at.is_(None))
    total = session.scalar(select(func.count()).select_from(Subject).where(*where)) or 0
    query = (
        select(Subject).where(*where).order_by(Subject.created_at, Subject.id).limit(limit)
    ).offset(offset)
    return session.scalars(query).all(), total


def current_plans(session: Session, subject_ids: Sequence[uuid.UUID]) -> dict[uuid.UUID, Plan]:
    """The current plan of each of several subjects."""
    latest = (
        select(Plan.subject_id, func.max(Plan.version).label("version"))
        .where(Plan.subject_id.in_(subject_ids))
        .group_by(Plan.subject_id)
        .subquery()
    )
    query = select(Plan).join(
        latest, (Plan.subject_id == latest.c.subject_id) & (Plan.version == latest.c.version)
    )
    return {plan.subject_id: plan for plan in session.scalars(query)}


def list_plans(session: Session, subject_id: uuid.UUID) -> Sequence[Plan]:
    query = select(Plan).where(Plan.subject_id == subject_id).order_by(Plan.version)
    return session.scalars(query).all()


# day logs and measurements


def get_day(session: Session, subject_id: uuid.UUID, day: date) -> DayLog | None:
    return session.get(DayLog, (subject_id, day))


def list_days(
    session: Session,
    subject_id: uuid.UUID,
    from_date: date | None = None,
    to_date: date | None = None,
) -> Sequence[DayLog]:
    """A subject's day logs in date order, optionally within [from_date, to_date]."""
    query = select(DayLog).where(DayLog.subject_id == subject_id)
    if from_date is not None:
        query = query.where(DayLog.date >= from_date)
    if to_date is not None:
        query = query.where(DayLog.date <= to_date)
    return session.scalars(query.order_by(DayLog.date)).all()


def weights_on(session: Session, subject_id: uuid.UUID, days: Sequence[date]) -> dict[date, float]:
    """The logged weights on the given dates (dates without a weight are absent)."""
    query = select(DayLog.date, DayLog.weight_kg).where(
        DayLog.subject_id == subject_id,
        DayLog.date.in_(days),
        DayLog.weight_kg.is_not(None),
    )
    return {row.date: row.weight_kg for row in session.execute(query) if row.weight_kg is not None}


def latest_weight_on_or_before(session: Session, subject_id: uuid.UUID, day: date) -> float | None:
    query = (
        select(DayLog.weight_kg)
        .where(DayLog.subject_id == subject_id, DayLog.date <= day, DayLog.weight_kg.is_not(None))
        .order_by(DayLog.date.desc())
        .limit(1)
    )
    return session.scalar(query)


def list_measurements(session: Session, subject_id: uuid.UUID) -> Sequence[Measurement]:
    query = select(Measurement).where(Measurement.subject_id == subject_id)
    return session.scalars(query.order_by(Measurement.date, Measurement.created_at)).all()


def get_measurement_on(
    session: Session, subject_id: uuid.UUID, day: date, method: str
) -> Measurement | None:
    query = select(Measurement).where(
        Measurement.subject_id == subject_id, Measurement.date == day, Measurement.method == method
    )
    return session.scalars(query).first()


# derived data: estimates and recommendations


def list_estimates(
    session: Session,
    subject_id: uuid.UUID,
    from_date: date | None = None,
    to_date: date | None = None,
) -> Sequence[Estimate]:
    query = select(Estimate).where(Estimate.subject_id == subject_id)
    if from_date is not None:
        query = query.where(Estimate.date >= from_date)
    if to_date is not None:
        query = query.where(Estimate.date <= to_date)
    return session.scalars(query.order_by(Estimate.date)).all()


def delete_estimates_from(session: Session, subject_id: uuid.UUID, from_date: date) -> None:
    """Drop the derived estimates from ``from_date`` on (before a replay rewrites them)."""
    session.execute(
        delete(Estimate).where(Estimate.subject_id == subject_id, Estimate.date >= from_date)
    )


def latest_recommendation(
    session: Session, subject_id: uuid.UUID, day: date | None = None
) -> Recommendation | None:
    """The newest version issued for ``day`` (or for the latest date when ``day`` is None)."""
    query = select(Recommendation).where(Recommendation.subject_id == subject_id)
    if day is not None:
        query = query.where(Recommendation.date == day)
    query = query.order_by(Recommendation.date.desc(), Recommendation.version.desc()).limit(1)
    return session.scalars(query).first()


def list_recommendations(session: Session, subject_id: uuid.UUID) -> Sequence[Recommendation]:
    query = select(Recommendation).where(Recommendation.subject_id == subject_id)
    return session.scalars(query.order_by(Recommendation.date, Recommendation.version)).all()


# idempotency and audit


def get_idempotency_key(
    session: Session, principal_id: uuid.UUID, subject_id: uuid.UUID | None, key: str
) -> IdempotencyKey | None:
    subject_match = (
        IdempotencyKey.subject_id.is_(None)
        if subject_id is None
        else IdempotencyKey.subject_id == subject_id
    )
    query = select(IdempotencyKey).where(
        IdempotencyKey.principal_id == principal_id, subject_match, IdempotencyKey.key == key
    )
    return session.scalars(query).first()


def add_audit(
    session: Session,
    principal_id: uuid.UUID | None,
    action: str,
    subject_id: uuid.UUID | None = None,
    detail: dict[str, Any] | None = None,
) -> None:
    """Record a write; ``detail`` must hold ids and dates only, never health values. One
    ``INSERT`` now, in the write transaction (after flushing what the session holds, which the
    entry may refer to), not an ORM object for the commit's flush."""
    session.flush()
    values = {
        "id": uuid.uuid4(),
        "principal_id": principal_id,
        "action": action,
        "subject_id": subject_id,
        "at": utcnow(),
        "detail": detail or {},
    }
    _INSERT_AUDIT.execute(session.connection(), values)


# column reads for the observer's replay: plain rows, no ORM entities (a year of history loads
# in a few milliseconds instead of tens)


def day_input_rows(
    session: Session, subject_id: uuid.UUID, from_date: date | None = None
) -> Sequence[Any]:
    """(date, weight_kg, energy_intake_kcal, activity_delta, physical_activity_kcal) per day."""
    query = select(
        DayLog.date,
        DayLog.weight_kg,
        DayLog.energy_intake_kcal,
        DayLog.activity_delta,
        DayLog.physical_activity_kcal,
    ).where(DayLog.subject_id == subject_id)
    if from_date is not None:
        query = query.where(DayLog.date >= from_date)
    return session.execute(query.order_by(DayLog.date)).all()


def issued_input_rows(
    session: Session, subject_id: uuid.UUID, from_date: date | None = None
) -> Sequence[Any]:
    """(date, energy_intake_kcal, activity_delta) of every issued version, oldest first."""
    query = select(
        Recommendation.date, Recommendation.energy_intake_kcal, Recommendation.activity_delta
    ).where(Recommendation.subject_id == subject_id)
    if from_date is not None:
        query = query.where(Recommendation.date >= from_date)
    return session.execute(query.order_by(Recommendation.date, Recommendation.version)).all()


def estimate_rows(
    session: Session,
    subject_id: uuid.UUID,
    from_date: date | None = None,
    to_date: date | None = None,
) -> Sequence[Any]:
    """The stored estimates as rows of their columns (``_STATE_COLUMNS``), in date order."""
    query = select(*_STATE_COLUMNS).where(Estimate.subject_id == subject_id)
    if from_date is not None:
        query = query.where(Estimate.date >= from_date)
    if to_date is not None:
        query = query.where(Estimate.date <= to_date)
    return session.execute(query.order_by(Estimate.date)).all()


def last_logged_date(session: Session, subject_id: uuid.UUID) -> date | None:
    """The latest date with a day log or a measurement."""
    day = session.scalar(select(func.max(DayLog.date)).where(DayLog.subject_id == subject_id))
    dxa = session.scalar(
        select(func.max(Measurement.date)).where(Measurement.subject_id == subject_id)
    )
    found = [d for d in (day, dxa) if d is not None]
    return max(found) if found else None


# The write path's statements, built once with bound parameters: building a select in Python
# and computing its cache key cost more than running it (about 0.2 ms against 0.05 ms on SQLite).

_SID: BindParameter[uuid.UUID] = bindparam("sid")
_CURRENT_PLAN = select(Plan).where(Plan.subject_id == _SID).order_by(Plan.version.desc()).limit(1)
# an estimate as the observer's state (observer.StateEstimate's fields, in its order)
_STATE_COLUMNS = (
    Estimate.date,
    Estimate.fat_mass_kg,
    Estimate.lean_mass_kg,
    Estimate.ecf_kg,
    Estimate.measured_weight_kg,
    Estimate.q,
    Estimate.days_since_dxa,
    Estimate.inputs_assumed,
    Estimate.weight_residual_kg,
)
_ESTIMATE_COLUMNS = select(*_STATE_COLUMNS, Estimate.controller_memory).where(
    Estimate.subject_id == _SID
)
_ESTIMATES_ON = _ESTIMATE_COLUMNS.where(Estimate.date.in_(bindparam("days", expanding=True)))
_ESTIMATES_ON_SORTED = _ESTIMATES_ON.order_by(Estimate.date)
_LAST_ESTIMATE_DATE = (
    select(func.max(Estimate.date)).where(Estimate.subject_id == _SID).scalar_subquery()
)
# A replay's start in one round trip: the stored estimates on the given dates, the latest one
# and every measurement, told apart by ``kind`` (measurements fill the first columns and leave
# the rest NULL). Separate index lookups under UNION ALL (an OR would scan the subject's rows).
_KIND = "kind"
_ESTIMATE_KIND, _LAST_KIND, _MEASUREMENT_KIND = 0, 1, 2
_NO_TIME = cast(null(), DateTime(timezone=True)).label("created_at")
# at most two dates, each its own parameter (a prepared statement cannot expand an IN list)
_ESTIMATES_ON_TWO = _ESTIMATE_COLUMNS.where(
    Estimate.date.in_([bindparam("day0"), bindparam("day1")])
)
_WINDOW_START_MEMBERS = (
    _ESTIMATES_ON_TWO.add_columns(literal(_ESTIMATE_KIND).label(_KIND), _NO_TIME),
    _ESTIMATE_COLUMNS.where(Estimate.date == _LAST_ESTIMATE_DATE).add_columns(
        literal(_LAST_KIND).label(_KIND), _NO_TIME
    ),
    select(
        Measurement.date,
        Measurement.fat_mass_kg,
        Measurement.lean_mass_kg,
        *(null() for _ in range(7)),  # a union's later members take the first one's types
        literal(_MEASUREMENT_KIND).label(_KIND),
        Measurement.created_at,
    ).where(Measurement.subject_id == _SID),
)
_WINDOW_START = union_all(*_WINDOW_START_MEMBERS).subquery()
_WINDOW_START_SORTED = Prepared(
    select(_WINDOW_START).order_by(
        _WINDOW_START.c.kind, _WINDOW_START.c.date, _WINDOW_START.c.created_at
    )
)
# A day write's reads in one round trip: the logs of its day window (kind 3, with every day-log
# column), and the replay's start as in _WINDOW_START (kinds 0-2). Columns a kind does not have
# are NULL; the first member fixes the types.
_DAY_KIND = 3
_DAY_TABLE = DayLog.__table__
assert isinstance(_DAY_TABLE, Table)
_DAY_COLUMNS = [c for c in _DAY_TABLE.columns if c.name not in ("subject_id", "date")]
_IN_DAY_WINDOW = and_(
    DayLog.subject_id == _SID, DayLog.date >= bindparam("first"), DayLog.date <= bindparam("last")
)
_DAY_WINDOW_SORTED = Prepared(
    select(DayLog.date, *_DAY_COLUMNS).where(_IN_DAY_WINDOW).order_by(DayLog.date)
)
_DAY_WINDOW_LOGS = select(
    DayLog.date,
    *(cast(null(), c.type).label(c.key) for c in list(_ESTIMATE_COLUMNS.selected_columns)[1:]),
    literal(_DAY_KIND).label(_KIND),
    _NO_TIME,
    *_DAY_COLUMNS,
).where(_IN_DAY_WINDOW)
# untyped: a union's later members take the first one's types, and the statement stays short
# enough for the PostgreSQL driver's cache of parsed statements (4,096 characters)
_NO_DAY = [null().label(c.name) for c in _DAY_COLUMNS]
_DAY_WINDOW_START = union_all(
    _DAY_WINDOW_LOGS,
    *(member.add_columns(*_NO_DAY) for member in _WINDOW_START_MEMBERS),
).subquery()
_DAY_WINDOW_START_SORTED = Prepared(
    select(_DAY_WINDOW_START).order_by(
        _DAY_WINDOW_START.c.kind, _DAY_WINDOW_START.c.date, _DAY_WINDOW_START.c.created_at
    )
)
_MEASUREMENT_ROWS = (
    select(Measurement.date, Measurement.fat_mass_kg, Measurement.lean_mass_kg)
    .where(Measurement.subject_id == _SID)
    .order_by(Measurement.date, Measurement.created_at)
)
_LATEST_VERSION = (
    select(Recommendation.id, Recommendation.version, Recommendation.inputs_fingerprint)
    .where(Recommendation.subject_id == _SID, Recommendation.date == bindparam("day"))
    .order_by(Recommendation.version.desc())
    .limit(1)
)
_LAST_WEIGHED = select(func.max(DayLog.date)).where(
    DayLog.subject_id == _SID, DayLog.date <= bindparam("day"), DayLog.weight_kg.is_not(None)
)
_OTHER_PLAN = aliased(Plan)


def _with_current_plan(subject: Any) -> Any:
    """``subject`` (the entity, or an alias of it) with its current plan, outer-joined."""
    latest = (
        select(func.max(_OTHER_PLAN.version))
        .where(_OTHER_PLAN.subject_id == subject.id)
        .correlate(subject)
        .scalar_subquery()
    )
    return select(subject, Plan).outerjoin(
        Plan, (Plan.subject_id == subject.id) & (Plan.version == latest)
    )


# the statements every request runs are built once: building a select and its cache key
# costs more than SQLite takes to run it (decision 0014)
_TOKEN_BY_HASH = (
    select(ApiToken, Principal)
    .join(Principal, ApiToken.principal_id == Principal.id)
    .where(ApiToken.token_hash == bindparam("token_hash"))
)
_LIVE_SUBJECT = select(Subject).where(Subject.id == _SID, Subject.deleted_at.is_(None))
_WITH_PLAN = _with_current_plan(Subject).where(Subject.id == _SID)
_SUBJECTS = Subject.__table__
assert isinstance(_SUBJECTS, Table)
_BUMP = update(_SUBJECTS).where(_SUBJECTS.c.id == _SID).values(revision=_SUBJECTS.c.revision + 1)
# PostgreSQL: the bump (which locks the row) as a data-modifying CTE, the subject's row as it
# returns it (with the new revision) and its current plan: one statement
_BUMPED = _BUMP.returning(*_SUBJECTS.c).cte("bumped")
_LOCK_WITH_PLAN = _with_current_plan(aliased(Subject, _BUMPED))
_NEWEST_VERSION = (
    select(func.max(Recommendation.version))
    .where(Recommendation.subject_id == _SID, Recommendation.date == bindparam("day"))
    .scalar_subquery()
)


def _issue(dialect: str) -> Prepared:
    """INSERT the next version SELECTed from the parameters unless the newest version carries
    the same fingerprint, RETURNING the version (PostgreSQL needs the parameters' types)."""
    table = Recommendation.__table__
    assert isinstance(table, Table)
    values = []
    for c in table.columns:
        if c.name == "version":
            values.append(func.coalesce(_NEWEST_VERSION, 0) + 1)
        else:
            param = bindparam(c.name, type_=c.type)
            values.append(cast(param, c.type) if dialect == "postgresql" else param)
    same = select(Recommendation.id).where(
        Recommendation.subject_id == _SID,
        Recommendation.date == bindparam("day"),
        Recommendation.version == _NEWEST_VERSION,
        Recommendation.inputs_fingerprint == bindparam("inputs_fingerprint"),
    )
    rows = select(*values).where(~same.exists())
    stmt = insert(table).from_select([c.name for c in table.columns], rows)
    return Prepared(stmt.returning(table.c.version), [table.c.version])


_ISSUE = {name: _issue(name) for name in ("postgresql", "sqlite")}
# On PostgreSQL the issue stores the write's estimates too, in one statement (a data-modifying
# CTE, run whatever the insert does): one round trip less. Up to this many rows; more (an edit
# further back in the history) go as a separate upsert first.
MAX_ESTIMATES_WITH_ISSUE = 8


def _issue_storing(rows: int) -> Prepared:
    table = Estimate.__table__
    assert isinstance(table, Table)
    values = [
        {c.name: bindparam(f"e{i}_{c.name}", type_=c.type) for c in table.columns}
        for i in range(rows)
    ]
    up = pg_insert(table).values(values)
    keys = {"subject_id", "date"}
    up = up.on_conflict_do_update(
        index_elements=[table.c.subject_id, table.c.date],
        set_={c.name: up.excluded[c.name] for c in table.columns if c.name not in keys},
    )
    issue = _ISSUE["postgresql"]
    return Prepared(issue.stmt.add_cte(up.cte("stored_estimates")), issue.columns)  # type: ignore[attr-defined]


_ISSUE_STORING = {n: _issue_storing(n) for n in range(1, MAX_ESTIMATES_WITH_ISSUE + 1)}


def _upsert(table: Any, dialect: str, *, returning: bool = False) -> Prepared:
    """``INSERT`` every column of ``table`` (keyed by subject and date), replacing the stored
    row of the same key; with ``returning``, the stored row comes back."""
    assert isinstance(table, Table)
    stmt: Any = (pg_insert if dialect == "postgresql" else sqlite_insert)(table)
    keys = {"subject_id", "date"}
    stmt = stmt.on_conflict_do_update(
        index_elements=[table.c.subject_id, table.c.date],
        set_={c.name: stmt.excluded[c.name] for c in table.columns if c.name not in keys},
    )
    if returning:
        return Prepared(stmt.returning(*table.columns), list(table.columns))
    return Prepared(stmt)


_DIALECTS = ("postgresql", "sqlite")
_UPSERT_ESTIMATES = {name: _upsert(Estimate.__table__, name) for name in _DIALECTS}
_UPSERT_DAY = {name: _upsert(DayLog.__table__, name, returning=True) for name in _DIALECTS}
_INSERT_AUDIT = Prepared(insert(AuditEntry), [])
_DAY_LOGGED = [c.name for c in _DAY_COLUMNS if c.name != "updated_at"]


def store_day_log(
    session: Session, subject_id: uuid.UUID, day: date, values: dict[str, Any]
) -> Any:
    """Store a day's log with ``values`` (every logged field, merged by the caller), replacing
    the stored one, in one statement that returns the stored row (a column row; no
    ORM object). For a use case that merged the day itself (``logs.put_day``)."""
    if set(values) != set(_DAY_LOGGED):
        raise ValueError(f"a day log is stored with every field: {sorted(_DAY_LOGGED)}")
    params = dict(values)
    params.update(subject_id=subject_id, date=day, updated_at=utcnow())
    stored = _UPSERT_DAY[session.connection().dialect.name].rows(session.connection(), params)
    return stored[0]


def current_plan(session: Session, subject_id: uuid.UUID) -> Plan | None:
    """The highest plan version of a subject."""
    return session.scalars(_CURRENT_PLAN, {"sid": subject_id}).first()


def estimate_memory_rows(
    session: Session, subject_id: uuid.UUID, days: Sequence[date]
) -> Sequence[Any]:
    """The stored estimates on the given dates, with the controller memory, as column rows in
    date order."""
    return (
        session.connection()
        .execute(_ESTIMATES_ON_SORTED, {"sid": subject_id, "days": list(days)})
        .all()
    )


def window_start_rows(
    session: Session, subject_id: uuid.UUID, days: Sequence[date]
) -> tuple[list[Any], Any | None, list[Any]]:
    """In one statement: the stored estimates on ``days`` (one or two dates; as
    :func:`estimate_memory_rows`), the latest stored estimate (None without any) and every
    measurement (as :func:`measurement_rows`)."""
    values = _start_values(subject_id, days)
    return _start_parts(_WINDOW_START_SORTED.rows(session.connection(), values))


def _start_values(subject_id: uuid.UUID, days: Sequence[date]) -> dict[str, Any]:
    """The parameters of a replay's start rows: the subject and one or two dates."""
    if not 1 <= len(days) <= 2:
        raise ValueError(f"one or two dates, not {len(days)}")
    return {"sid": subject_id, "day0": days[0], "day1": days[-1]}


def _start_parts(rows: Sequence[Any]) -> tuple[list[Any], Any | None, list[Any]]:
    """A replay's start rows told apart by kind: on the dates, the latest, the measurements."""
    on = [r for r in rows if r.kind == _ESTIMATE_KIND]
    last = next((r for r in rows if r.kind == _LAST_KIND), None)
    measurements = [r for r in rows if r.kind == _MEASUREMENT_KIND]
    return on, last, measurements


def day_window_rows(session: Session, subject_id: uuid.UUID, first: date, last: date) -> list[Any]:
    """The day logs of [first, last] in date order, as :func:`list_days` but through a prepared
    statement (a day write's read), as column rows: nothing is attached to the session
    (:func:`attached_day_log` makes one a persistent object)."""
    values = {"sid": subject_id, "first": first, "last": last}
    return list(_DAY_WINDOW_SORTED.rows(session.connection(), values))


def day_window_rows_and_start(
    session: Session, subject_id: uuid.UUID, first: date, last: date, days: Sequence[date]
) -> tuple[list[Any], tuple[list[Any], Any | None, list[Any]]]:
    """In one statement: :func:`day_window_rows` of [first, last] and
    :func:`window_start_rows` for ``days``."""
    values = {**_start_values(subject_id, days), "first": first, "last": last}
    rows = _DAY_WINDOW_START_SORTED.rows(session.connection(), values)
    return [r for r in rows if r.kind == _DAY_KIND], _start_parts(rows)


def attached_day_log(session: Session, subject_id: uuid.UUID, row: Any) -> DayLog:
    """The day log of a column row as a persistent object of ``session`` (no second query):
    the session's own copy if it has one, else a new one attached as if loaded."""
    key = Session.identity_key(DayLog, (subject_id, row.date))
    found = session.identity_map.get(key)
    if isinstance(found, DayLog):
        return found
    log = DayLog(subject_id=subject_id, date=row.date)
    for column in _DAY_COLUMNS:
        setattr(log, column.key, getattr(row, column.key))
    make_transient_to_detached(log)
    session.add(log)
    return log


def upsert_estimates(session: Session, rows: Sequence[dict[str, Any]]) -> None:
    """Insert estimate rows, replacing stored ones of the same subject and date (``INSERT ...
    ON CONFLICT DO UPDATE`` on both engines, the rows sent as one batch)."""
    if rows:
        connection = session.connection()
        _UPSERT_ESTIMATES[connection.dialect.name].execute_many(connection, rows)


def measurement_rows(session: Session, subject_id: uuid.UUID) -> Sequence[Any]:
    """(date, fat_mass_kg, lean_mass_kg) of every measurement, as column rows in date order."""
    return session.connection().execute(_MEASUREMENT_ROWS, {"sid": subject_id}).all()


def issue_recommendation(
    session: Session, values: dict[str, Any], estimates: Sequence[dict[str, Any]] = ()
) -> int | None:
    """Store a recommendation as the next version for its subject and date, unless the newest
    version has the same ``inputs_fingerprint``. Returns the new version, or None when the
    newest record already stands for these inputs. One statement (``INSERT ... SELECT ...
    RETURNING``); records are never updated.

    ``estimates``, rows for :func:`upsert_estimates`, are stored either way: on PostgreSQL in
    the same statement (up to ``MAX_ESTIMATES_WITH_ISSUE`` rows), otherwise just before."""
    connection = session.connection()
    params = {**values, "sid": values["subject_id"], "day": values["date"], "version": None}
    dialect = connection.dialect.name
    if estimates and dialect == "postgresql" and len(estimates) <= MAX_ESTIMATES_WITH_ISSUE:
        for i, row in enumerate(estimates):
            params.update({f"e{i}_{name}": value for name, value in row.items()})
        stored: int | None = _ISSUE_STORING[len(estimates)].scalar(connection, params)
        return stored
    upsert_estimates(session, estimates)
    version: int | None = _ISSUE[dialect].scalar(connection, params)
    return version


def last_weighed_date(session: Session, subject_id: uuid.UUID, day: date) -> date | None:
    """The latest date on or before ``day`` with a logged weight."""
    found: date | None = session.scalar(_LAST_WEIGHED, {"sid": subject_id, "day": day})
    return found
