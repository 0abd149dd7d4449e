"""The vectorised cohort observer against the single-subject replay, and the replay's fast
integrator against the straightforward RK4 it replaced (kept here as the reference)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from app.core.cohort import CohortMeasurements, history_from_logs, replay_cohort
from app.core.errors import ParameterError, ShapeError
from app.core.model import ControlModel, Plant, State
from app.core.observer import DayInput, Measurement, StateEstimate, observer_day, replay
from app.core.parameters import Baseline, ModelParameters, ObserverGains

P = ModelParameters()
GAINS = ObserverGains()
BASE = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3500.0)
MODEL = ControlModel.fitted(P, BASE, 10.0, 35.0)


def _subject(
    seed: int, days: int, base: Baseline = BASE
) -> tuple[list[DayInput], list[Measurement], dict[int, tuple[float, float]]]:
    """A noisy history: 5% of weigh-ins and of intakes missing (the latter assumed), DXA every
    90 days alternating fat-only and fat+lean, carbohydrate ratios logged on some days."""
    rng = np.random.default_rng(seed)
    plant = Plant(P, base)
    x: State = (base.F, base.L, base.ECF)
    logs, meas, assumed = [], [], {}
    for k in range(days + 1):
        EI = 0.85 * base.EI * (1 + 0.05 * rng.standard_normal())
        delta = max(0.0, 5.0 * (1 + 0.2 * rng.standard_normal()))
        weight = None if rng.random() < 0.05 else sum(x) + 0.3 * rng.standard_normal()
        logged_ei = None if rng.random() < 0.05 else EI
        ci = 0.9 if rng.random() < 0.1 else None
        logs.append(DayInput(k, weight=weight, EI=logged_ei, delta=delta, ci_ratio=ci))
        if logged_ei is None:
            assumed[k] = (EI, delta)
        if k and k % 90 == 0:
            meas.append(Measurement(k, F=x[0], L=x[1] if (k // 90) % 2 else None))
        x = plant.step_day(x, EI, delta)
    return logs, meas, assumed


def _reference_day(
    model: ControlModel,
    gains: ObserverGains,
    x: State,
    day: int,
    EI: float,
    delta: float,
    ci_ratio: float,
    w0: float | None,
    w1: float | None,
    measurement: Measurement | None,
) -> State:
    """The observer day as first written (a right-hand-side closure called four times per RK4
    sub-step); the fast integrator must reproduce it to rounding."""
    p = model.params
    a, b, K = model.a, model.b, model.K
    correct = w0 is not None and w1 is not None
    n = gains.substeps
    h = 1.0 / n

    def rhs(t: float, F: float, L: float, E: float) -> tuple[float, float, float]:
        est = F + L + E
        if w0 is not None and w1 is not None:
            y = w0 + (w1 - w0) * (t - day)
        else:
            y = w0 if w0 is not None else (w1 if w1 is not None else est)
        r = min(1.0, max(0.0, a + b * F))
        net = (1.0 - p.beta) * EI - K - delta * y - p.gamma_L * L - p.gamma_F * F
        dF = (1.0 - r) * net / p.rho_F
        dL = r * net / p.rho_L
        dE = p.rho_w / p.Na * (p.zeta_Na * (model.baseline.ECF - E) - p.zeta_ci * (1 - ci_ratio))
        q = 0.0
        if measurement is not None:
            q = math.exp(-(t - measurement.day) / gains.k_q)
            dF += q * gains.G2[0] * (measurement.F - F)
            if measurement.L is not None:
                dL += q * gains.G2[1] * (measurement.L - L)
            if measurement.ECF is not None:
                dE += q * gains.G2[2] * (measurement.ECF - E)
        if correct:
            res = (1.0 - q) * (y - est)
            dF, dL, dE = dF + gains.G1[0] * res, dL + gains.G1[1] * res, dE + gains.G1[2] * res
        return dF, dL, dE

    F, L, E = x
    t = float(day)
    for _ in range(n):
        k1 = rhs(t, F, L, E)
        k2 = rhs(t + h / 2, F + h / 2 * k1[0], L + h / 2 * k1[1], E + h / 2 * k1[2])
        k3 = rhs(t + h / 2, F + h / 2 * k2[0], L + h / 2 * k2[1], E + h / 2 * k2[2])
        k4 = rhs(t + h, F + h * k3[0], L + h * k3[1], E + h * k3[2])
        F += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        L += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        E += h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        t += h
    return (F, L, E)


@pytest.mark.parametrize(
    ("w0", "w1", "measurement"),
    [
        (100.0, 99.8, None),
        (None, 99.8, None),
        (100.0, None, None),
        (None, None, None),
        (100.0, 99.8, Measurement(0, F=29.0)),
        (100.0, 99.8, Measurement(-3, F=29.0, L=44.0)),
        (None, None, Measurement(-40, F=29.0, L=44.0, ECF=25.5)),
    ],
)
def test_fast_day_equals_the_reference_rk4(
    w0: float | None, w1: float | None, measurement: Measurement | None
) -> None:
    x = (31.0, 44.0, 26.0)
    got = observer_day(MODEL, GAINS, x, 3, 3000.0, 5.0, 0.9, w0, w1, measurement)
    want = _reference_day(MODEL, GAINS, x, 3, 3000.0, 5.0, 0.9, w0, w1, measurement)
    # same arithmetic up to reassociation: rounding of a 100 kg state (1e-14 kg) times a few
    assert got == pytest.approx(want, abs=1e-12)


def test_replay_over_three_years_equals_the_reference_rk4() -> None:
    logs, meas, assumed = _subject(1, 3 * 365)
    fast = replay(MODEL, GAINS, logs, meas, 3 * 365, assumed)
    by_day = {log.day: log for log in logs}
    x: State = (BASE.F, BASE.L, BASE.ECF)
    worst = 0.0
    for day in range(3 * 365):
        log = by_day[day]
        EI = log.EI if log.EI is not None else assumed[day][0]
        ci = log.ci_ratio if log.ci_ratio is not None else EI / BASE.EI
        latest = max((m for m in meas if m.day <= day), key=lambda m: m.day, default=None)
        x = _reference_day(MODEL, GAINS, x, day, EI, log.delta or 0.0, ci,
                           log.weight, by_day[day + 1].weight, latest)  # fmt: skip
        worst = max(worst, *(abs(u - v) for u, v in zip(x, fast[day + 1].x, strict=True)))
    # the bar for an exactness-preserving speed-up is 1e-9 kg; rounding is ~1e-13
    assert worst < 1e-9


def _cohort() -> tuple[list[ControlModel], list[list[DayInput]], list[list[Measurement]], list]:
    models, logs, meas, assumed = [], [], [], []
    for i in range(6):
        base = Baseline.from_weight(80.0 + 10 * i, F=20.0 + 3 * i, EI=2600.0 + 150 * i)
        model = ControlModel.fitted(P, base, 0.6 * base.F * 0.5, 1.2 * base.F)
        lg, ms, asm = _subject(10 + i, 200, base)
        if i == 1:
            ms = []  # never measured: q stays 0
        if i == 2:
            lg = [log for log in lg if log.day % 7 not in (2, 3)]  # two unweighed days a week
        if i == 3:
            ms = [Measurement(0, F=base.F), Measurement(45, F=18.0, L=50.0, ECF=24.0)]
        models.append(model)
        logs.append(lg)
        meas.append(ms)
        assumed.append(asm)
    return models, logs, meas, assumed


def test_cohort_equals_replay_subject_by_subject() -> None:
    models, logs, meas, assumed = _cohort()
    history = history_from_logs(models, logs, meas, 200, assumed)
    est = replay_cohort(models, GAINS, history)
    assert est.F.shape == (6, 201)
    for i, model in enumerate(models):
        ref = replay(model, GAINS, logs[i], meas[i], 200, assumed[i])
        x = np.array([e.x for e in ref])
        # one loop per subject or one per cohort: the same operations up to reassociation
        np.testing.assert_allclose(est.F[i], x[:, 0], rtol=0, atol=1e-10)
        np.testing.assert_allclose(est.L[i], x[:, 1], rtol=0, atol=1e-10)
        np.testing.assert_allclose(est.ECF[i], x[:, 2], rtol=0, atol=1e-10)
        np.testing.assert_allclose(est.q[i], [e.q for e in ref], rtol=1e-12, atol=0)
        np.testing.assert_allclose(est.weight[i], [e.weight for e in ref], rtol=0, atol=1e-10)


def test_cohort_from_a_given_start_equals_a_resumed_replay() -> None:
    models, logs, meas, assumed = _cohort()
    wrong = np.array([[m.baseline.F + 1, m.baseline.L - 1, m.baseline.ECF + 1] for m in models])
    history = history_from_logs(models, logs, meas, 120, assumed)
    est = replay_cohort(models, GAINS, history, x0=wrong)
    for i, model in enumerate(models):
        start = StateEstimate(0, *wrong[i], None, 0.0, None, False, None)
        ref = replay(model, GAINS, logs[i], meas[i], 120, assumed[i], start=start)
        np.testing.assert_allclose(est.F[i], [e.F for e in ref], rtol=0, atol=1e-10)


def test_cohort_rejects_inconsistent_input() -> None:
    models, logs, meas, assumed = _cohort()
    history = history_from_logs(models, logs, meas, 50, assumed)
    with pytest.raises(ShapeError):
        replay_cohort(models[:5], GAINS, history)
    other = replace(models[0], params=replace(P, gamma_F=3.0))
    with pytest.raises(ParameterError, match="one set of model parameters"):
        replay_cohort([other, *models[1:]], GAINS, history)
    twice = CohortMeasurements(np.array([0, 0]), np.array([5, 5]), np.array([20.0, 21.0]),
                               np.full(2, np.nan), np.full(2, np.nan))  # fmt: skip
    with pytest.raises(ParameterError, match="two measurements"):
        replay_cohort(models, GAINS, replace(history, measurements=twice))
    bad = history.EI.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ParameterError, match="finite"):
        replay_cohort(models, GAINS, replace(history, EI=bad))
