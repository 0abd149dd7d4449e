"""Alerts: one row per episode of an alert rule, and a subject's rule overrides.

Revision ID: 0022
Revises: 0021
Create Date: 2026-12-29

Issue 31, item 2 (decision on alerts). ``alerts`` holds one row per episode, unique by
(subject, rule, first day), so two writers (two replicas' sweeps, a sweep and a day write)
never store one episode twice; ``alert_rule_overrides`` a subject's settings laid over the
deployment's defaults. New tables only: nothing existing changes.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0022"
down_revision: str | None = "0021"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_RULES = (
    "rule IN ('no_weigh_in', 'no_intake_log', 'off_reference', 'saturated', 'safety_limit', "
    "'held_measurement', 'fluid_shift', 'wrong_person', 'low_adherence')"
)


def _principal_fk(table: str, column: str) -> sa.ForeignKeyConstraint:
    return sa.ForeignKeyConstraint(
        [column], ["principals.id"], name=f"fk_{table}_{column}_principals", ondelete="SET NULL"
    )


def upgrade() -> None:
    op.create_table(
        "alerts",
        sa.Column("id", sa.Uuid(), nullable=False),
        sa.Column("subject_id", sa.Uuid(), nullable=False),
        sa.Column("rule", sa.String(32), nullable=False),
        sa.Column("started_on", sa.Date(), nullable=False),
        sa.Column("last_seen_on", sa.Date(), nullable=False),
        sa.Column("state", sa.String(16), nullable=False),
        sa.Column("evidence", sa.JSON(), nullable=False),
        sa.Column("raised_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("acknowledged_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("acknowledged_by", sa.Uuid(), nullable=True),
        sa.Column("resolved_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("resolved_by", sa.Uuid(), nullable=True),
        sa.Column("resolution", sa.String(16), nullable=True),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(_RULES, name="ck_alerts_rule"),
        sa.CheckConstraint("state IN ('open', 'acknowledged', 'resolved')", name="ck_alerts_state"),
        sa.CheckConstraint(
            "resolution IS NULL OR resolution IN ('cleared', 'by_hand')",
            name="ck_alerts_resolution",
        ),
        sa.CheckConstraint("last_seen_on >= started_on", name="ck_alerts_dates"),
        sa.CheckConstraint(
            "(state = 'resolved') = (resolved_at IS NOT NULL AND resolution IS NOT NULL)",
            name="ck_alerts_resolved",
        ),
        sa.ForeignKeyConstraint(
            ["subject_id"], ["subjects.id"], name="fk_alerts_subject_id_subjects"
        ),
        _principal_fk("alerts", "acknowledged_by"),
        _principal_fk("alerts", "resolved_by"),
        sa.PrimaryKeyConstraint("id", name="pk_alerts"),
        sa.UniqueConstraint(
            "subject_id", "rule", "started_on", name="uq_alerts_subject_id_rule_started_on"
        ),
    )
    op.create_index("ix_alerts_state_raised_at", "alerts", ["state", "raised_at"])
    op.create_table(
        "alert_rule_overrides",
        sa.Column("subject_id", sa.Uuid(), nullable=False),
        sa.Column("rules", sa.JSON(), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_by", sa.Uuid(), nullable=True),
        sa.ForeignKeyConstraint(
            ["subject_id"], ["subjects.id"], name="fk_alert_rule_overrides_subject_id_subjects"
        ),
        _principal_fk("alert_rule_overrides", "updated_by"),
        sa.PrimaryKeyConstraint("subject_id", name="pk_alert_rule_overrides"),
    )


def downgrade() -> None:
    op.drop_table("alert_rule_overrides")
    op.drop_index("ix_alerts_state_raised_at", table_name="alerts")
    op.drop_table("alerts")
