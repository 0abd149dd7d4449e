"""A recommendation may be stale.

Revision ID: 0016
Revises: 0015
Create Date: 2026-12-27

Issue 27, item 1 (decision 0033): a recommendation for a day more than the gap limit after the
latest log is ``stale``. Batch mode for SQLite (the check constraint).
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0016"
down_revision: str | None = "0015"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_OLD = "status IN ('ok', 'saturated', 'insufficient_data')"
_NEW = "status IN ('ok', 'saturated', 'insufficient_data', 'stale')"


def upgrade() -> None:
    with op.batch_alter_table("recommendations") as batch:
        batch.drop_constraint("ck_recommendations_status", type_="check")
        batch.create_check_constraint("ck_recommendations_status", _NEW)


def downgrade() -> None:
    with op.batch_alter_table("recommendations") as batch:
        batch.drop_constraint("ck_recommendations_status", type_="check")
        batch.create_check_constraint("ck_recommendations_status", _OLD)
