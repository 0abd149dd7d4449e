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
    detailed = json.loads((out / "detailed.json").read_text())
    assert set(detailed) == {"paper", "hall"}
    assert detailed["hall"]["coverage_90"]["days_1_90"]["fat"]["pooled"] >= 0.0
    for name in ("fat-rms", "bias-error", "coverage", "tracking", "patient"):
        assert (out / f"{name}.png").stat().st_size > 1000


def test_out_of_sample_patients_live_both_arms_through_the_service() -> None:
    """The food record is the baseline intake the service stores; the DXA arm stores the
    baseline DXA, the anthropometric arm the service's own estimate from a birth date."""
    from app.core import anthropometry, outsample

    patient = outsample.draw(1, seed=11)[0]
    dxa = service_population.run_out_of_sample([patient], "dxa", 92)[0]
    anthro = service_population.run_out_of_sample([patient], "anthropometric", 92)[0]
    for r in (dxa, anthro):
        assert r.stored_baseline["energy_intake_kcal"] == patient.food_record
        assert r.stored_baseline["energy_intake_source"] in (None, "food_record")
        assert r.nan_count == 0
        assert r.estimate.shape == (93, 4)
    jackson = anthropometry.fat_mass(patient.sex, patient.age, patient.height_m, patient.weight)
    assert abs(anthro.stored_baseline["fat_mass_kg"] - jackson) < 0.2
    assert dxa.stored_baseline["fat_mass_kg"] == outsample.Person(patient).baseline_dxa()
    # the same person, the same noise: day 0's truth is one body
    np.testing.assert_allclose(dxa.truth[0], anthro.truth[0])


def test_validate_out_of_sample_reports_every_figure_per_arm(tmp_path: Path) -> None:
    out = tmp_path / "oos"
    args = ["validate", "--generator", "out-of-sample", "--population", "2", "--days", "95"]
    assert cli.main([*args, "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["generator"] == "out-of-sample"
    assert doc["figures"]["dxa_sd_kg"] == 0.6
    assert set(doc["arms"]) == {"dxa", "anthropometric"}
    for s in doc["arms"].values():
        assert s["patients"] == 2
        assert s["intake_bias"]["mean_abs_error_kcal"] >= 0.0
        assert s["intake_bias"]["coverage_90"] is not None
        for window in ("days_1_90", "days_91_180"):
            for c in ("fat", "lean", "ecf", "weight"):
                cov = s["coverage_90"][window][c]
                assert 0.0 <= cov["pooled"] <= 1.0
                assert 0 <= cov["patients_under_70"] <= 2
                assert cov["worst_patient"] <= cov["pooled"] + 1e-9
            for which in ("served", "filter", "plain"):
                rms = s["fat_rms_kg"][which][window]
                assert 0.0 < rms["pooled"] <= rms["worst_patient"] + 1e-9
            assert "observer" in s["fat_rms_kg"]
        assert (
            s["fat_rms_after_day_90_dxa_kg"] == s["fat_rms_kg"]["served"]["days_91_180"]["pooled"]
        )
        assert 0.0 < s["adherence"]["mean_true"] < 1.2
        assert 0.0 < s["adherence"]["mean_served"] < 1.5
        plan = s["weight_at_plan_date_minus_target_kg"]
        assert 0.0 <= plan["within_1_5_share"] <= 1.0
        assert abs(plan["worst_kg"]) >= plan["mean_abs"] - 1e-9
        assert 0 <= plan["feasible_within_1_5"] <= plan["feasible"] <= s["patients"]
        assert s["advice"]["days_out_of_bounds"] == 0
        assert s["advice"]["mean_daily_change_kcal"] >= 0.0
        assert s["nan_count"] == 0
        safe = s["safety"]
        assert safe["weeks"] == 2 * (95 // 7 - 1)
        assert safe["weeks_losing_over_1_2_percent"] <= safe["weeks_losing_over_1_percent"]
        assert safe["days_told_below_floor"] == 0
        assert safe["days_model_intake_below_floor"] == 0
    names = ("coverage", "coverage-per-patient", "fat-rms", "bias-error", "tracking", "patient")
    for name in names:
        assert (out / f"{name}.png").stat().st_size > 1000


def test_validate_weekly_check_ins_change_the_advice_once_a_week_at_most(tmp_path: Path) -> None:
    out = tmp_path / "weekly"
    args = ["validate", "--generator", "out-of-sample", "--population", "1", "--days", "91",
            "--cadence", "weekly", "--no-plots", "--out", str(out)]  # fmt: skip
    assert cli.main(args) == 0
    for s in json.loads((out / "metrics.json").read_text())["arms"].values():
        assert s["advice"]["weeks"] == 13
        assert s["advice"]["weeks_changing_more_than_once"] == 0
        assert s["safety"]["days_told_below_floor"] == 0


def test_a_patient_held_at_a_safety_limit_is_not_counted_feasible() -> None:
    from types import SimpleNamespace

    from app.services.population import _limited_share

    days = 56
    free = SimpleNamespace(status=["ok"] * days, active_bounds=[["delta_min"]] * days)
    assert _limited_share(free) == 0.0  # one input at its bound, the other free
    capped = SimpleNamespace(status=["ok"] * days,
                             active_bounds=[["max_weekly_loss"]] * 20 + [[]] * 36)  # fmt: skip
    assert _limited_share(capped) == 20 / 56
    stuck = SimpleNamespace(status=["saturated"] * 10 + ["ok"] * 60, active_bounds=[[]] * 70)
    assert _limited_share(stuck) == 0.0  # only the last 8 weeks count
