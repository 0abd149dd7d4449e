"""The advisor (a day's advice from a stored history) agrees with the closed-loop simulator."""

from dataclasses import replace

import numpy as np
import pytest

from app.core.advisor import (
    AdviceInputs,
    PlanSpec,
    SafetyRails,
    advice_inputs,
    advise,
    advise_from,
    memories,
    memory_after,
    output_of,
    project,
)
from app.core.allocation import Allocator
from app.core.control import DeltaBounds, SwitchingGains, switching
from app.core.model import ControlModel, Plant
from app.core.observer import StateEstimate
from app.core.parameters import Baseline, ModelParameters
from app.core.scenarios import configure
from app.core.simulation import SimulationResult, run
from app.core.trajectory import CubicReference

WIDE = SafetyRails(max_ei_step=1e9, max_delta_step=1e9, stale_weight_days=7, max_weekly_loss=0.05)


def _history(r: SimulationResult, upto: int, weights: np.ndarray) -> list[StateEstimate]:
    return [
        StateEstimate(k, *r.x_hat[k], measured_weight=float(weights[k]), q=0.0,
                      days_since_measurement=None, inputs_assumed=False, weight_residual=None)
        for k in range(upto + 1)
    ]  # fmt: skip


def _setup(name: str, **kw: object) -> tuple[SimulationResult, ControlModel, np.ndarray]:
    cfg = replace(configure(name, horizon_days=200), duration_days=60, **kw)  # type: ignore[arg-type]
    r = run(cfg, None)  # no disturbance: the measured weight is the true weight
    base = Baseline(*cfg.x0, EI=cfg.ei_bar, delta=cfg.delta_bar)
    model = ControlModel.fitted(cfg.params, base, *cfg.fat_fit_range)
    return r, model, r.x.sum(axis=1)


@pytest.mark.parametrize("name", ["tdc-body-mass", "switching-body-mass", "switching-fat-mass"])
def test_model_free_advice_equals_the_simulator_command(name: str) -> None:
    r, model, w = _setup(name, delta_bounds=DeltaBounds(-1e6, 1e6))
    cfg = r.config
    ref = CubicReference(cfg.y0, cfg.s0, cfg.y1, cfg.s1, float(cfg.horizon_days))
    plan = PlanSpec(cfg.output, cfg.controller, ref, 0.0, cfg.ei_bar,
                    delta_bounds=DeltaBounds(-1e6, 1e6), switching_gains=cfg.switching_gains,
                    rails=WIDE)  # fmt: skip
    applied = {k: (cfg.ei_bar, float(r.delta[k])) for k in range(60)}
    for day in (1, 10, 37, 59):
        a = advise(model, plan, _history(r, day, w), applied, None)
        assert a.delta == pytest.approx(float(r.delta[day]), abs=1e-9)


def test_allocation_advice_equals_the_simulator_qp() -> None:
    r, model, w = _setup("allocation-smc")
    cfg = r.config
    ref = CubicReference(cfg.y0, cfg.s0, cfg.y1, cfg.s1, float(cfg.horizon_days))
    # the paper's QP: no change penalty
    plan = PlanSpec(cfg.output, cfg.controller, ref, cfg.ei_bar - 500.0, cfg.ei_bar,
                    delta_bounds=DeltaBounds(0.0, 30.0), rails=WIDE,
                    change_weights=None)  # fmt: skip
    applied = {k: (float(r.energy_intake[k]), float(r.delta[k])) for k in range(60)}
    allocator = Allocator()
    for day in (3, 20, 59):
        a = advise(model, plan, _history(r, day, w), applied, allocator)
        assert a.energy_intake == pytest.approx(float(r.energy_intake[day]), abs=1e-4)
        assert a.delta == pytest.approx(float(r.delta[day]), abs=1e-6)


def _simple() -> tuple[ControlModel, PlanSpec, list[StateEstimate]]:
    base = Baseline(30.0, 45.0, 25.0, EI=3500.0)
    model = ControlModel.fitted(ModelParameters(), base, 10.0, 35.0)
    ref = CubicReference(100.0, -0.05, 70.0, 0.0, 500.0)
    plan = PlanSpec("body_mass", "tdc", ref, 3000.0, 3500.0)
    hist = [
        StateEstimate(k, 30.0, 45.0, 25.0, 100.0 + 0.3 * k, 0.0, None, False, 0.0) for k in range(4)
    ]
    return model, plan, hist


def test_daily_step_rail_limits_the_change() -> None:
    model, plan, hist = _simple()  # heavier than planned: TDC asks for a big step up
    a = advise(model, plan, hist, dict.fromkeys(range(4), (3500.0, 1.0)), None)
    assert a.delta == pytest.approx(1.0 + 5.0)
    assert a.status == "saturated"
    assert a.active_bounds == ("delta_max",)


def test_stale_weighings_give_insufficient_data_and_hold_inputs() -> None:
    model, plan, hist = _simple()
    stale = hist + [replace(hist[-1], day=d, measured_weight=None) for d in range(4, 13)]
    a = advise(model, plan, stale, {11: (3400.0, 3.0)}, None)
    assert a.status == "insufficient_data"
    assert (a.energy_intake, a.delta) == (3400.0, 3.0)


@pytest.mark.parametrize("gap", [7, 8])
def test_advice_past_the_gap_limit_is_stale_and_holds_what_was_told(gap: int) -> None:
    model, plan, hist = _simple()
    plan = replace(plan, controller="allocation_fl")
    day = 3 + gap + 1  # ``gap`` days with nothing logged after day 3
    unlogged = hist + [replace(hist[-1], day=d, measured_weight=None) for d in range(4, day + 1)]
    inputs = advice_inputs(plan, unlogged, {day - 1: (3450.0, 2.0)}, (3500.0, 0.0),
                           {day - 1: (3100.0, 4.0)})  # fmt: skip
    a = advise_from(model, plan, replace(inputs, last_logged=3), Allocator())
    if gap > plan.rails.stale_log_days:
        assert a.status == "stale"
        assert (a.energy_intake, a.delta) == (3100.0, 4.0)  # the advice last told, held
        assert a.active_bounds == ()
    else:
        assert a.status == "insufficient_data"  # no weigh-in for a week: inputs held
        assert (a.energy_intake, a.delta) == (3450.0, 2.0)


@pytest.mark.parametrize("controller", ["tdc", "switching", "allocation_fl", "allocation_smc"])
@pytest.mark.parametrize("logged", [(0.0, 0.0), (15000.0, 100.0), (3050.0, 21.0)])
def test_a_log_outside_the_plan_leaves_the_advice_inside_it(
    controller: str, logged: tuple[float, float]
) -> None:
    """The rail around yesterday's logged inputs is clamped into the plan's bounds (a log of
    delta 21 under a delta maximum of 15 made an empty box: ParameterError at delta_min)."""
    model, plan, hist = _simple()
    plan = replace(plan, controller=controller, ei_min=3000.0, ei_max=3100.0,
                   delta_bounds=DeltaBounds(0.0, 15.0))  # type: ignore[arg-type]  # fmt: skip
    allocator = Allocator() if controller.startswith("allocation") else None
    for history in (hist, hist + [replace(hist[-1], day=d, measured_weight=None)
                                  for d in range(4, 13)]):  # fmt: skip
        a = advise(model, plan, history, {history[-1].day - 1: logged}, allocator)
        ei_lo, ei_hi, d_lo, d_hi = a.limits
        assert 3000.0 <= ei_lo <= a.energy_intake <= ei_hi <= 3100.0
        assert 0.0 <= d_lo <= a.delta <= d_hi <= 15.0


def test_projection_under_the_plan_moves_towards_the_target() -> None:
    model, plan, hist = _simple()
    plan = replace(plan, controller="allocation_fl")
    plant = Plant(ModelParameters(), model.baseline)
    hist = [replace(h, measured_weight=100.0) for h in hist]
    states, advice = project(model, plant, plan, hist, {}, 30, Allocator())
    assert len(states) == 31
    assert len(advice) == 30
    assert states[-1].weight < states[0].weight
    assert all(3000.0 - 1e-6 <= a.energy_intake <= 3500.0 + 1e-6 for a in advice)
    with pytest.raises(ValueError, match="days"):
        project(model, plant, plan, hist, {}, 0, None)


@pytest.mark.parametrize("name", ["switching-body-mass", "allocation-smc", "allocation-fl"])
def test_advice_from_stored_memories_equals_advice_from_the_history(name: str) -> None:
    """A store that keeps the memory with each morning and folds new mornings onto it advises
    as the whole history does (what the service does on every write)."""
    r, model, w = _setup(name)
    cfg = r.config
    ref = CubicReference(cfg.y0, cfg.s0, cfg.y1, cfg.s1, float(cfg.horizon_days), 5.0)
    plan = PlanSpec(cfg.output, cfg.controller, ref, cfg.ei_bar - 500.0, cfg.ei_bar,
                    delta_bounds=DeltaBounds(0.0, 30.0), rails=WIDE)  # fmt: skip
    applied = {k: (float(r.energy_intake[k]), float(r.delta[k])) for k in range(60)}
    allocator = Allocator()
    hist = _history(r, 59, w)
    full = memories(plan, hist)
    assert full[:5] == [0.0] * 5  # nothing before the reference starts (day 5)
    assert any(m != 0.0 for m in full[5:])
    # folded in chunks, as writes resume from a stored morning
    chunked = memories(plan, hist[:20]) + memories(plan, hist[20:41], memories(plan, hist[:20])[-1])
    chunked += memories(plan, hist[41:], chunked[-1])
    assert chunked == full
    for day in (4, 5, 6, 30, 59):
        inputs = AdviceInputs(
            estimate=hist[day],
            previous_output=output_of(plan.output, hist[day - 1]),
            memory=full[day - 1],
            last_weighed=day,
            previous_inputs=applied[day - 1],
        )
        got = advise_from(model, plan, inputs, allocator)
        want = advise(model, plan, hist[: day + 1], applied, allocator)
        assert got == want


def test_memory_after_follows_each_controller() -> None:
    ref = CubicReference(100.0, -0.05, 90.0, 0.0, 200.0, 10.0)
    spec = PlanSpec("body_mass", "allocation_fl", ref, 3000.0, 3500.0)
    assert memory_after(spec, 0.0, 9, 101.0) == 0.0
    assert memory_after(spec, 0.5, 12, 101.0) == pytest.approx(0.5 + 101.0 - ref.value(12))
    assert memory_after(replace(spec, controller="tdc"), 0.5, 12, 101.0) == 0.0
    sw = replace(spec, controller="switching", switching_gains=SwitchingGains())
    step = switching(0.5, ref.y0, 101.0, 101.0 - ref.y1, sw.switching_gains, sw.delta_bounds)
    assert memory_after(sw, 0.5, 12, 101.0) == step.integral


def _clinic(
    ei_min: float = 1200.0, ei_max: float = 2300.0, **kw: object
) -> tuple[ControlModel, PlanSpec, StateEstimate]:
    base = Baseline(30.0, 45.0, 25.0, EI=ei_max)
    model = ControlModel.fitted(ModelParameters(), base, 10.0, 35.0)
    ref = CubicReference(100.0, -0.05, 90.0, 0.0, 200.0)
    plan = PlanSpec("body_mass", "allocation_fl", ref, ei_min, ei_max, **kw)  # type: ignore[arg-type]
    est = StateEstimate(40, 30.0, 45.0, 25.0, 100.0, 0.0, None, False, 0.0)
    return model, plan, est


def test_a_logged_700_kcal_day_never_takes_the_advice_below_the_plan_floor() -> None:
    # bounds [1200, 2300]; yesterday 700 kcal logged: the rail (700 + 300) lies below the plan's
    # floor, which wins (the advice used to be 1000 kcal)
    model, plan, est = _clinic()
    for weights in (None, (200.0, 2e6)):
        p = replace(plan, change_weights=weights)
        a = advise_from(model, p, AdviceInputs(est, 100.0, 0.0, 40, (700.0, 0.0)), Allocator())
        assert a.energy_intake >= 1200.0 - 1e-6
        assert a.limits[0] >= 1200.0


def test_the_clinical_floor_wins_over_a_lower_plan_bound_and_says_so() -> None:
    # a plan that allows 800 kcal, a subject far above the reference: the advice goes down to
    # the clinical floor, not below
    model, plan, est = _clinic(
        ei_min=800.0,
        rails=SafetyRails(max_ei_step=1e9, max_weekly_loss=0.05),
        change_weights=None,
        delta_bounds=DeltaBounds(0.0, 0.0),
    )
    est = replace(est, measured_weight=110.0, F=40.0)
    a = advise_from(model, plan, AdviceInputs(est, 110.0, 0.0, 40, (900.0, 0.0)), Allocator())
    assert a.energy_intake == pytest.approx(1200.0, abs=0.05)
    assert "clinical_floor" in a.active_bounds


def test_the_weekly_loss_cap_bounds_the_demanded_slope() -> None:
    model, plan, est = _clinic(
        ei_min=1200.0, rails=SafetyRails(max_ei_step=1e9), change_weights=None
    )
    far = replace(est, measured_weight=115.0, F=45.0)  # 15 kg above the plan: FL asks -10 kg/day
    a = advise_from(model, plan, AdviceInputs(far, 115.0, 0.0, 40, (2300.0, 0.0)), Allocator())
    assert "max_weekly_loss" in a.active_bounds
    # the week's mean slope delivered is the cap: 1% of 115 kg a week
    d, G = model.mean_slope(far.x, 115.0, 7.0)
    slope = float(np.sum(d) + np.sum(G @ np.array([a.energy_intake, a.delta])))
    assert slope == pytest.approx(-0.01 * 115.0 / 7.0, abs=1e-6)
    # the next morning's slope is faster (the model's ECF answers the cut within a day)
    g, f = model.g(far.x, 115.0), model.f(far.x, 115.0)
    assert float(np.sum(f) + np.sum(g @ np.array([a.energy_intake, a.delta]))) < slope - 0.05


def test_a_lean_share_goal_the_loss_would_exceed_holds_the_loss_and_says_so() -> None:
    # at 30 kg of fat about a quarter of a loss is lean in the model: a goal of 10% is exceeded
    model, plan, est = _clinic(max_lean_fraction_of_loss=0.1, change_weights=None)
    a = advise_from(model, plan, AdviceInputs(est, 100.2, 0.0, 40, (2300.0, 0.0)), Allocator())
    assert "max_lean_fraction_of_loss" in a.active_bounds
    g, f = model.g(est.x, 100.0), model.f(est.x, 100.0)
    slope = float(np.sum(f) + np.sum(g @ np.array([a.energy_intake, a.delta])))
    assert slope >= -1e-6
    relaxed = replace(plan, max_lean_fraction_of_loss=0.5)
    b = advise_from(model, relaxed, AdviceInputs(est, 100.2, 0.0, 40, (2300.0, 0.0)), Allocator())
    assert "max_lean_fraction_of_loss" not in b.active_bounds


def test_rails_and_change_penalty_start_from_yesterdays_advice_when_given() -> None:
    # an under-logger: logged 1400 kcal, advised (and eaten) 2000: the rails are 2000 +- 300
    # (not 1400 +- 300) and the advice moves a small share of the way to the demand
    model, plan, est = _clinic()
    inputs = AdviceInputs(est, 100.0, 0.0, 40, (1400.0, 0.0), previous_advice=(2000.0, 1.0))
    a = advise_from(model, plan, inputs, Allocator())
    assert a.limits[:2] == (1700.0, 2300.0)
    assert abs(a.energy_intake - 2000.0) <= 150.0
    assert abs(a.delta - 1.0) <= 0.5


def test_held_inputs_stay_within_the_plan_bounds_and_the_clinical_floor() -> None:
    model, plan, hist = _simple()  # bounds [3000, 3500]
    stale = hist + [replace(hist[-1], day=d, measured_weight=None) for d in range(4, 13)]
    low = advise(model, plan, stale, {11: (700.0, 3.0)}, None)
    assert low.status == "insufficient_data"
    assert low.energy_intake == 3000.0
    clinic = replace(plan, ei_min=500.0)
    assert advise(model, clinic, stale, {11: (700.0, 3.0)}, None).energy_intake == 1200.0
