"""Hall's model as the simulated person of the paper's closed-loop scenarios."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from app.core import hall
from app.core.hall_plant import HallPlant, HallSubject
from app.core.scenarios import configure
from app.core.simulation import run

X0 = (30.0, 45.0, 25.0)


def test_scenario_person_matches_the_baseline_and_is_in_balance() -> None:
    plant = HallPlant.for_scenario(HallSubject(), X0, 3500.0)
    x = plant.initial
    assert sum(plant.compartments(x)) == pytest.approx(100.0, abs=1e-12)
    assert plant.compartments(x)[0] == 30.0
    for _ in range(200):
        x = plant.step_day(x, 3500.0, 0.0)
    assert_allclose(x, plant.initial, atol=1e-9)


def test_compartments_carry_glycogen_and_its_water_in_lean() -> None:
    plant = HallPlant.for_scenario(HallSubject(), X0, 3500.0)
    x = plant.initial
    for _ in range(30):
        x = plant.step_day(x, 3000.0, 5.0)
    F, L, ECF = plant.compartments(x)
    bw = hall.weight(x, plant.model.params)
    assert bw == pytest.approx(F + L + ECF, abs=1e-12)
    assert L - x[hall.HallState.L] == pytest.approx(3.7 * x[hall.HallState.G])


def test_paper_delta_above_its_baseline_is_the_hall_input() -> None:
    base = HallPlant.for_scenario(HallSubject(), X0, 3500.0, delta_bar=2.0)
    x = base.step_day(base.initial, 3500.0, 2.0)
    assert_allclose(x, base.initial, atol=1e-12)  # delta_bar itself is the balance


def test_hall_plant_run_is_the_hall_person_under_the_commands() -> None:
    cfg = replace(configure("allocation-fl", horizon_days=60, disturbance=False), plant="hall")
    res = run(cfg, None)
    plant = HallPlant.for_scenario(cfg.hall_subject, cfg.x0, cfg.ei_bar)
    x = plant.initial
    weights = [hall.weight(x, plant.model.params)]
    for k in range(len(res.reference) - 1):
        x = plant.step_day(x, float(res.energy_intake[k]), float(res.delta[k]))
        weights.append(hall.weight(x, plant.model.params))
    assert_allclose(res.x.sum(axis=1), weights, rtol=0, atol=1e-9)
    paper = run(replace(cfg, plant="paper"), None)
    assert np.max(np.abs(paper.x.sum(axis=1) - res.x.sum(axis=1))) > 1e-3


def test_forecast_follows_the_schedule_in_paper_compartments() -> None:
    from app.core.hall_plant import forecast
    from app.core.model import ScheduleEntry

    plant = HallPlant.for_subject(HallSubject("female", 55.0, 1.62), 85.0, 35.0, 2400.0)
    flat = forecast(plant, 30, [])
    assert_allclose(flat.weight, 85.0, atol=1e-9)
    cut = forecast(plant, 30, [ScheduleEntry(10, 1900.0, 0.0)])
    assert_allclose(cut.weight[:11], 85.0, atol=1e-9)  # the cut starts on day 10
    x = plant.initial
    for k in range(30):
        x = plant.step_day(x, 2400.0 if k < 10 else 1900.0, 0.0)
    assert_allclose((cut.F[-1], cut.L[-1], cut.ECF[-1]), plant.compartments(x), atol=1e-12)


def test_hall_state_of_the_compartments_keeps_them_and_starts_at_baseline_glycogen() -> None:
    plant = HallPlant.for_subject(HallSubject("female", 55.0, 1.62), 85.0, 35.0, 2400.0)
    assert_allclose(plant.state_of(plant.compartments(plant.initial)), plant.initial, atol=1e-12)
    x = (28.0, 41.0, 24.0)  # an estimate off the baseline
    s = plant.state_of(x)
    assert s[hall.HallState.G] == plant.model.baseline.G
    assert s[hall.HallState.AT] == 0.0
    assert s[hall.HallState.L] == pytest.approx(41.0 - 3.7 * plant.model.baseline.G, abs=1e-12)
    assert_allclose(plant.compartments(s), x, atol=1e-12)
    with pytest.raises(ValueError, match="lean mass"):
        plant.state_of((28.0, 1.0, 24.0))


def test_forecast_starts_from_a_given_state() -> None:
    from app.core.hall_plant import forecast
    from app.core.model import ScheduleEntry

    plant = HallPlant.for_scenario(HallSubject(), X0, 3500.0)
    start = plant.state_of((28.0, 44.0, 24.8))
    run_ = forecast(plant, 20, [ScheduleEntry(0, 3000.0, 2.0)], x0=start)
    assert_allclose((run_.F[0], run_.L[0], run_.ECF[0]), (28.0, 44.0, 24.8), atol=1e-12)
    x = start
    for _ in range(20):
        x = plant.step_day(x, 3000.0, 2.0)
    assert_allclose((run_.F[-1], run_.L[-1], run_.ECF[-1]), plant.compartments(x), atol=1e-12)
    from_baseline = forecast(plant, 20, [ScheduleEntry(0, 3000.0, 2.0)])
    assert abs(from_baseline.weight[-1] - run_.weight[-1]) > 1.0


def test_plan_projection_steps_the_hall_person_and_keeps_its_state() -> None:
    """Under the plan's controller the Hall person is the plant: its glycogen and adaptive
    thermogenesis carry over from day to day (re-deriving the Hall state from the compartments
    each morning would reset them)."""
    from app.core.advisor import PlanSpec, project
    from app.core.allocation import Allocator
    from app.core.model import ControlModel, Plant
    from app.core.observer import StateEstimate
    from app.core.parameters import Baseline, ModelParameters
    from app.core.trajectory import CubicReference

    base = Baseline(30.0, 45.0, 25.0, EI=3500.0)
    model = ControlModel.fitted(ModelParameters(), base, 10.0, 35.0)
    plan = PlanSpec("body_mass", "allocation_fl", CubicReference(100.0, -0.05, 70.0, 0.0, 500.0),
                    3000.0, 3500.0)  # fmt: skip
    hist = [StateEstimate(k, 30.0, 45.0, 25.0, 100.0, 0.0, None, False, 0.0) for k in range(4)]
    plant = HallPlant.for_scenario(HallSubject(), X0, 3500.0)
    states, advice = project(model, plant, plan, hist, {}, 40, Allocator())
    x = plant.state_of(hist[-1].x)
    for a in advice:
        x = plant.step_day(x, a.energy_intake, a.delta)
    assert_allclose(states[-1].x, plant.compartments(x), atol=1e-12)
    assert x[hall.HallState.AT] < -1.0  # the intake cut builds adaptive thermogenesis
    paper, _ = project(model, Plant(ModelParameters(), base), plan, hist, {}, 40, Allocator())
    assert abs(paper[-1].weight - states[-1].weight) > 0.01
