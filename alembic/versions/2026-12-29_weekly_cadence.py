"""A plan's cadence: daily or weekly advice.

Revision ID: 0020
Revises: 0019
Create Date: 2026-12-29

Issue 32, item 2 (decision 0038): ``plans.cadence`` (``daily``, the default every existing plan
keeps, or ``weekly``) and ``plans.maintenance_band_kg`` (weekly: the band around a flat
reference inside which the week's targets stand; NULL: the default). Batch mode for SQLite
(the check constraints).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0020"
down_revision: str | None = "0019"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("plans") as batch:
        batch.add_column(sa.Column("cadence", sa.String(8), nullable=False, server_default="daily"))
        batch.add_column(sa.Column("maintenance_band_kg", sa.Double(), nullable=True))
        batch.create_check_constraint("ck_plans_cadence", "cadence IN ('daily', 'weekly')")
        batch.create_check_constraint(
            "ck_plans_maintenance_band_kg",
            "maintenance_band_kg IS NULL"
            " OR (maintenance_band_kg > 0 AND maintenance_band_kg <= 10)",
        )


def downgrade() -> None:
    with op.batch_alter_table("plans") as batch:
        batch.drop_constraint("ck_plans_maintenance_band_kg", type_="check")
        batch.drop_constraint("ck_plans_cadence", type_="check")
        batch.drop_column("maintenance_band_kg")
        batch.drop_column("cadence")
