"""A plan version may start on a stated day; a recommendation may be stale.

Revision ID: 0015
Revises: 0014
Create Date: 2026-12-27

Issue 27, item 1 (decision 0033): ``plans.starts_on`` is the morning a version's reference
starts (None: a version made before it, which starts on the baseline day for version 1 and on
its creation day after); a plan re-planned after a gap starts on the first day back. A
recommendation for a day more than the gap limit after the latest log is ``stale``. Batch mode
for SQLite (the check constraint).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0015"
down_revision: str | None = "0014"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_OLD = "status IN ('ok', 'saturated', 'insufficient_data')"
_NEW = "status IN ('ok', 'saturated', 'insufficient_data', 'stale')"


def upgrade() -> None:
    with op.batch_alter_table("plans") as batch:
        batch.add_column(sa.Column("starts_on", sa.Date(), nullable=True))
    with op.batch_alter_table("recommendations") as batch:
        batch.drop_constraint("ck_recommendations_status", type_="check")
        batch.create_check_constraint("ck_recommendations_status", _NEW)


def downgrade() -> None:
    with op.batch_alter_table("recommendations") as batch:
        batch.drop_constraint("ck_recommendations_status", type_="check")
        batch.create_check_constraint("ck_recommendations_status", _OLD)
    with op.batch_alter_table("plans") as batch:
        batch.drop_column("starts_on")
