"""The soft-switching observer: convergence, DXA, gaps, resuming, and why it needs sub-steps."""

import math
from dataclasses import replace

import numpy as np
import pytest

from app.core.model import ControlModel, Plant
from app.core.observer import DayInput, Measurement, StateEstimate, observer_day, replay
from app.core.parameters import Baseline, ModelParameters, ObserverGains

P = ModelParameters()
BASE = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3500.0)
MODEL = ControlModel.fitted(P, BASE, 10.0, 35.0)
GAINS = ObserverGains()
# The paper's initial estimate, 1 kg off in each compartment.
WRONG = StateEstimate(0, 31.0, 44.0, 26.0, None, 0.0, None, False, None)


def _truth(days: int, EI: float = 3000.0, delta: float = 5.0) -> list[tuple[float, float, float]]:
    plant = Plant(P, BASE)
    x = (30.0, 45.0, 25.0)
    xs = [x]
    for _ in range(days):
        x = plant.step_day(x, EI, delta)
        xs.append(x)
    return xs


def _logs(
    xs: list[tuple[float, float, float]], EI: float = 3000.0, delta: float = 5.0
) -> list[DayInput]:
    return [DayInput(k, weight=sum(x), EI=EI, delta=delta) for k, x in enumerate(xs)]


def test_weight_is_tracked_from_a_wrong_start() -> None:
    xs = _truth(200)
    est = replay(MODEL, GAINS, _logs(xs), [], last_day=200, start=WRONG)
    assert len(est) == 201
    # the weight (what the observer sees) converges; the split does not without DXA
    assert abs(est[-1].weight - sum(xs[-1])) < 0.05
    assert est[-1].weight_residual is not None


def test_dxa_pulls_fat_to_the_measurement() -> None:
    xs = _truth(200)
    dxa = [Measurement(day=90, F=xs[90][0])]
    with_dxa = replay(MODEL, GAINS, _logs(xs), dxa, last_day=200, start=WRONG)
    without = replay(MODEL, GAINS, _logs(xs), [], last_day=200, start=WRONG)
    err_with = abs(with_dxa[100].F - xs[100][0])
    err_without = abs(without[100].F - xs[100][0])
    # one fat-only DXA removes about 45% of the fat error (the weight term shares it back)
    assert err_with < 0.6 * err_without
    assert with_dxa[95].days_since_measurement == 5
    assert with_dxa[95].q == pytest.approx(math.exp(-1.0))
    assert with_dxa[89].q == 0.0
    assert with_dxa[89].days_since_measurement is None


def test_missing_weigh_in_is_prediction_only() -> None:
    xs = _truth(20)
    logs = _logs(xs)
    gap = [log if log.day != 10 else replace(log, weight=None) for log in logs]
    full = replay(MODEL, GAINS, logs, [], last_day=20)
    holed = replay(MODEL, GAINS, gap, [], last_day=20)
    assert holed[10].measured_weight is None
    assert holed[10].weight_residual is None
    # estimates before the gap are untouched, after it they differ
    assert [e.x for e in holed[:10]] == [e.x for e in full[:10]]
    assert holed[11].x != full[11].x


def test_missing_inputs_fall_back_to_assumed_and_are_marked() -> None:
    xs = _truth(10)
    logs = [replace(log, EI=None) if log.day == 4 else log for log in _logs(xs)]
    est = replay(MODEL, GAINS, logs, [], last_day=10, assumed={4: (3000.0, 5.0)})
    ref = replay(MODEL, GAINS, _logs(xs), [], last_day=10)
    assert est[5].inputs_assumed
    assert not est[6].inputs_assumed
    assert est[-1].x == pytest.approx(ref[-1].x, abs=1e-12)


def test_resuming_from_a_stored_estimate_equals_a_full_replay() -> None:
    xs = _truth(120)
    dxa = [Measurement(day=30, F=xs[30][0], L=xs[30][1])]
    full = replay(MODEL, GAINS, _logs(xs), dxa, last_day=120)
    resumed = replay(MODEL, GAINS, _logs(xs), dxa, last_day=120, start=full[60])
    assert resumed[0].day == 60
    assert [e.x for e in resumed] == [e.x for e in full[60:]]


def test_fat_only_dxa_corrects_fat_alone() -> None:
    x = (30.0, 45.0, 25.0)
    m = Measurement(day=0, F=29.0)
    moved = observer_day(MODEL, GAINS, x, 0, 3500.0, 0.0, 1.0, None, None, m)
    still = observer_day(MODEL, GAINS, x, 0, 3500.0, 0.0, 1.0, None, None, None)
    assert moved[0] < still[0]
    # lean and ECF only feel the fat change through the dynamics, not through G2
    assert moved[1] == pytest.approx(still[1], abs=1e-3)


def test_one_euler_step_a_day_diverges_but_sub_steps_do_not() -> None:
    xs = _truth(60)

    def euler(days: int) -> float:
        # forward Euler, one step a day: x_{k+1} = x_k + f(x_k) + G1 (y_k - C1 x_k)
        xh = np.array([31.0, 44.0, 26.0])
        for k in range(days):
            y = sum(xs[k])
            f = np.array(MODEL.derivative((xh[0], xh[1], xh[2]), y, 3000.0, 5.0, 3000 / 3500))
            xh = xh + f + np.array(GAINS.G1) * (y - xh.sum())
        return float(abs(xh.sum() - sum(xs[days])))

    assert euler(60) > 1e3  # |1 - C1 G1| = 1.8 per day: the weight error grows geometrically
    est = replay(MODEL, GAINS, _logs(xs), [], last_day=60, start=WRONG)
    assert abs(est[-1].weight - sum(xs[-1])) < 0.05


def test_duplicate_days_are_rejected() -> None:
    with pytest.raises(ValueError, match="twice"):
        replay(MODEL, GAINS, [DayInput(1, weight=100.0), DayInput(1, weight=99.0)], [], 3)
