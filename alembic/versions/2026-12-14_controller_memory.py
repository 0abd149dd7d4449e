"""Estimates carry the plan controller's memory through their morning.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-14

``estimates.controller_memory`` is the running integral of the current plan's controller through
that morning (switching: the INC/PI integral; allocation: the summed output error; TDC: 0), so a
write advises from the last two mornings instead of re-reading the whole history. Existing rows
get NULL: the next write to such a subject replays it from the baseline and fills every row.
Batch mode so that SQLite (no ALTER COLUMN) takes it too.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("estimates") as batch:
        batch.add_column(sa.Column("controller_memory", sa.Double(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("estimates") as batch:
        batch.drop_column("controller_memory")
