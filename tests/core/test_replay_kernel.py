"""The compiled replay against the pure-Python one, field by field, and its edges.

The reference is ``app.core.observer.replay_stepwise``: the replay loop over
``observer._integrate_day`` as it was before the kernel, which ``replay`` still runs for short
replays (``STEPWISE_MAX_DAYS``). The kernel performs the same
operations in the same order, so the two agree to rounding; 1e-10 kg leaves room for a libm
``exp`` that differs in the last bit (q enters every sub-step), far below the 9e-6 kg by which
RK4 with 10 sub-steps itself misses the exact solution (bench/RESULTS.md).
"""

import math
import random
from dataclasses import replace

import numpy as np
import pytest

from app.core import _replay_kernel, observer
from app.core.errors import ParameterError
from app.core.model import ControlModel, Plant, State
from app.core.observer import (
    DayInput,
    Measurement,
    StateEstimate,
    replay,
    replay_arrays,
    replay_stepwise,
)
from app.core.parameters import Baseline, ModelParameters, ObserverGains

P = ModelParameters()
BASE = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3500.0, delta=4.0)
MODEL = ControlModel.fitted(P, BASE, 10.0, 35.0)
GAINS = ObserverGains()
KG = 1e-10  # kg: rounding only (see the module docstring)
nan = math.nan

History = tuple[list[DayInput], list[Measurement], dict[int, tuple[float, float]]]


def _history(seed: int, days: int, logged_days: int | None = None) -> History:
    """A noisy subject over ``days``: the plant under a scattered intake cut, with weigh-ins,
    intakes and activities missing independently (some assumed, the rest on the baseline),
    carbohydrate ratios on some days, and measurements of fat, fat + lean or all three, one of
    them on day 0. Logs stop after ``logged_days``; logs and measurements come shuffled."""
    rng = np.random.default_rng(seed)
    plant = Plant(P, BASE)
    x: State = (BASE.F, BASE.L, BASE.ECF)
    logs, meas, assumed = [], [Measurement(0, F=BASE.F + 1.0)], {}
    for k in range(days + 1):
        EI = 0.85 * BASE.EI * (1 + 0.05 * rng.standard_normal())
        delta = max(0.0, 5.0 * (1 + 0.2 * rng.standard_normal()))
        if logged_days is None or k <= logged_days:
            weight = None if rng.random() < 0.15 else sum(x) + 0.3 * rng.standard_normal()
            ei = None if rng.random() < 0.1 else EI
            de = None if rng.random() < 0.1 else delta
            ci = float(rng.uniform(0.6, 1.2)) if rng.random() < 0.2 else None
            logs.append(DayInput(k, weight=weight, EI=ei, delta=de, ci_ratio=ci))
            if (ei is None or de is None) and rng.random() < 0.6:
                assumed[k] = (0.9 * EI, delta)  # otherwise the baseline fills the gap
        if k and rng.random() < 1 / 45:
            kind = int(rng.integers(3))
            meas.append(
                Measurement(
                    k,
                    F=x[0] * (1 + 0.02 * rng.standard_normal()),
                    L=x[1] if kind >= 1 else None,
                    ECF=x[2] if kind == 2 else None,
                )
            )
        x = plant.step_day(x, EI, delta)
    shuffle = random.Random(seed).shuffle
    shuffle(logs)
    shuffle(meas)
    return logs, meas, assumed


def _assert_same(got: list[StateEstimate], ref: list[StateEstimate]) -> None:
    """Every field: exact where nothing is computed, to rounding where the state is."""
    assert len(got) == len(ref)
    for g, r in zip(got, ref, strict=True):
        assert (g.day, g.measured_weight, g.days_since_measurement, g.inputs_assumed) == (
            r.day,
            r.measured_weight,
            r.days_since_measurement,
            r.inputs_assumed,
        )
        assert g.x == pytest.approx(r.x, rel=0, abs=KG)
        assert g.q == pytest.approx(r.q, rel=1e-14, abs=0)
        if r.weight_residual is None:
            assert g.weight_residual is None
        else:
            assert g.weight_residual == pytest.approx(r.weight_residual, rel=0, abs=KG)


@pytest.mark.parametrize("seed", range(6))
def test_replay_equals_the_pure_python_replay(seed: int) -> None:
    days = 150 + 60 * seed
    logs, meas, assumed = _history(seed, days)
    ref = replay_stepwise(MODEL, GAINS, logs, meas, days, assumed)
    got = replay(MODEL, GAINS, logs, meas, days, assumed)
    _assert_same(got, ref)
    # the history exercised what it should
    assert any(e.inputs_assumed for e in ref)
    assert any(e.measured_weight is None for e in ref)
    assert ref[0].q == 1.0  # the measurement on day 0
    assert any(m.L is None for m in meas)
    assert any(m.L is not None for m in meas)


def test_three_years_without_assumed_inputs_or_measurements() -> None:
    logs, _, _ = _history(11, 3 * 365)
    ref = replay_stepwise(MODEL, GAINS, logs, [], 3 * 365)
    got = replay(MODEL, GAINS, logs, [], 3 * 365)
    _assert_same(got, ref)
    assert all(e.q == 0.0 and e.days_since_measurement is None for e in got)


@pytest.mark.parametrize("start_day", [0, 1, 89, 200, 299])
def test_resuming_equals_the_pure_python_resume(start_day: int) -> None:
    logs, meas, assumed = _history(7, 300)
    stored = replay_stepwise(MODEL, GAINS, logs, meas, 300, assumed)[start_day]
    # a stored estimate that differs from the replay's own, to see that it is the start
    start = replace(stored, F=stored.F + 0.5, inputs_assumed=not stored.inputs_assumed)
    ref = replay_stepwise(MODEL, GAINS, logs, meas, 300, assumed, start)
    got = replay(MODEL, GAINS, logs, meas, 300, assumed, start)
    _assert_same(got, ref)
    assert got[0].day == start_day
    assert got[0].x == start.x
    assert got[0].inputs_assumed == start.inputs_assumed


def test_last_day_beyond_the_logs_falls_back_to_assumed_then_baseline() -> None:
    logs, meas, assumed = _history(3, 200, logged_days=120)
    assumed |= dict.fromkeys(range(150, 160), (2800.0, 6.0))
    ref = replay_stepwise(MODEL, GAINS, logs, meas, 200, assumed)
    got = replay(MODEL, GAINS, logs, meas, 200, assumed)
    _assert_same(got, ref)
    assert all(e.inputs_assumed and e.measured_weight is None for e in got[122:])


def test_gains_and_substeps_are_passed_through() -> None:
    logs, meas, assumed = _history(5, 120)
    gains = ObserverGains(G1=(1.5, 1.0, -0.2), G2=(0.6, 0.9, -0.1), k_q=3.0, substeps=4)
    ref = replay_stepwise(MODEL, gains, logs, meas, 120, assumed)
    got = replay(MODEL, gains, logs, meas, 120, assumed)
    _assert_same(got, ref)
    # and they matter: the default gains give another answer
    assert abs(replay(MODEL, GAINS, logs, meas, 120, assumed)[-1].F - got[-1].F) > 1e-6


@pytest.mark.parametrize(
    ("logs", "meas", "last_day"),
    [
        ([], [], 0),
        ([], [], 5),
        ([DayInput(0, weight=99.0)], [], 0),
        ([DayInput(3, weight=99.0, EI=3000.0)], [Measurement(2, F=29.0, ECF=24.0)], 6),
        ([DayInput(9, weight=99.0)], [Measurement(12, F=29.0)], 4),  # both after last_day
        ([DayInput(1, weight=99.0)], [Measurement(1, F=29.0), Measurement(-3, F=31.0)], 3),
    ],
)
def test_short_and_empty_histories(
    logs: list[DayInput], meas: list[Measurement], last_day: int
) -> None:
    ref = replay_stepwise(MODEL, GAINS, logs, meas, last_day)
    _assert_same(replay(MODEL, GAINS, logs, meas, last_day), ref)
    assert len(ref) == last_day + 1


def test_a_start_after_last_day_returns_the_start_alone() -> None:
    start = StateEstimate(10, 30.0, 45.0, 25.0, None, 0.0, None, True, None)
    ref = replay_stepwise(MODEL, GAINS, [DayInput(10, weight=99.0)], [], 5, None, start)
    got = replay(MODEL, GAINS, [DayInput(10, weight=99.0)], [], 5, None, start)
    _assert_same(got, ref)
    assert [e.day for e in got] == [10]


@pytest.mark.parametrize(
    ("logs", "meas"),
    [
        ([DayInput(2), DayInput(-1)], []),
        ([DayInput(1), DayInput(1)], []),
        ([DayInput(3), DayInput(1), DayInput(3), DayInput(-2)], []),  # the repeat comes first
        ([DayInput(3), DayInput(-2), DayInput(3)], []),  # the negative day comes first
        ([DayInput(1)], [Measurement(4, F=29.0), Measurement(4, F=28.0)]),
        ([DayInput(1), DayInput(1)], [Measurement(4, F=29.0), Measurement(4, F=28.0)]),
    ],
)
def test_bad_histories_raise_as_the_pure_python_replay_does(
    logs: list[DayInput], meas: list[Measurement]
) -> None:
    with pytest.raises(ParameterError) as ref:
        replay_stepwise(MODEL, GAINS, logs, meas, 5)
    with pytest.raises(ParameterError) as got:
        replay(MODEL, GAINS, logs, meas, 5)
    assert str(got.value) == str(ref.value)


def test_replay_arrays_are_the_estimates_as_columns() -> None:
    logs, meas, assumed = _history(2, 400)
    est = replay(MODEL, GAINS, logs, meas, 400, assumed, start=None)
    cols = replay_arrays(MODEL, GAINS, logs, meas, 400, assumed)
    assert cols.day.dtype == np.int64
    assert cols.days_since_measurement.dtype == np.int64
    assert cols.inputs_assumed.dtype == np.bool_
    expected = {
        "day": [e.day for e in est],
        "F": [e.F for e in est],
        "L": [e.L for e in est],
        "ECF": [e.ECF for e in est],
        "measured_weight": [nan if e.measured_weight is None else e.measured_weight for e in est],
        "q": [e.q for e in est],
        "days_since_measurement": [
            -1 if e.days_since_measurement is None else e.days_since_measurement for e in est
        ],
        "inputs_assumed": [e.inputs_assumed for e in est],
        "weight_residual": [nan if e.weight_residual is None else e.weight_residual for e in est],
    }
    assert set(expected) == set(cols._fields)
    for name, values in expected.items():
        np.testing.assert_array_equal(getattr(cols, name), values, err_msg=name)
    assert np.isnan(cols.measured_weight).any()


@pytest.fixture(params=["stepwise", "kernel"])
def path(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Run ``replay`` on either path: short replays take the stepwise one unless forced."""
    if request.param == "kernel":
        monkeypatch.setattr(observer, "STEPWISE_MAX_DAYS", -1)
    return str(request.param)


def test_nan_in_a_log_reads_as_not_logged(path: str) -> None:
    logs = [
        DayInput(0, weight=100.0),
        DayInput(1, weight=nan, EI=nan, ci_ratio=nan),
        DayInput(2, weight=99.0, delta=nan),
    ]
    holes = [DayInput(0, weight=100.0), DayInput(1), DayInput(2, weight=99.0)]
    assert replay(MODEL, GAINS, logs, [], 3) == replay(MODEL, GAINS, holes, [], 3)


@pytest.mark.parametrize("seed", range(8))
def test_short_replays_take_the_stepwise_path_and_match_the_kernel(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every span up to ``STEPWISE_MAX_DAYS`` from stored mornings of a noisy history (assumed
    inputs, gaps, measurements on and between the days): the same estimates either way."""
    logs, meas, assumed = _history(20 + seed, 120)
    full = replay(MODEL, GAINS, logs, meas, 120, assumed)
    kernel_calls = 0
    run_days = _replay_kernel.run_days

    def counted(*args: object) -> object:
        nonlocal kernel_calls
        kernel_calls += 1
        return run_days(*args)

    monkeypatch.setattr(_replay_kernel, "run_days", counted)
    for first in (0, 1, 37, 60 + seed, 115):
        for span in range(observer.STEPWISE_MAX_DAYS + 1):
            last = min(first + span, 120)
            later = [log for log in logs if log.day >= first]
            start = None if first == 0 else full[first]
            stepwise = replay(MODEL, GAINS, later, meas, last, assumed, start)
            assert kernel_calls == 0
            with monkeypatch.context() as forced:
                forced.setattr(observer, "STEPWISE_MAX_DAYS", -1)
                kernel = replay(MODEL, GAINS, later, meas, last, assumed, start)
            assert kernel_calls == 1
            kernel_calls = 0
            _assert_same(stepwise, kernel)
            _assert_same(stepwise, full[first : last + 1])  # resuming a stored morning
    # a longer replay runs the kernel
    replay(MODEL, GAINS, logs, meas, observer.STEPWISE_MAX_DAYS + 1, assumed)
    assert kernel_calls == 1


def test_warm_up_compiles_the_one_signature_every_replay_uses() -> None:
    observer.warm_up()
    signatures = list(_replay_kernel.run_days.signatures)
    assert len(signatures) == 1
    logs, meas, assumed = _history(4, 60)
    start = replay(MODEL, GAINS, logs, meas, 60, assumed)[30]
    replay(MODEL, GAINS, logs, [], 60, None, start)
    replay(MODEL, GAINS, [], [], 0)
    replay(MODEL, GAINS, logs, meas, 90, assumed, replace(start, day=np.int32(30)))
    # no request compiles a second specialisation
    assert list(_replay_kernel.run_days.signatures) == signatures


def test_without_a_writable_cache_the_kernel_compiles_per_process(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[dict[str, bool]] = []

    def njit(**kwargs: bool) -> object:
        calls.append(kwargs)
        if kwargs.get("cache"):
            raise RuntimeError("cannot cache function 'f': no locator available for file 'f.py'")
        return lambda fn: ("compiled", fn)

    monkeypatch.setattr(_replay_kernel, "njit", njit)
    assert _replay_kernel._compile(len) == ("compiled", len)
    assert calls == [{"cache": True, "nogil": True}, {"nogil": True}]


def test_the_observer_rhs_without_corrections_is_the_control_models_derivative() -> None:
    """The observer's right-hand side, written once, is the control model's f + g u when no
    correction acts (zero gains, q = 0, the measured weight in the delta y term)."""
    from app.core._replay_kernel import observer_rhs
    from app.core.model import ControlModel
    from app.core.parameters import Baseline, ModelParameters

    p = ModelParameters()
    model = ControlModel.fitted(p, Baseline(F=30.0, L=45.0, ECF=25.0, EI=3500.0), 10.0, 35.0)
    rng = np.random.default_rng(5)
    ecf_k = p.rho_w / p.Na
    for _ in range(200):
        F, L, E = rng.uniform(5, 60), rng.uniform(30, 70), rng.uniform(15, 35)
        y, EI, delta, ci = (
            F + L + E + rng.normal(0, 1),
            rng.uniform(0, 5000),
            rng.uniform(0, 20),
            rng.uniform(0.5, 1.5),
        )
        eE = ecf_k * (p.zeta_Na * model.baseline.ECF - p.zeta_ci * (1.0 - ci))
        k = (model.a, model.b, p.gamma_L, p.gamma_F, 1 / p.rho_F, 1 / p.rho_L,
             ecf_k * p.zeta_Na, eE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # fmt: skip
        inflow = (1.0 - p.beta) * EI - model.K - delta * y
        got = observer_rhs(F, L, E, y, inflow, 1.0, 0.0, 0.0, 0.0, k)
        want = model.derivative((F, L, E), y, EI, delta, ci)
        # the same terms in another order: a few ulps of kg/day
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
