"""The observer replay in pure Python: the reference the compiled kernel is held to.

:func:`replay_python` is the day loop of :func:`app.core.observer.replay` as it was before the
loop moved into the numba kernel (``app/core/_replay_kernel.py``): one call of the pure-Python
integrator ``observer._integrate_day`` a day. The service does not use it; the tests
(tests/core/test_replay_kernel.py) compare the kernel with it, and bench/replay.py times both.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence

from app.core.errors import ParameterError
from app.core.model import ControlModel, State
from app.core.observer import (
    AssumedInputs,
    DayInput,
    Measurement,
    StateEstimate,
    _coefficients,
    _integrate_day,
)
from app.core.parameters import ObserverGains


def replay_python(
    model: ControlModel,
    gains: ObserverGains,
    logs: Sequence[DayInput],
    measurements: Sequence[Measurement],
    last_day: int,
    assumed: AssumedInputs | None = None,
    start: StateEstimate | None = None,
) -> list[StateEstimate]:
    """:func:`app.core.observer.replay` in pure Python, one ``_integrate_day`` call a day.

    The replay loop as it was before the compiled kernel: same parameters, checks and results
    (the kernel agrees with it to about 1e-12 kg over ten years). Returns one
    :class:`StateEstimate` per morning, ``start.day`` (or 0) through ``last_day``.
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
    coeffs = _coefficients(model, gains)
    kq = gains.k_q
    weights = {d: log.weight for d, log in by_day.items() if log.weight is not None}

    if start is None:
        day0, x, assumed0 = 0, (base.F, base.L, base.ECF), False
    else:
        day0, x, assumed0 = start.day, start.x, start.inputs_assumed
    # the latest measurement on or before the current morning, advanced as the days go by
    i_next = bisect_right(meas_days, day0)
    latest = meas[i_next - 1] if i_next else None
    n_meas = len(meas)

    def estimate(day: int, x: State, assumed_in: bool) -> StateEstimate:
        w = weights.get(day)
        return StateEstimate(
            day=day,
            F=x[0],
            L=x[1],
            ECF=x[2],
            measured_weight=w,
            q=0.0 if latest is None else math.exp(-(day - latest.day) / kq),
            days_since_measurement=None if latest is None else day - latest.day,
            inputs_assumed=assumed_in,
            weight_residual=None if w is None else w - (x[0] + x[1] + x[2]),
        )

    out = [estimate(day0, x, assumed0)]
    base_EI, base_delta = base.EI, base.delta
    w1 = weights.get(day0)
    for day in range(day0, last_day):
        today = by_day.get(day)
        logged_EI = None if today is None else today.EI
        logged_delta = None if today is None else today.delta
        if logged_EI is not None and logged_delta is not None:
            EI, delta, was_assumed = logged_EI, logged_delta, False
        else:
            fallback = assumed.get(day, (base_EI, base_delta))
            EI = fallback[0] if logged_EI is None else logged_EI
            delta = fallback[1] if logged_delta is None else logged_delta
            was_assumed = True
        ci = today.ci_ratio if today is not None and today.ci_ratio is not None else EI / base_EI
        w0, w1 = w1, weights.get(day + 1)
        x = _integrate_day(coeffs, x, day, EI, delta, ci, w0, w1, latest)
        while i_next < n_meas and meas_days[i_next] <= day + 1:
            latest = meas[i_next]
            i_next += 1
        out.append(estimate(day + 1, x, was_assumed))
    return out
