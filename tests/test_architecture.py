"""The numerical core stays pure: importing it loads no web, database or settings code."""

from tests.support import modules_loaded_by


def test_core_imports_no_web_database_or_settings() -> None:
    watched = (
        "fastapi",
        "sqlalchemy",
        "pydantic",
        "starlette",
        "app.settings",
        "app.db",
        "app.api",
        "app.services",
        "matplotlib",
    )
    loaded = modules_loaded_by("app.core", watched)
    assert loaded == [], f"app.core pulled in: {loaded}"
