"""The population command lives patients through the service's use cases and reports the
acceptance figures."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from app import cli
from app.core import population
from app.services import population as service_population


def test_two_patients_through_the_service_give_sane_figures() -> None:
    patients = population.draw(2, seed=5)
    seen: list[tuple[int, int]] = []
    runs = service_population.run(patients, "paper", 100, lambda i, n: seen.append((i, n)))
    assert seen == [(1, 2), (2, 2)]
    s = service_population.summary(runs)
    assert s["nan_count"] == 0
    assert s["advice"]["days_out_of_bounds"] == 0
    assert s["fat_rms_days_91_180_kg"]["service"] < 1.5
    assert 0.5 < s["coverage_90_after_first_dxa"]["pooled"] <= 1.0
    for r in runs:
        assert r.estimate.shape == (101, 4)
        assert (r.low <= r.estimate + 1e-9).all()
        assert (r.estimate <= r.high + 1e-9).all()
        # the under-report is found: the bias on day 100 is within 250 kcal/day of the truth
        assert abs(r.bias[100] - r.true_bias[100]) < 250.0
        assert np.isfinite(r.plain_fat).all()


def test_validate_writes_metrics_and_figures(tmp_path: Path) -> None:
    out = tmp_path / "pop"
    args = ["validate", "--population", "1", "--days", "91", "--plant", "both"]
    assert cli.main([*args, "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc) == {"paper", "hall"}
    assert doc["hall"]["patients"] == 1
    for name in ("fat-rms", "bias-error", "coverage", "tracking", "patient"):
        assert (out / f"{name}.png").stat().st_size > 1000
