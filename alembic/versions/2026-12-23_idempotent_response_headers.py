"""Store the headers of an idempotent response, so a replay repeats them (decision 0020).

Revision ID: 0010
Revises: 0007
Create Date: 2026-12-23

A replayed 201 lacked the first answer's ``Location`` and ``ETag``. Keys stored before this
revision keep NULL and replay without them.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0010"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("idempotency_keys") as batch:
        batch.add_column(sa.Column("response_headers", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("idempotency_keys") as batch:
        batch.drop_column("response_headers")
