"""Closed-loop scenarios on short horizons (the 20-seed acceptance runs are bench/paper.py)."""

from dataclasses import replace

import numpy as np
import pytest

from app.core.scenarios import SCENARIOS, configure, run_seeds, summarise
from app.core.simulation import metrics, run


def test_every_named_scenario_runs_and_fills_the_metrics_contract() -> None:
    for name in SCENARIOS:
        cfg = replace(configure(name, horizon_days=60), duration_days=80)
        doc = summarise(name, cfg, run_seeds(cfg, [0, 1]))
        assert doc["seeds"] == [0, 1]
        per_seed = doc["per_seed"]
        assert isinstance(per_seed, list)
        assert set(per_seed[0]) >= {
            "seed",
            "tracking",
            "observer",
            "delta",
            "energy_intake_kcal",
            "saturated_days",
        }
        agg = doc["aggregate"]
        assert isinstance(agg, dict)
        assert set(agg["tracking"]) == {"rms_kg", "max_abs_kg", "final_kg"}
        assert set(agg["tracking"]["rms_kg"]) == {"mean", "max"}


def test_seeded_runs_are_reproducible_and_seeds_differ() -> None:
    cfg = configure("tdc-body-mass", horizon_days=100)
    a = run(cfg, np.random.default_rng(3))
    b = run(cfg, np.random.default_rng(3))
    c = run(cfg, np.random.default_rng(4))
    assert np.array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


def test_tdc_tracks_without_disturbance() -> None:
    cfg = configure("tdc-body-mass", horizon_days=365, disturbance=False)
    m = metrics(run(cfg, None))
    assert m["tracking"]["rms_kg"] < 0.05  # type: ignore[index]


def test_bounded_tdc_reports_saturation_at_an_unreachable_horizon() -> None:
    cfg = configure("tdc-body-mass", horizon_days=180, delta_min=0.0, delta_max=20.0)
    r = run(cfg, np.random.default_rng(0))
    assert r.delta.max() <= 20.0
    assert r.delta.min() >= 0.0
    assert metrics(r)["saturated_days"] > 30  # type: ignore[operator]
    assert metrics(r)["tracking"]["rms_kg"] > 0.5  # type: ignore[index]


def test_allocation_keeps_intake_in_its_bounds_and_agrees_with_the_closed_form() -> None:
    cfg = replace(configure("allocation-smc", horizon_days=365), duration_days=120)
    r = run(cfg, np.random.default_rng(0))
    days = np.arange(len(r.energy_intake))
    ei_min = 3500.0 - 500.0 * (1.0 - np.exp(-days / 5.0))
    assert np.all(r.energy_intake <= 3500.0 + 1e-6)
    assert np.all(r.energy_intake >= ei_min - 1e-6)
    assert np.nanmax(r.qp_error[:, 0]) < 0.05
    assert np.nanmax(r.qp_error[:, 1]) < 5e-4
    assert metrics(r)["saturated_days"] == 0


def test_soft_fallback_reports_saturated_days_with_tight_activity_bounds() -> None:
    cfg = replace(configure("allocation-fl", horizon_days=365, delta_max=5.0), duration_days=200)
    r = run(cfg, np.random.default_rng(0))
    assert r.delta.max() <= 5.0 + 1e-9
    assert metrics(r)["saturated_days"] > 0  # type: ignore[operator]


def test_unknown_scenario_is_a_key_error() -> None:
    with pytest.raises(KeyError):
        configure("no-such-scenario")


def test_the_intake_disturbance_reaches_the_fluid_compartment() -> None:
    # TDC commands the habitual intake every day; the subject eats up to 2% more. With the
    # carbohydrate ratio of what was eaten (ci > 1 on most days) ECF rises above its baseline
    # value by about zeta_ci / zeta_Na * 1% = 0.013 kg on average; driven by the commanded
    # intake (ci = 1) it would stay at exactly 25 kg.
    cfg = replace(configure("tdc-body-mass", horizon_days=100), duration_days=60)
    ecf = run(cfg, np.random.default_rng(0)).x[:, 2]
    assert ecf[0] == 25.0
    assert ecf[10:].min() > 25.0
    assert 0.005 < float(np.mean(ecf[10:] - 25.0)) < 0.03
