"""The PostgreSQL rule of the suite: skipped without a URL, failed (not skipped) when
BODYCOMP_REQUIRE_POSTGRES=1 and the server cannot be reached."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TARGET = "tests/db/test_migrations.py::test_upgrade_head_from_empty_creates_every_table[postgres]"
UNREACHABLE = "postgresql+psycopg://postgres@127.0.0.1:1/none"


def _run(env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("BODYCOMP_")}
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", TARGET],
        cwd=ROOT, env={**clean, **env}, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip


@pytest.mark.slow
def test_unreachable_postgres_fails_when_required() -> None:
    result = _run({"BODYCOMP_TEST_POSTGRES_URL": UNREACHABLE, "BODYCOMP_REQUIRE_POSTGRES": "1"})
    assert result.returncode != 0, result.stdout
    assert "unreachable" in result.stdout
    assert "1 failed" in result.stdout or "1 error" in result.stdout


@pytest.mark.slow
def test_missing_postgres_url_fails_when_required() -> None:
    result = _run({"BODYCOMP_REQUIRE_POSTGRES": "1"})
    assert result.returncode != 0, result.stdout


@pytest.mark.slow
def test_unreachable_postgres_is_skipped_when_not_required() -> None:
    result = _run({"BODYCOMP_TEST_POSTGRES_URL": UNREACHABLE})
    assert result.returncode == 0, result.stdout
    assert "1 skipped" in result.stdout
