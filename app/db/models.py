"""ORM tables. CHECK constraints repeat the schemas' physical ranges as the last line of defence."""

from __future__ import annotations

import uuid
from datetime import date, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    CheckConstraint,
    Double,
    ForeignKey,
    Index,
    Integer,
    String,
    UniqueConstraint,
    event,
    false,
    text,
)
from sqlalchemy.orm import Mapped, mapped_column, relationship, validates

from app import names
from app.core.alerts import RULES as ALERT_RULES
from app.core.units import ENERGY_UNITS, MASS_UNITS
from app.core.vocabulary import CADENCES, CONTROLLERS, OUTPUTS, STATUSES
from app.db.base import Base, utcnow

ROLES = ("admin", "clinician", "device")
SEXES = ("female", "male")
RECOMMENDATION_STATUSES = STATUSES
# a measurement's standing (decision 0031): accepted and confirmed ones feed the estimates,
# held and rejected ones do not
MEASUREMENT_STATUSES = ("accepted", "held", "confirmed", "rejected")
COUNTED_MEASUREMENT_STATUSES = ("accepted", "confirmed")


def _one_of(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


def _between(column: str, low: float, high: float, nullable: bool = True) -> str:
    rule = f"{column} >= {low} AND {column} <= {high}"
    return f"{column} IS NULL OR ({rule})" if nullable else rule


class Principal(Base):
    """Someone or something holding tokens: an admin, a clinician or one subject's device."""

    __tablename__ = "principals"
    __table_args__ = (
        CheckConstraint(_one_of("role", ROLES), name="role"),
        CheckConstraint(
            "(role = 'device' AND subject_id IS NOT NULL AND owner_id IS NOT NULL)"
            " OR (role <> 'device' AND subject_id IS NULL)",
            name="device_binding",
        ),
        # one clinician (one admin) per name as read, whatever its Unicode form or case
        # (migration 0012); devices may share a name ("phone")
        Index(
            "uq_principals_role_name_key",
            "role",
            "name_key",
            unique=True,
            sqlite_where=text("role <> 'device'"),
            postgresql_where=text("role <> 'device'"),
        ),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    name: Mapped[str] = mapped_column(String(200))
    # app.names.name_key(name), set with the name
    name_key: Mapped[str] = mapped_column(String(64))
    role: Mapped[str] = mapped_column(String(16))
    owner_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("principals.id"), index=True)
    subject_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("subjects.id", use_alter=True), index=True
    )
    created_at: Mapped[datetime] = mapped_column(default=utcnow)

    tokens: Mapped[list[ApiToken]] = relationship(back_populates="principal", lazy="raise")

    @validates("name")
    def _keyed(self, _: str, name: str) -> str:
        self.name_key = names.name_key(name)
        return name


class ApiToken(Base):
    """A bearer token; only the SHA-256 of the secret is stored."""

    __tablename__ = "api_tokens"

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    principal_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("principals.id", ondelete="CASCADE"), index=True
    )
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime | None]
    revoked_at: Mapped[datetime | None]
    last_used_at: Mapped[datetime | None]

    principal: Mapped[Principal] = relationship(back_populates="tokens", lazy="raise")


class Subject(Base):
    """A person followed by a clinician, with the baseline that calibrates the model."""

    __tablename__ = "subjects"
    __table_args__ = (
        CheckConstraint(_one_of("sex", SEXES), name="sex"),
        CheckConstraint(_one_of("mass_unit", MASS_UNITS), name="mass_unit"),
        CheckConstraint(_one_of("energy_unit", ENERGY_UNITS), name="energy_unit"),
        CheckConstraint(_between("height_cm", 50, 272), name="height_cm"),
        CheckConstraint(_between("baseline_weight_kg", 20, 400, False), name="baseline_weight"),
        CheckConstraint(
            "baseline_fat_mass_kg > 0 AND baseline_fat_mass_kg < baseline_weight_kg",
            name="baseline_fat",
        ),
        CheckConstraint("baseline_lean_mass_kg > 0", name="baseline_lean"),
        CheckConstraint("baseline_ecf_kg > 0", name="baseline_ecf"),
        CheckConstraint(
            "baseline_energy_intake_kcal > 0 AND baseline_energy_intake_kcal <= 15000",
            name="baseline_intake",
        ),
        CheckConstraint(_between("baseline_activity_delta", 0, 100, False), name="baseline_delta"),
        CheckConstraint(
            _between("baseline_physical_activity_level", 1.2, 2.5), name="baseline_pal"
        ),
        Index(
            "uq_subjects_owner_id_external_id",
            "owner_id",
            "external_id",
            unique=True,
            sqlite_where=text("deleted_at IS NULL"),
            postgresql_where=text("deleted_at IS NULL"),
        ),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    owner_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("principals.id"), index=True)
    external_id: Mapped[str | None] = mapped_column(String(100))
    sex: Mapped[str] = mapped_column(String(8))
    birth_date: Mapped[date | None]
    height_cm: Mapped[float | None] = mapped_column(Double)
    baseline_date: Mapped[date]
    baseline_weight_kg: Mapped[float] = mapped_column(Double)
    baseline_fat_mass_kg: Mapped[float] = mapped_column(Double)
    baseline_lean_mass_kg: Mapped[float] = mapped_column(Double)
    baseline_ecf_kg: Mapped[float] = mapped_column(Double)
    lean_derived: Mapped[bool]
    ecf_derived: Mapped[bool]
    baseline_energy_intake_kcal: Mapped[float] = mapped_column(Double)
    baseline_activity_delta: Mapped[float] = mapped_column(Double)
    # estimated from sex, age, height and weight (app.core.anthropometry) rather than measured
    fat_estimated: Mapped[bool] = mapped_column(default=False, server_default=false())
    intake_estimated: Mapped[bool] = mapped_column(default=False, server_default=false())
    baseline_physical_activity_level: Mapped[float | None] = mapped_column(Double)
    # the energy scale and the baseline's sources (migration 0011, decision 0026); NULL on
    # subjects from before it: a given intake was taken as measured, a derived ECF was the
    # fixed share
    energy_intake_source: Mapped[str | None] = mapped_column(String(16))
    ecf_source: Mapped[str | None] = mapped_column(String(16))
    baseline_resting_energy_kcal: Mapped[float | None] = mapped_column(Double)
    maintenance_kcal: Mapped[float | None] = mapped_column(Double)
    maintenance_sd_kcal: Mapped[float | None] = mapped_column(Double)
    intake_bias_prior_kcal: Mapped[float | None] = mapped_column(Double)
    intake_bias_prior_sd_kcal: Mapped[float | None] = mapped_column(Double)
    # the units the subject's figures are shown in by default (migration 0019); stored SI
    mass_unit: Mapped[str] = mapped_column(String(4), default="kg", server_default="kg")
    energy_unit: Mapped[str] = mapped_column(String(4), default="kcal", server_default="kcal")
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    deleted_at: Mapped[datetime | None]

    plans: Mapped[list[Plan]] = relationship(lazy="raise", order_by="Plan.version")


class Plan(Base):
    """One version of a subject's plan; the current plan is the highest version."""

    __tablename__ = "plans"
    __table_args__ = (
        UniqueConstraint("subject_id", "version"),
        CheckConstraint("version >= 1", name="version"),
        CheckConstraint(_one_of("output", OUTPUTS), name="output"),
        CheckConstraint(_one_of("controller", CONTROLLERS), name="controller"),
        CheckConstraint(_between("target_kg", 1, 400, False), name="target_kg"),
        CheckConstraint("ei_min >= 0 AND ei_min <= ei_max AND ei_max <= 15000", name="ei_bounds"),
        CheckConstraint(
            "delta_min >= 0 AND delta_min <= delta_max AND delta_max <= 100", name="delta_bounds"
        ),
        CheckConstraint(_between("ei_change_weight", 0, 1000), name="ei_change_weight"),
        CheckConstraint(_between("delta_change_weight", 0, 1e6), name="delta_change_weight"),
        CheckConstraint(
            _between("max_lean_fraction_of_loss", 0, 1), name="max_lean_fraction_of_loss"
        ),
        CheckConstraint(_one_of("cadence", CADENCES), name="cadence"),
        CheckConstraint(
            "maintenance_band_kg IS NULL"
            " OR (maintenance_band_kg > 0 AND maintenance_band_kg <= 10)",
            name="maintenance_band_kg",
        ),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    # no index of its own: the unique key leads with it (migration 0003)
    subject_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("subjects.id"))
    version: Mapped[int] = mapped_column(Integer)
    output: Mapped[str] = mapped_column(String(16))
    controller: Mapped[str] = mapped_column(String(16))
    target_kg: Mapped[float] = mapped_column(Double)
    target_date: Mapped[date]
    initial_slope_kg_per_day: Mapped[float] = mapped_column(Double)
    ei_min: Mapped[float] = mapped_column(Double)
    ei_max: Mapped[float] = mapped_column(Double)
    delta_min: Mapped[float] = mapped_column(Double)
    delta_max: Mapped[float] = mapped_column(Double)
    # the allocator's day-to-day change weights (None: the defaults) and composition goal
    ei_change_weight: Mapped[float | None] = mapped_column(Double)
    delta_change_weight: Mapped[float | None] = mapped_column(Double)
    max_lean_fraction_of_loss: Mapped[float | None] = mapped_column(Double)
    # daily or weekly advice (decision 0038) and, weekly, the maintenance band (None: default)
    cadence: Mapped[str] = mapped_column(String(8), default="daily", server_default="daily")
    maintenance_band_kg: Mapped[float | None] = mapped_column(Double)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class DayLog(Base):
    """What was logged for one calendar day: morning weight, that day's intake and activity."""

    __tablename__ = "day_logs"
    __table_args__ = (
        CheckConstraint(_between("weight_kg", 20, 400), name="weight"),
        CheckConstraint(_between("energy_intake_kcal", 0, 15000), name="intake"),
        CheckConstraint(_between("carbohydrate_g", 0, 4000), name="carbohydrate"),
        CheckConstraint(_between("fat_g", 0, 2000), name="fat"),
        CheckConstraint(_between("protein_g", 0, 4000), name="protein"),
        CheckConstraint(_between("activity_delta", 0, 100), name="activity_delta"),
        CheckConstraint(_between("physical_activity_kcal", 0, 20000), name="activity_kcal"),
        CheckConstraint(
            "activity_delta IS NULL OR physical_activity_kcal IS NULL", name="one_activity"
        ),
    )

    subject_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("subjects.id"), primary_key=True)
    date: Mapped[date] = mapped_column(primary_key=True)
    weight_kg: Mapped[float | None] = mapped_column(Double)
    energy_intake_kcal: Mapped[float | None] = mapped_column(Double)
    carbohydrate_g: Mapped[float | None] = mapped_column(Double)
    fat_g: Mapped[float | None] = mapped_column(Double)
    protein_g: Mapped[float | None] = mapped_column(Double)
    activity_delta: Mapped[float | None] = mapped_column(Double)
    physical_activity_kcal: Mapped[float | None] = mapped_column(Double)
    note: Mapped[str | None] = mapped_column(String(500))
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)


class Measurement(Base):
    """A body-composition measurement (DXA): fat mass, optionally lean mass."""

    __tablename__ = "measurements"
    __table_args__ = (
        UniqueConstraint("subject_id", "date", "method"),
        CheckConstraint("method = 'dxa'", name="method"),
        CheckConstraint("fat_mass_kg > 0 AND fat_mass_kg < 400", name="fat_mass"),
        CheckConstraint(
            "lean_mass_kg IS NULL OR (lean_mass_kg > 0 AND lean_mass_kg < 400)", name="lean_mass"
        ),
        CheckConstraint(_one_of("status", MEASUREMENT_STATUSES), name="status"),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    # no index of its own: the unique key leads with it (migration 0003)
    subject_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("subjects.id"))
    date: Mapped[date]
    method: Mapped[str] = mapped_column(String(16))
    fat_mass_kg: Mapped[float] = mapped_column(Double)
    lean_mass_kg: Mapped[float | None] = mapped_column(Double)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    # held: far from what the estimator expected, kept out of the estimates until a clinician
    # (or a second measurement that agrees) confirms it (migration 0013)
    status: Mapped[str] = mapped_column(
        String(16), default="accepted", server_default=text("'accepted'")
    )
    status_reason: Mapped[str | None] = mapped_column(String(300))


class Estimate(Base):
    """The estimate for the morning of one day (derived data, rebuilt on replay): the filter's
    compartments and intervals as served, the observer's beside them (decision 0026)."""

    __tablename__ = "estimates"
    __table_args__ = (
        CheckConstraint("q >= 0 AND q <= 1", name="q"),
        CheckConstraint("days_since_dxa IS NULL OR days_since_dxa >= 0", name="days_since_dxa"),
    )

    subject_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("subjects.id"), primary_key=True)
    date: Mapped[date] = mapped_column(primary_key=True)
    fat_mass_kg: Mapped[float] = mapped_column(Double)
    lean_mass_kg: Mapped[float] = mapped_column(Double)
    ecf_kg: Mapped[float] = mapped_column(Double)
    weight_kg: Mapped[float] = mapped_column(Double)
    measured_weight_kg: Mapped[float | None] = mapped_column(Double)
    days_since_dxa: Mapped[int | None] = mapped_column(Integer)
    inputs_assumed: Mapped[bool]
    q: Mapped[float] = mapped_column(Double)
    weight_residual_kg: Mapped[float | None] = mapped_column(Double)
    # the current plan controller's running integral through this morning (NULL: not known
    # yet, e.g. a row from before migration 0002; the next write replays from the baseline)
    controller_memory: Mapped[float | None] = mapped_column(Double)
    # 90% intervals and the intake-bias filter (migration 0007, decision 0023); NULL on rows
    # from before it: the next write to such a subject replays it from the baseline
    fat_mass_low_kg: Mapped[float | None] = mapped_column(Double)
    fat_mass_high_kg: Mapped[float | None] = mapped_column(Double)
    lean_mass_low_kg: Mapped[float | None] = mapped_column(Double)
    lean_mass_high_kg: Mapped[float | None] = mapped_column(Double)
    ecf_low_kg: Mapped[float | None] = mapped_column(Double)
    ecf_high_kg: Mapped[float | None] = mapped_column(Double)
    weight_low_kg: Mapped[float | None] = mapped_column(Double)
    weight_high_kg: Mapped[float | None] = mapped_column(Double)
    # the morning's weigh-in against the filter's prediction, in standard deviations (beyond
    # 2: Huber-weighted, beyond 3: flagged; migration 0014)
    weight_score_sd: Mapped[float | None] = mapped_column(Double)
    # the weigh-in the observer was fed: the reading less the filter's transient water and
    # scale offset (an outlier pulled in first); NULL: the reading (rows from before it)
    observer_weight_kg: Mapped[float | None] = mapped_column(Double)
    intake_bias_kcal: Mapped[float | None] = mapped_column(Double)
    intake_bias_low_kcal: Mapped[float | None] = mapped_column(Double)
    intake_bias_high_kcal: Mapped[float | None] = mapped_column(Double)
    adherence: Mapped[float | None] = mapped_column(Double)
    # the filter's whole state on this morning (intake_bias.FilterState.to_list), to resume from
    filter_state: Mapped[list[float | None] | None] = mapped_column(JSON)
    # the soft-switching observer's compartments (migration 0011): the controllers' input and
    # what a replay resumes the observer from
    observer_fat_mass_kg: Mapped[float | None] = mapped_column(Double)
    observer_lean_mass_kg: Mapped[float | None] = mapped_column(Double)
    observer_ecf_kg: Mapped[float | None] = mapped_column(Double)
    # the estimator's version that computed the row (app.services.estimation.MODEL_VERSION;
    # migration 0015); NULL: not known (a row from before it, or stored without it)
    model_version: Mapped[str | None] = mapped_column(String(40))


class Recommendation(Base):
    """An issued next-day recommendation. Immutable: a changed input issues a new version."""

    __tablename__ = "recommendations"
    __table_args__ = (
        UniqueConstraint("subject_id", "date", "version"),
        CheckConstraint("version >= 1", name="version"),
        CheckConstraint(_one_of("status", RECOMMENDATION_STATUSES), name="status"),
        CheckConstraint(_one_of("controller", CONTROLLERS), name="controller"),
        CheckConstraint(_between("energy_intake_kcal", 0, 15000, False), name="intake"),
        CheckConstraint("activity_delta >= 0", name="activity_delta"),
        CheckConstraint("physical_activity_kcal >= 0", name="activity_kcal"),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    # no index of its own: the unique key leads with it (migration 0003)
    subject_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("subjects.id"))
    date: Mapped[date]
    version: Mapped[int] = mapped_column(Integer)
    energy_intake_kcal: Mapped[float] = mapped_column(Double)
    activity_delta: Mapped[float] = mapped_column(Double)
    physical_activity_kcal: Mapped[float] = mapped_column(Double)
    reference_kg: Mapped[float] = mapped_column(Double)
    output_kg: Mapped[float] = mapped_column(Double)
    controller: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(24))
    active_bounds: Mapped[list[str]] = mapped_column(JSON)
    residual_slope_kg_per_day: Mapped[float | None] = mapped_column(Double)
    inputs_fingerprint: Mapped[str] = mapped_column(String(64))
    inputs: Mapped[dict[str, Any]] = mapped_column(JSON)
    # its reasons, [{"code", "figures"}] (app/core/reasons.py); NULL on records issued before
    # they were stored (migration 0017)
    reasons: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON)
    model_version: Mapped[str] = mapped_column(String(40))
    issued_at: Mapped[datetime] = mapped_column(default=utcnow)


@event.listens_for(Recommendation, "before_update")
def _refuse_recommendation_update(*_: object) -> None:
    raise ValueError("issued recommendations are immutable; issue a new version instead")


class IdempotencyKey(Base):
    """A POST's Idempotency-Key with the response it produced, stored with the write itself."""

    __tablename__ = "idempotency_keys"
    __table_args__ = (
        UniqueConstraint("principal_id", "subject_id", "key", postgresql_nulls_not_distinct=True),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    principal_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("principals.id", ondelete="CASCADE"))
    subject_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("subjects.id"))
    key: Mapped[str] = mapped_column(String(255))
    request_hash: Mapped[str] = mapped_column(String(64))
    status_code: Mapped[int] = mapped_column(Integer)
    response_body: Mapped[Any] = mapped_column(JSON)
    # the headers a replay repeats (Location, ETag); NULL for keys stored before migration 0010
    response_headers: Mapped[dict[str, str] | None] = mapped_column(JSON)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class AuditEntry(Base):
    """Who wrote what and when. ``detail`` holds ids and dates only, never health values."""

    __tablename__ = "audit_log"

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    principal_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("principals.id", ondelete="SET NULL"), index=True
    )
    action: Mapped[str] = mapped_column(String(64))
    subject_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("subjects.id"), index=True)
    at: Mapped[datetime] = mapped_column(default=utcnow)
    detail: Mapped[dict[str, Any]] = mapped_column(JSON)


# what a delivery is (decision 0041): due to be sent (again), sent with a 2xx, or dead
# after its last try (an admin or the endpoint's owner may replay it)
DELIVERY_STATES = ("pending", "delivered", "dead")


class WebhookEndpoint(Base):
    """A URL that hears events: an admin's hears every subject's, a clinician's those of the
    subjects it owns. The signing secret is stored encrypted (app.services.webhooks)."""

    __tablename__ = "webhook_endpoints"

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    owner_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("principals.id", ondelete="CASCADE"), index=True
    )
    url: Mapped[str] = mapped_column(String(2000))
    # event type names (app.schemas.webhook.EVENT_TYPES); no CHECK, so a new type needs no
    # migration
    event_types: Mapped[list[str]] = mapped_column(JSON)
    secret_encrypted: Mapped[str] = mapped_column(String(400))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)


class WebhookDelivery(Base):
    """One event for one endpoint: the transactional outbox, written in the transaction of the
    event. ``event_id`` is the event's (the ``webhook-id``), the same for every endpoint and
    every try. A claim pushes ``next_attempt_at`` ahead by the lease and sets ``claim``: a
    replica that dies mid-send leaves the row due again once the lease is over."""

    __tablename__ = "webhook_deliveries"
    __table_args__ = (
        UniqueConstraint("endpoint_id", "event_id"),
        CheckConstraint(_one_of("state", DELIVERY_STATES), name="state"),
        CheckConstraint("attempts >= 0", name="attempts"),
        Index("ix_webhook_deliveries_state_next_attempt_at", "state", "next_attempt_at"),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    event_id: Mapped[str] = mapped_column(String(64))
    # no index of its own: the unique key leads with it
    endpoint_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("webhook_endpoints.id", ondelete="CASCADE")
    )
    subject_id: Mapped[uuid.UUID | None] = mapped_column(ForeignKey("subjects.id"), index=True)
    event_type: Mapped[str] = mapped_column(String(64))
    # the body as sent: {"type", "timestamp", "data"}
    payload: Mapped[dict[str, Any]] = mapped_column(JSON)
    state: Mapped[str] = mapped_column(String(16), default="pending")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    next_attempt_at: Mapped[datetime] = mapped_column(default=utcnow)
    claim: Mapped[uuid.UUID | None]
    last_status_code: Mapped[int | None] = mapped_column(Integer)
    last_error: Mapped[str | None] = mapped_column(String(300))
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    delivered_at: Mapped[datetime | None]


ALERT_STATES = ("open", "acknowledged", "resolved")
ALERT_RESOLUTIONS = ("cleared", "by_hand")


class Alert(Base):
    """One episode of an alert rule for a subject (app.core.alerts): raised once, open ->
    acknowledged -> resolved (automatically when the condition clears, or by hand).
    ``evidence`` holds the values and dates that raised it (health data, unlike the audit
    trail); the unique key keeps two writers from storing the same episode twice."""

    __tablename__ = "alerts"
    __table_args__ = (
        UniqueConstraint("subject_id", "rule", "started_on"),
        CheckConstraint(_one_of("rule", ALERT_RULES), name="rule"),
        CheckConstraint(_one_of("state", ALERT_STATES), name="state"),
        CheckConstraint(
            f"resolution IS NULL OR {_one_of('resolution', ALERT_RESOLUTIONS)}", name="resolution"
        ),
        CheckConstraint("last_seen_on >= started_on", name="dates"),
        CheckConstraint(
            "(state = 'resolved') = (resolved_at IS NOT NULL AND resolution IS NOT NULL)",
            name="resolved",
        ),
        Index("ix_alerts_state_raised_at", "state", "raised_at"),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    # no index of its own: the unique key leads with it
    subject_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("subjects.id"))
    rule: Mapped[str] = mapped_column(String(32))
    started_on: Mapped[date]
    # the latest day the condition was seen holding
    last_seen_on: Mapped[date]
    state: Mapped[str] = mapped_column(String(16), default="open")
    evidence: Mapped[dict[str, Any]] = mapped_column(JSON)
    raised_at: Mapped[datetime] = mapped_column(default=utcnow)
    acknowledged_at: Mapped[datetime | None]
    acknowledged_by: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("principals.id", ondelete="SET NULL")
    )
    resolved_at: Mapped[datetime | None]
    # None with resolution "cleared": the rules resolved it
    resolved_by: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("principals.id", ondelete="SET NULL")
    )
    resolution: Mapped[str | None] = mapped_column(String(16))
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)


class AlertRuleOverride(Base):
    """A subject's alert-rule settings laid over the deployment's defaults:
    ``{rule: {parameter: value, "enabled": bool}}`` (app.core.alerts.RuleSettings.overlaid)."""

    __tablename__ = "alert_rule_overrides"

    subject_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("subjects.id"), primary_key=True)
    rules: Mapped[dict[str, Any]] = mapped_column(JSON)
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    updated_by: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("principals.id", ondelete="SET NULL")
    )
