"""What the package needs and carries: bounded runtime dependencies, pinned in the locks
(decision 0017)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def _pyproject() -> dict[str, Any]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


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
