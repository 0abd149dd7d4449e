"""Initial schema: principals and tokens, subjects and plans, logs, measurements, derived data.

Revision ID: 0001
Revises:
Create Date: 2026-12-14

Reviewed by hand. Written with plain SQLAlchemy types (no imports from app/) so it keeps
working when the models move on. principals.subject_id and subjects.owner_id reference each
other: SQLite accepts a foreign key to a table created later, so there it is declared inline;
PostgreSQL gets it by ALTER TABLE once subjects exists (and loses it first on downgrade).
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0001"
down_revision: str | None = None
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

PRINCIPAL_SUBJECT_FK = "fk_principals_subject_id_subjects"


def _uuid_pk() -> sa.Column[object]:
    return sa.Column("id", sa.Uuid(), nullable=False)


def _timestamp(name: str, nullable: bool = False) -> sa.Column[object]:
    return sa.Column(name, sa.DateTime(timezone=True), nullable=nullable)


def _kg(name: str, nullable: bool = False) -> sa.Column[object]:
    return sa.Column(name, sa.Double(), nullable=nullable)


def _subject_fk(table: str) -> sa.ForeignKeyConstraint:
    return sa.ForeignKeyConstraint(
        ["subject_id"], ["subjects.id"], name=f"fk_{table}_subject_id_subjects"
    )


def _between(column: str, low: float, high: float, nullable: bool = True) -> str:
    rule = f"{column} >= {low} AND {column} <= {high}"
    return f"{column} IS NULL OR ({rule})" if nullable else rule


CONTROLLERS = "controller IN ('allocation_fl', 'allocation_smc', 'tdc', 'switching')"


def upgrade() -> None:
    on_sqlite = op.get_bind().dialect.name == "sqlite"
    inline_subject_fk = (
        [sa.ForeignKeyConstraint(["subject_id"], ["subjects.id"], name=PRINCIPAL_SUBJECT_FK)]
        if on_sqlite
        else []
    )
    op.create_table(
        "principals",
        _uuid_pk(),
        sa.Column("name", sa.String(200), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("owner_id", sa.Uuid(), nullable=True),
        sa.Column("subject_id", sa.Uuid(), nullable=True),
        _timestamp("created_at"),
        sa.CheckConstraint("role IN ('admin', 'clinician', 'device')", name="ck_principals_role"),
        sa.CheckConstraint(
            "(role = 'device' AND subject_id IS NOT NULL AND owner_id IS NOT NULL)"
            " OR (role <> 'device' AND subject_id IS NULL)",
            name="ck_principals_device_binding",
        ),
        sa.ForeignKeyConstraint(
            ["owner_id"], ["principals.id"], name="fk_principals_owner_id_principals"
        ),
        *inline_subject_fk,
        sa.PrimaryKeyConstraint("id", name="pk_principals"),
    )
    op.create_index("ix_principals_owner_id", "principals", ["owner_id"])
    op.create_index("ix_principals_subject_id", "principals", ["subject_id"])

    op.create_table(
        "api_tokens",
        _uuid_pk(),
        sa.Column("principal_id", sa.Uuid(), nullable=False),
        sa.Column("token_hash", sa.String(64), nullable=False),
        _timestamp("created_at"),
        _timestamp("expires_at", nullable=True),
        _timestamp("revoked_at", nullable=True),
        _timestamp("last_used_at", nullable=True),
        sa.ForeignKeyConstraint(
            ["principal_id"],
            ["principals.id"],
            name="fk_api_tokens_principal_id_principals",
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name="pk_api_tokens"),
        sa.UniqueConstraint("token_hash", name="uq_api_tokens_token_hash"),
    )
    op.create_index("ix_api_tokens_principal_id", "api_tokens", ["principal_id"])

    op.create_table(
        "subjects",
        _uuid_pk(),
        sa.Column("owner_id", sa.Uuid(), nullable=False),
        sa.Column("external_id", sa.String(100), nullable=True),
        sa.Column("sex", sa.String(8), nullable=False),
        sa.Column("birth_date", sa.Date(), nullable=True),
        sa.Column("height_cm", sa.Double(), nullable=True),
        sa.Column("baseline_date", sa.Date(), nullable=False),
        _kg("baseline_weight_kg"),
        _kg("baseline_fat_mass_kg"),
        _kg("baseline_lean_mass_kg"),
        _kg("baseline_ecf_kg"),
        sa.Column("lean_derived", sa.Boolean(), nullable=False),
        sa.Column("ecf_derived", sa.Boolean(), nullable=False),
        sa.Column("baseline_energy_intake_kcal", sa.Double(), nullable=False),
        sa.Column("baseline_activity_delta", sa.Double(), nullable=False),
        _timestamp("created_at"),
        _timestamp("updated_at"),
        _timestamp("deleted_at", nullable=True),
        sa.CheckConstraint("sex IN ('female', 'male')", name="ck_subjects_sex"),
        sa.CheckConstraint(_between("height_cm", 50, 272), name="ck_subjects_height_cm"),
        sa.CheckConstraint(
            _between("baseline_weight_kg", 20, 400, False), name="ck_subjects_baseline_weight"
        ),
        sa.CheckConstraint(
            "baseline_fat_mass_kg > 0 AND baseline_fat_mass_kg < baseline_weight_kg",
            name="ck_subjects_baseline_fat",
        ),
        sa.CheckConstraint("baseline_lean_mass_kg > 0", name="ck_subjects_baseline_lean"),
        sa.CheckConstraint("baseline_ecf_kg > 0", name="ck_subjects_baseline_ecf"),
        sa.CheckConstraint(
            "baseline_energy_intake_kcal > 0 AND baseline_energy_intake_kcal <= 15000",
            name="ck_subjects_baseline_intake",
        ),
        sa.CheckConstraint(
            _between("baseline_activity_delta", 0, 100, False), name="ck_subjects_baseline_delta"
        ),
        sa.ForeignKeyConstraint(
            ["owner_id"], ["principals.id"], name="fk_subjects_owner_id_principals"
        ),
        sa.PrimaryKeyConstraint("id", name="pk_subjects"),
    )
    op.create_index("ix_subjects_owner_id", "subjects", ["owner_id"])
    op.create_index(
        "uq_subjects_owner_id_external_id",
        "subjects",
        ["owner_id", "external_id"],
        unique=True,
        sqlite_where=sa.text("deleted_at IS NULL"),
        postgresql_where=sa.text("deleted_at IS NULL"),
    )
    if not on_sqlite:
        op.create_foreign_key(
            PRINCIPAL_SUBJECT_FK, "principals", "subjects", ["subject_id"], ["id"]
        )

    op.create_table(
        "plans",
        _uuid_pk(),
        sa.Column("subject_id", sa.Uuid(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("output", sa.String(16), nullable=False),
        sa.Column("controller", sa.String(16), nullable=False),
        _kg("target_kg"),
        sa.Column("target_date", sa.Date(), nullable=False),
        sa.Column("initial_slope_kg_per_day", sa.Double(), nullable=False),
        sa.Column("ei_min", sa.Double(), nullable=False),
        sa.Column("ei_max", sa.Double(), nullable=False),
        sa.Column("delta_min", sa.Double(), nullable=False),
        sa.Column("delta_max", sa.Double(), nullable=False),
        _timestamp("created_at"),
        sa.CheckConstraint("version >= 1", name="ck_plans_version"),
        sa.CheckConstraint("output IN ('body_mass', 'fat_mass')", name="ck_plans_output"),
        sa.CheckConstraint(CONTROLLERS, name="ck_plans_controller"),
        sa.CheckConstraint(_between("target_kg", 1, 400, False), name="ck_plans_target_kg"),
        sa.CheckConstraint(
            "ei_min >= 0 AND ei_min <= ei_max AND ei_max <= 15000", name="ck_plans_ei_bounds"
        ),
        sa.CheckConstraint(
            "delta_min >= 0 AND delta_min <= delta_max AND delta_max <= 100",
            name="ck_plans_delta_bounds",
        ),
        _subject_fk("plans"),
        sa.PrimaryKeyConstraint("id", name="pk_plans"),
        sa.UniqueConstraint("subject_id", "version", name="uq_plans_subject_id_version"),
    )
    op.create_index("ix_plans_subject_id", "plans", ["subject_id"])

    op.create_table(
        "day_logs",
        sa.Column("subject_id", sa.Uuid(), nullable=False),
        sa.Column("date", sa.Date(), nullable=False),
        _kg("weight_kg", nullable=True),
        sa.Column("energy_intake_kcal", sa.Double(), nullable=True),
        sa.Column("carbohydrate_g", sa.Double(), nullable=True),
        sa.Column("fat_g", sa.Double(), nullable=True),
        sa.Column("protein_g", sa.Double(), nullable=True),
        sa.Column("activity_delta", sa.Double(), nullable=True),
        sa.Column("physical_activity_kcal", sa.Double(), nullable=True),
        sa.Column("note", sa.String(500), nullable=True),
        _timestamp("updated_at"),
        sa.CheckConstraint(_between("weight_kg", 20, 400), name="ck_day_logs_weight"),
        sa.CheckConstraint(_between("energy_intake_kcal", 0, 15000), name="ck_day_logs_intake"),
        sa.CheckConstraint(_between("carbohydrate_g", 0, 4000), name="ck_day_logs_carbohydrate"),
        sa.CheckConstraint(_between("fat_g", 0, 2000), name="ck_day_logs_fat"),
        sa.CheckConstraint(_between("protein_g", 0, 4000), name="ck_day_logs_protein"),
        sa.CheckConstraint(_between("activity_delta", 0, 100), name="ck_day_logs_activity_delta"),
        sa.CheckConstraint(
            _between("physical_activity_kcal", 0, 20000), name="ck_day_logs_activity_kcal"
        ),
        sa.CheckConstraint(
            "activity_delta IS NULL OR physical_activity_kcal IS NULL",
            name="ck_day_logs_one_activity",
        ),
        _subject_fk("day_logs"),
        sa.PrimaryKeyConstraint("subject_id", "date", name="pk_day_logs"),
    )

    op.create_table(
        "measurements",
        _uuid_pk(),
        sa.Column("subject_id", sa.Uuid(), nullable=False),
        sa.Column("date", sa.Date(), nullable=False),
        sa.Column("method", sa.String(16), nullable=False),
        _kg("fat_mass_kg"),
        _kg("lean_mass_kg", nullable=True),
        _timestamp("created_at"),
        sa.CheckConstraint("method = 'dxa'", name="ck_measurements_method"),
        sa.CheckConstraint(
            "fat_mass_kg > 0 AND fat_mass_kg < 400", name="ck_measurements_fat_mass"
        ),
        sa.CheckConstraint(
            "lean_mass_kg IS NULL OR (lean_mass_kg > 0 AND lean_mass_kg < 400)",
            name="ck_measurements_lean_mass",
        ),
        _subject_fk("measurements"),
        sa.PrimaryKeyConstraint("id", name="pk_measurements"),
        sa.UniqueConstraint(
            "subject_id", "date", "method", name="uq_measurements_subject_id_date_method"
        ),
    )
    op.create_index("ix_measurements_subject_id", "measurements", ["subject_id"])

    op.create_table(
        "estimates",
        sa.Column("subject_id", sa.Uuid(), nullable=False),
        sa.Column("date", sa.Date(), nullable=False),
        _kg("fat_mass_kg"),
        _kg("lean_mass_kg"),
        _kg("ecf_kg"),
        _kg("weight_kg"),
        _kg("measured_weight_kg", nullable=True),
        sa.Column("days_since_dxa", sa.Integer(), nullable=True),
        sa.Column("inputs_assumed", sa.Boolean(), nullable=False),
        sa.Column("q", sa.Double(), nullable=False),
        _kg("weight_residual_kg", nullable=True),
        sa.CheckConstraint("q >= 0 AND q <= 1", name="ck_estimates_q"),
        sa.CheckConstraint(
            "days_since_dxa IS NULL OR days_since_dxa >= 0", name="ck_estimates_days_since_dxa"
        ),
        _subject_fk("estimates"),
        sa.PrimaryKeyConstraint("subject_id", "date", name="pk_estimates"),
    )

    op.create_table(
        "recommendations",
        _uuid_pk(),
        sa.Column("subject_id", sa.Uuid(), nullable=False),
        sa.Column("date", sa.Date(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("energy_intake_kcal", sa.Double(), nullable=False),
        sa.Column("activity_delta", sa.Double(), nullable=False),
        sa.Column("physical_activity_kcal", sa.Double(), nullable=False),
        _kg("reference_kg"),
        _kg("output_kg"),
        sa.Column("controller", sa.String(16), nullable=False),
        sa.Column("status", sa.String(24), nullable=False),
        sa.Column("active_bounds", sa.JSON(), nullable=False),
        sa.Column("residual_slope_kg_per_day", sa.Double(), nullable=True),
        sa.Column("inputs_fingerprint", sa.String(64), nullable=False),
        sa.Column("inputs", sa.JSON(), nullable=False),
        sa.Column("model_version", sa.String(40), nullable=False),
        _timestamp("issued_at"),
        sa.CheckConstraint("version >= 1", name="ck_recommendations_version"),
        sa.CheckConstraint(
            "status IN ('ok', 'saturated', 'insufficient_data')", name="ck_recommendations_status"
        ),
        sa.CheckConstraint(CONTROLLERS, name="ck_recommendations_controller"),
        sa.CheckConstraint(
            _between("energy_intake_kcal", 0, 15000, False), name="ck_recommendations_intake"
        ),
        sa.CheckConstraint("activity_delta >= 0", name="ck_recommendations_activity_delta"),
        sa.CheckConstraint("physical_activity_kcal >= 0", name="ck_recommendations_activity_kcal"),
        _subject_fk("recommendations"),
        sa.PrimaryKeyConstraint("id", name="pk_recommendations"),
        sa.UniqueConstraint(
            "subject_id", "date", "version", name="uq_recommendations_subject_id_date_version"
        ),
    )
    op.create_index("ix_recommendations_subject_id", "recommendations", ["subject_id"])

    op.create_table(
        "idempotency_keys",
        _uuid_pk(),
        sa.Column("principal_id", sa.Uuid(), nullable=False),
        sa.Column("subject_id", sa.Uuid(), nullable=True),
        sa.Column("key", sa.String(255), nullable=False),
        sa.Column("request_hash", sa.String(64), nullable=False),
        sa.Column("status_code", sa.Integer(), nullable=False),
        sa.Column("response_body", sa.JSON(), nullable=False),
        _timestamp("created_at"),
        sa.ForeignKeyConstraint(
            ["principal_id"],
            ["principals.id"],
            name="fk_idempotency_keys_principal_id_principals",
            ondelete="CASCADE",
        ),
        _subject_fk("idempotency_keys"),
        sa.PrimaryKeyConstraint("id", name="pk_idempotency_keys"),
        # One key per caller and subject; NULL subjects (subject-less POSTs) must not repeat.
        sa.UniqueConstraint(
            "principal_id",
            "subject_id",
            "key",
            name="uq_idempotency_keys_principal_id_subject_id_key",
            postgresql_nulls_not_distinct=True,
        ),
    )

    op.create_table(
        "audit_log",
        _uuid_pk(),
        sa.Column("principal_id", sa.Uuid(), nullable=True),
        sa.Column("action", sa.String(64), nullable=False),
        sa.Column("subject_id", sa.Uuid(), nullable=True),
        _timestamp("at"),
        sa.Column("detail", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(
            ["principal_id"],
            ["principals.id"],
            name="fk_audit_log_principal_id_principals",
            ondelete="SET NULL",
        ),
        _subject_fk("audit_log"),
        sa.PrimaryKeyConstraint("id", name="pk_audit_log"),
    )
    op.create_index("ix_audit_log_principal_id", "audit_log", ["principal_id"])
    op.create_index("ix_audit_log_subject_id", "audit_log", ["subject_id"])


def downgrade() -> None:
    on_sqlite = op.get_bind().dialect.name == "sqlite"
    for table in (
        "audit_log",
        "idempotency_keys",
        "recommendations",
        "estimates",
        "measurements",
        "day_logs",
        "plans",
    ):
        op.drop_table(table)
    if not on_sqlite:
        op.drop_constraint(PRINCIPAL_SUBJECT_FK, "principals", type_="foreignkey")
    op.drop_table("subjects")
    op.drop_table("api_tokens")
    op.drop_table("principals")
