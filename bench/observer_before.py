"""The observer as it was before the speed-up (commit c203c11), kept verbatim as the bench's
baseline: ``bench/replay.py`` times it against ``app.core.observer.replay`` in the same run.

Not used by the product. The data types are the product's (the code only reads attributes).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Mapping, Sequence

from app.core.errors import ParameterError
from app.core.model import ControlModel, State
from app.core.observer import DayInput, Measurement, StateEstimate
from app.core.parameters import ObserverGains


def observer_day(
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
    """Integrate the observer from the morning of ``day`` to the next morning.

    ``w0`` and ``w1`` are the morning weights of ``day`` and ``day + 1``; the weight correction
    is on only when both are given. ``measurement`` is the latest composition measurement on or
    before ``day`` (None if there is none yet).
    """
    p = model.params
    a, b, K = model.a, model.b, model.K
    beta1 = 1.0 - p.beta
    gL, gF, rF, rL = p.gamma_L, p.gamma_F, p.rho_F, p.rho_L
    ecf_k = p.rho_w / p.Na
    zNa, zci, ecf0 = p.zeta_Na, p.zeta_ci, model.baseline.ECF
    g1F, g1L, g1E = gains.G1
    g2F, g2L, g2E = gains.G2
    correct = w0 is not None and w1 is not None
    if measurement is not None:
        mF, mL, mE = measurement.F, measurement.L, measurement.ECF
        t_j, kq = float(measurement.day), gains.k_q
    n = gains.substeps
    h = 1.0 / n
    dECF_in = -zci * (1.0 - ci_ratio)
    inflow = beta1 * EI - K

    def rhs(t: float, F: float, L: float, E: float) -> tuple[float, float, float]:
        est = F + L + E
        if correct:
            assert w0 is not None
            assert w1 is not None
            y = w0 + (w1 - w0) * (t - day)
        else:
            y = w0 if w0 is not None else (w1 if w1 is not None else est)
        r = a + b * F
        r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
        net = inflow - delta * y - gL * L - gF * F
        dF = (1.0 - r) * net / rF
        dL = r * net / rL
        dE = ecf_k * (zNa * (ecf0 - E) + dECF_in)
        q = 0.0
        if measurement is not None:
            q = math.exp(-(t - t_j) / kq)
            dF += q * g2F * (mF - F)
            if mL is not None:
                dL += q * g2L * (mL - L)
            if mE is not None:
                dE += q * g2E * (mE - E)
        if correct:
            res = (1.0 - q) * (y - est)
            dF += g1F * res
            dL += g1L * res
            dE += g1E * res
        return dF, dL, dE

    F, L, E = x
    t = float(day)
    for _ in range(n):
        k1 = rhs(t, F, L, E)
        k2 = rhs(t + 0.5 * h, F + 0.5 * h * k1[0], L + 0.5 * h * k1[1], E + 0.5 * h * k1[2])
        k3 = rhs(t + 0.5 * h, F + 0.5 * h * k2[0], L + 0.5 * h * k2[1], E + 0.5 * h * k2[2])
        k4 = rhs(t + h, F + h * k3[0], L + h * k3[1], E + h * k3[2])
        F += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        L += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        E += h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        t += h
    return (F, L, E)


AssumedInputs = Mapping[int, tuple[float, float]]


def replay(
    model: ControlModel,
    gains: ObserverGains,
    logs: Sequence[DayInput],
    measurements: Sequence[Measurement],
    last_day: int,
    assumed: AssumedInputs | None = None,
    start: StateEstimate | None = None,
) -> list[StateEstimate]:
    """Run the observer over a subject's history and return one estimate per morning.

    Parameters
    ----------
    model, gains : ControlModel, ObserverGains
        The subject's control model (its baseline is the initial estimate) and observer tuning.
    logs : sequence of DayInput
        Logged days, any order, at most one per day.
    measurements : sequence of Measurement
        Composition measurements, any order, at most one per day.
    last_day : int
        The last morning to estimate (>= 0).
    assumed : mapping day -> (EI, delta), optional
        Inputs to use for a day whose intake or activity was not logged (the recommendation issued
        for it); days in neither fall back to the baseline intake and activity.
    start : StateEstimate, optional
        Resume from this stored estimate instead of the baseline; estimates from ``start.day`` on
        are returned. Replaying from the baseline and resuming from a stored estimate agree.

    Returns
    -------
    list of StateEstimate
        Mornings ``start.day`` (or 0) through ``last_day``.
    """
    by_day: dict[int, DayInput] = {}
    for log in logs:
        if log.day < 0:
            raise ParameterError("day", f"must be >= 0 (the baseline is day 0), got {log.day}")
        if log.day in by_day:
            raise ParameterError("day", f"day {log.day} is logged twice")
        by_day[log.day] = log
    meas = sorted(measurements, key=lambda m: m.day)
    meas_days = [m.day for m in meas]
    if len(set(meas_days)) != len(meas_days):
        raise ParameterError("measurements", "two measurements on one day")
    assumed = assumed or {}
    base = model.baseline

    def latest_measurement(day: int) -> Measurement | None:
        i = bisect_right(meas_days, day)
        return meas[i - 1] if i else None

    def weight(day: int) -> float | None:
        log = by_day.get(day)
        return None if log is None else log.weight

    def estimate(day: int, x: State, assumed_in: bool) -> StateEstimate:
        m = latest_measurement(day)
        w = weight(day)
        return StateEstimate(
            day=day,
            F=x[0],
            L=x[1],
            ECF=x[2],
            measured_weight=w,
            q=0.0 if m is None else math.exp(-(day - m.day) / gains.k_q),
            days_since_measurement=None if m is None else day - m.day,
            inputs_assumed=assumed_in,
            weight_residual=None if w is None else w - (x[0] + x[1] + x[2]),
        )

    if start is None:
        first = estimate(0, (base.F, base.L, base.ECF), False)
    else:
        first = estimate(start.day, start.x, start.inputs_assumed)
    out = [first]
    x = first.x
    for day in range(first.day, last_day):
        today = by_day.get(day)
        EI = today.EI if today is not None else None
        delta = today.delta if today is not None else None
        was_assumed = EI is None or delta is None
        if was_assumed:
            fallback = assumed.get(day, (base.EI, base.delta))
            EI = fallback[0] if EI is None else EI
            delta = fallback[1] if delta is None else delta
        assert EI is not None
        assert delta is not None
        ci = today.ci_ratio if today is not None and today.ci_ratio is not None else EI / base.EI
        x = observer_day(
            model, gains, x, day, EI, delta, ci, weight(day), weight(day + 1),
            latest_measurement(day),
        )  # fmt: skip
        out.append(estimate(day + 1, x, was_assumed))
    return out
