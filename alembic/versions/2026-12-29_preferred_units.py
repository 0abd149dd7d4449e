"""A subject's preferred units.

Revision ID: 0019
Revises: 0017
Create Date: 2026-12-29

Issue 32, item 1: ``subjects.mass_unit`` (kg or lb) and ``subjects.energy_unit`` (kcal or kJ),
the units the subject's figures are shown in when a request names none; every figure stays
stored in kg and kcal. Existing subjects get kg and kcal. Batch mode for SQLite (the check
constraints).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0019"
down_revision: str | None = "0017"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("subjects") as batch:
        batch.add_column(sa.Column("mass_unit", sa.String(4), nullable=False, server_default="kg"))
        batch.add_column(
            sa.Column("energy_unit", sa.String(4), nullable=False, server_default="kcal")
        )
        batch.create_check_constraint("ck_subjects_mass_unit", "mass_unit IN ('kg', 'lb')")
        batch.create_check_constraint("ck_subjects_energy_unit", "energy_unit IN ('kcal', 'kJ')")


def downgrade() -> None:
    with op.batch_alter_table("subjects") as batch:
        batch.drop_constraint("ck_subjects_energy_unit", type_="check")
        batch.drop_constraint("ck_subjects_mass_unit", type_="check")
        batch.drop_column("energy_unit")
        batch.drop_column("mass_unit")
