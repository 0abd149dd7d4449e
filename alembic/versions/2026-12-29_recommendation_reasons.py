"""Recommendations store their reasons.

Revision ID: 0017
Revises: 0016
Create Date: 2026-12-29

Issue 32, item 3: ``recommendations.reasons``, the structured reasons of an issued record (a
JSON list of ``{"code", "figures"}``, app/core/reasons.py); its sentences are made from them
when read, never stored. NULL on records issued before: the API gives them no reasons and an
empty explanation (records are immutable, so nothing is filled in afterwards).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0017"
down_revision: str | None = "0016"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("recommendations", sa.Column("reasons", sa.JSON(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("recommendations") as batch:
        batch.drop_column("reasons")
