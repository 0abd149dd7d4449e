"""Drop the subject's revision counter: nothing reads it since one write path (decision 0018).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-16

A write takes the subject's lock inside its one write transaction, so no write needs to check
that the subject is unchanged since an earlier read; bumping the counter cost every write an
UPDATE of the subject's row.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("subjects") as batch:
        batch.drop_column("revision")


def downgrade() -> None:
    with op.batch_alter_table("subjects") as batch:
        batch.add_column(sa.Column("revision", sa.Integer(), nullable=False, server_default="0"))
