"""Alembic from code: the config, ``upgrade head``, and the revisions a database is at."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, text

# The migration scripts: alembic/ at the top of a source checkout (also what an editable
# install runs), or the copy an installed wheel carries as app/migrations (pyproject.toml maps
# alembic/ there). The checkout's alembic.ini is for the alembic command; nothing here reads it.
_PACKAGED = Path(__file__).resolve().parents[1] / "migrations"
_CHECKOUT = Path(__file__).resolve().parents[2] / "alembic"
SCRIPT_LOCATION = _PACKAGED if (_PACKAGED / "env.py").is_file() else _CHECKOUT


def alembic_config(url: str | None = None) -> Config:
    """The project's Alembic config; ``url`` (if given) overrides the settings' URL."""
    config = Config()
    config.set_main_option("script_location", str(SCRIPT_LOCATION))
    config.set_main_option("path_separator", "os")
    config.attributes["configure_logger"] = False
    if url is not None:
        config.attributes["sqlalchemy.url"] = url
    return config


def upgrade_head(url: str | None = None) -> None:
    command.upgrade(alembic_config(url), "head")


def head_revisions() -> frozenset[str]:
    return frozenset(ScriptDirectory.from_config(alembic_config()).get_heads())


def current_revisions(connection: Connection) -> frozenset[str]:
    return frozenset(MigrationContext.configure(connection).get_current_heads())


_REWRITE_VERSION = text("UPDATE alembic_version SET version_num = version_num")


def rewrite_version(connection: Connection) -> None:
    """Rewrite the one row Alembic keeps, unchanged: a real write that changes nothing (for the
    readiness probe)."""
    connection.execute(_REWRITE_VERSION)
