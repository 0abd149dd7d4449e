"""Real servers as deployed (SQLite: one process; PostgreSQL: two processes on two ports), in
the suite at a small scale; ``scripts/concurrency`` and ``scripts/crash-test`` run the full sizes.

* 64 concurrent clients writing one subject's days field by field, then several subjects,
  then one DXA with one Idempotency-Key (issue 4, item 3);
* SIGKILL during a write storm, then the acknowledged-writes, partial-day, replay and
  integrity checks (item 6).
"""

from __future__ import annotations

import pytest

from tests.conftest import postgres_base_url
from tests.reliability import concurrency, crash

ENGINES = ["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)]


def _require(engine: str) -> None:
    if engine == "postgres":
        postgres_base_url()  # skips, or fails when BODYCOMP_REQUIRE_POSTGRES=1


@pytest.mark.slow
@pytest.mark.parametrize("engine", ENGINES)
def test_64_concurrent_clients_lose_nothing(engine: str) -> None:
    _require(engine)
    figures = concurrency.run_engine(engine, clients=64, days=40, subjects=6, subject_days=6)
    assert figures.ok, figures.report()
    assert figures.dxa_rows == 1
    assert figures.lost == 0
    assert figures.failures == []


@pytest.mark.slow
@pytest.mark.parametrize("engine", ENGINES)
def test_sigkill_mid_storm_loses_no_acknowledged_write(engine: str) -> None:
    _require(engine)
    figures = crash.run_engine(engine, clients=4, kills=1, min_gap_s=1.0, max_gap_s=1.5)
    assert figures.ok, figures.report()
    assert figures.checks[0].acked > 0
    assert sum(len(c.lost_acked) for c in figures.checks) == 0
