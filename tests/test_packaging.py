"""The wheel is the whole service: installed with the runtime lock alone into a fresh venv, its
``bodycomp migrate`` builds the schema from the migrations it carries (decision 0017)."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import venv
import zipfile
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import create_engine, inspect

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict[str, Any]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_package_of_app_is_listed_for_the_wheel() -> None:
    setuptools = _pyproject()["tool"]["setuptools"]
    listed = set(setuptools["packages"])
    on_disk = {
        ".".join(init.parent.relative_to(ROOT).parts)
        for init in (ROOT / "app").rglob("__init__.py")
    }
    assert on_disk <= listed, f"add to [tool.setuptools] packages: {sorted(on_disk - listed)}"
    assert setuptools["package-dir"] == {"app.migrations": "alembic"}
    assert listed - on_disk == {"app.migrations", "app.migrations.versions"}


def test_runtime_dependencies_have_a_ceiling_and_no_solver_bundle() -> None:
    dependencies = _pyproject()["project"]["dependencies"]
    assert all("<" in d for d in dependencies), [d for d in dependencies if "<" not in d]
    names = {d.split(">")[0].split("[")[0] for d in dependencies}
    assert {"cvxpy-base", "clarabel"} <= names
    assert "cvxpy" not in names


def test_the_runtime_lock_is_pinned_and_within_the_dev_lock() -> None:
    def pins(name: str) -> dict[str, str]:
        lines = (ROOT / name).read_text().splitlines()
        pinned = [line.split(" ")[0] for line in lines if not line.startswith(("#", " "))]
        return dict(p.split("==", 1) for p in pinned if p)

    runtime, dev = pins("requirements.lock"), pins("requirements-dev.lock")
    assert {"cvxpy-base", "clarabel"} <= set(runtime)
    assert not {"cvxpy", "scs", "osqp", "highspy", "pytest", "matplotlib"} & set(runtime)
    assert {name: dev.get(name) for name in runtime} == runtime


@pytest.mark.slow
def test_the_wheel_installed_with_the_runtime_lock_migrates(tmp_path: Path) -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", str(ROOT), "-w",
         str(tmp_path / "dist")],
        check=True, capture_output=True, cwd=tmp_path,
    )  # fmt: skip
    (wheel,) = (tmp_path / "dist").glob("bodycomp-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"app/migrations/env.py", "app/migrations/script.py.mako"} <= names
    migrations = {p.name for p in (ROOT / "alembic" / "versions").glob("*.py")}
    assert migrations <= {Path(n).name for n in names if n.startswith("app/migrations/versions/")}
    dashboard = {
        p.relative_to(ROOT).as_posix() for p in (ROOT / "app/dashboard").rglob("*") if p.is_file()
    }
    assert dashboard <= names, sorted(dashboard - names)

    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    bin_dir = env_dir / "bin"
    pip = [str(bin_dir / "python"), "-m", "pip", "install", "--quiet"]
    subprocess.run([*pip, "-r", str(ROOT / "requirements.lock")], check=True, capture_output=True)
    subprocess.run([*pip, "--no-deps", str(wheel)], check=True, capture_output=True)

    database = tmp_path / "packaged.db"
    env = {k: v for k, v in os.environ.items() if not k.startswith(("APP_", "DATABASE_URL"))}
    env["DATABASE_URL"] = f"sqlite:///{database}"

    def run(*argv: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(bin_dir / argv[0]), *argv[1:]],
            capture_output=True, text=True, cwd=tmp_path, env=env, check=False,
        )  # fmt: skip

    version = run("bodycomp", "--version")
    assert version.stdout.strip() == f"bodycomp {_pyproject()['project']['version']}"
    where = run("python", "-c", "from app.db import migrations; print(migrations.SCRIPT_LOCATION)")
    assert Path(where.stdout.strip()).is_relative_to(env_dir), where
    migrated = run("bodycomp", "migrate")
    assert migrated.returncode == 0, migrated.stderr
    engine = create_engine(f"sqlite:///{database}")
    try:
        tables = set(inspect(engine).get_table_names())
    finally:
        engine.dispose()
    assert {"subjects", "day_logs", "estimates", "alembic_version"} <= tables, tables
