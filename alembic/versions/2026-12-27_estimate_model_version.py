"""Estimates say which model version made them.

Revision ID: 0015
Revises: 0014
Create Date: 2026-12-27

Issue 30, item 3: ``estimates.model_version``, the estimator's version
(``app.services.estimation.MODEL_VERSION``) that computed the row, as recommendations carry
theirs. ``bodycomp reestimate`` replays a subject whose rows are not all of the current version
and stamps them, so a rerun after a kill skips the subjects already done. NULL on rows from
before it and on rows a write stored without stamping them: not known, replayed by the next
``bodycomp reestimate``.
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0015"
down_revision: str | None = "0014"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column("estimates", sa.Column("model_version", sa.String(40), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("estimates") as batch:
        batch.drop_column("model_version")
