"""A revision counter on each subject, bumped by every write that takes the subject's lock.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-14

A day write on SQLite computes its re-estimate and recommendation before it takes the
database's write slot and, holding it, stores them only if the subject's revision is still the
one it read (decision 0013).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("subjects") as batch:
        batch.add_column(sa.Column("revision", sa.Integer(), nullable=False, server_default="0"))


def downgrade() -> None:
    with op.batch_alter_table("subjects") as batch:
        batch.drop_column("revision")
