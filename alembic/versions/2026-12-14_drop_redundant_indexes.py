"""Drop the subject_id indexes that a unique key already leads with.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-14

``plans``, ``measurements`` and ``recommendations`` each have a unique key that starts with
``subject_id`` ((subject_id, version), (subject_id, date, method), (subject_id, date,
version)); that key serves every lookup by subject and the foreign key's checks, so the separate
``ix_<table>_subject_id`` index only cost a B-tree write per insert (one of four on every
issued recommendation).
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

TABLES = ("plans", "measurements", "recommendations")


def upgrade() -> None:
    for table in TABLES:
        op.drop_index(f"ix_{table}_subject_id", table_name=table)


def downgrade() -> None:
    for table in TABLES:
        op.create_index(f"ix_{table}_subject_id", table, ["subject_id"])
