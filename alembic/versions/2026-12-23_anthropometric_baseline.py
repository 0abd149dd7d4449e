"""Baseline from what a clinic knows, and the allocator's plan settings (decision 0022).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-23

subjects: whether the baseline fat and intake were estimated (existing subjects: measured) and
the physical-activity level the intake was estimated with. plans: the weights of the day-to-day
change of intake and activity in the allocation QP and the largest share of the loss that may
be lean mass (all nullable: None is the default, or no goal).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _between(column: str, low: float, high: float) -> str:
    return f"{column} IS NULL OR ({column} >= {low} AND {column} <= {high})"


def upgrade() -> None:
    with op.batch_alter_table("subjects") as batch:
        batch.add_column(
            sa.Column("fat_estimated", sa.Boolean(), nullable=False, server_default=sa.false())
        )
        batch.add_column(
            sa.Column("intake_estimated", sa.Boolean(), nullable=False, server_default=sa.false())
        )
        batch.add_column(sa.Column("baseline_physical_activity_level", sa.Double(), nullable=True))
        batch.create_check_constraint(
            "ck_subjects_baseline_pal", _between("baseline_physical_activity_level", 1.2, 2.5)
        )
    with op.batch_alter_table("plans") as batch:
        for name in ("ei_change_weight", "delta_change_weight", "max_lean_fraction_of_loss"):
            batch.add_column(sa.Column(name, sa.Double(), nullable=True))
        batch.create_check_constraint(
            "ck_plans_ei_change_weight", _between("ei_change_weight", 0, 1000)
        )
        batch.create_check_constraint(
            "ck_plans_delta_change_weight", _between("delta_change_weight", 0, 1e6)
        )
        batch.create_check_constraint(
            "ck_plans_max_lean_fraction_of_loss", _between("max_lean_fraction_of_loss", 0, 1)
        )


def downgrade() -> None:
    with op.batch_alter_table("plans") as batch:
        for name in ("max_lean_fraction_of_loss", "delta_change_weight", "ei_change_weight"):
            batch.drop_constraint(f"ck_plans_{name}", type_="check")
            batch.drop_column(name)
    with op.batch_alter_table("subjects") as batch:
        batch.drop_constraint("ck_subjects_baseline_pal", type_="check")
        batch.drop_column("baseline_physical_activity_level")
        batch.drop_column("intake_estimated")
        batch.drop_column("fat_estimated")
