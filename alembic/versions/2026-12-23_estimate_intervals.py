"""Estimates carry 90% intervals, the intake bias, adherence and the filter's state.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-23

Decision 0023: an intake-bias filter runs beside the observer. Each estimate row gets the 90%
interval of fat, lean, ECF and body mass, the estimated intake bias with its interval, the
adherence figure (logged share of the implied intake over 14 days) and the filter's state on
that morning (JSON), from which a replay resumes. Existing rows get NULL: the next write to
such a subject replays it from the baseline and fills every row. Batch mode for SQLite.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_DOUBLES = (
    "fat_mass_low_kg",
    "fat_mass_high_kg",
    "lean_mass_low_kg",
    "lean_mass_high_kg",
    "ecf_low_kg",
    "ecf_high_kg",
    "weight_low_kg",
    "weight_high_kg",
    "intake_bias_kcal",
    "intake_bias_low_kcal",
    "intake_bias_high_kcal",
    "adherence",
)


def upgrade() -> None:
    with op.batch_alter_table("estimates") as batch:
        for name in _DOUBLES:
            batch.add_column(sa.Column(name, sa.Double(), nullable=True))
        batch.add_column(sa.Column("filter_state", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("estimates") as batch:
        batch.drop_column("filter_state")
        for name in reversed(_DOUBLES):
            batch.drop_column(name)
