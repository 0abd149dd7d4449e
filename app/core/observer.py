"""The soft-switching observer: body composition from daily weigh-ins and periodic DXA.

x_hat' = f(x_hat, y) + g(x_hat, y) u + (1 - q) G1 (y1 - C1 x_hat) + q G2 (y2 - C2 x_hat)

with C1 = [1 1 1] (the morning weight y1), y2 the latest composition measurement (held until the
next one; C2 holds the rows it measured), and q = exp(-(t - t_j) / k_q) after a measurement on
day t_j (q = 0 before the first). The observer is integrated as the continuous system it is, over
each day, by RK4 sub-steps: one Euler step a day diverges with the paper's gains (C1 G1 = 2.8/day).

Day conventions: the estimate for day d is the state on the morning of d, before that day's
intake; the inputs of day d move the state from the morning of d to the morning of d + 1. The
weight correction is on over [d, d + 1] only when both mornings were weighed (the weight is the
straight line between them); otherwise that day is prediction only. No weight is invented.

:func:`replay` runs a long day loop compiled with numba (``app/core/_replay_kernel.py``) and a
short one (``STEPWISE_MAX_DAYS`` days or fewer, the usual write's) in pure Python,
:func:`replay_stepwise`: one ``_integrate_day`` a day, the reference the kernel is tested against.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from operator import attrgetter
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from app.core import _replay_kernel
from app.core.errors import ParameterError
from app.core.model import ControlModel, State
from app.core.parameters import Baseline, ModelParameters, ObserverGains


@dataclass(frozen=True, slots=True)
class DayInput:
    """What was logged for one day (None where nothing was logged).

    Parameters
    ----------
    day : int
        Days since the baseline (day 0).
    weight : float or None
        Morning body mass (kg).
    EI : float or None
        Energy intake over the day (kcal/day).
    delta : float or None
        Activity coefficient over the day (kcal/kg/day).
    ci_ratio : float or None
        Carbohydrate intake over its baseline, ci / ci_b; None holds the baseline share (EI/EI_b).
    """

    day: int
    weight: float | None = None
    EI: float | None = None
    delta: float | None = None
    ci_ratio: float | None = None


@dataclass(frozen=True, slots=True)
class Measurement:
    """A body-composition measurement (DXA) on the morning of ``day``: fat always, lean optional."""

    day: int
    F: float
    L: float | None = None
    ECF: float | None = None

    def __post_init__(self) -> None:
        for name in ("F", "L", "ECF"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ParameterError(name, f"must be a positive finite mass, got {v!r}")


@dataclass(frozen=True, slots=True)
class StateEstimate:
    """The observer's estimate for the morning of ``day`` with its diagnostics.

    ``inputs_assumed`` is True when the inputs that led into this morning (the previous day's)
    were not logged in full and the assumed ones were used. ``weight_residual`` is y1 - C1 x_hat
    on this morning before any correction (kg), None when the morning was not weighed. ``q`` is
    the switching weight at this morning.
    """

    day: int
    F: float
    L: float
    ECF: float
    measured_weight: float | None
    q: float
    days_since_measurement: int | None
    inputs_assumed: bool
    weight_residual: float | None

    @property
    def weight(self) -> float:
        """Estimated body mass (kg)."""
        return self.F + self.L + self.ECF

    @property
    def x(self) -> State:
        """The estimate as a state tuple (F, L, ECF)."""
        return (self.F, self.L, self.ECF)


class _Coefficients(NamedTuple):
    """The per-subject constants of the observer's right-hand side, computed once per replay.

    A named tuple so that the day integrator can unpack it into locals in one step.
    """

    a: float
    b: float
    K: float
    beta1: float  # 1 - beta
    gL: float
    gF: float
    irF: float  # 1 / rho_F
    irL: float  # 1 / rho_L
    kz: float  # ECF relaxation rate rho_w zeta_Na / Na (1/day)
    ecf_k: float  # rho_w / Na
    ecf_base: float  # zeta_Na ECF_init
    zci: float
    g1F: float
    g1L: float
    g1E: float
    g2F: float
    g2L: float
    g2E: float
    kq: float
    n: int
    h: float


def _coefficients(model: ControlModel, gains: ObserverGains) -> _Coefficients:
    p = model.params
    n = gains.substeps
    return _Coefficients(
        a=model.a,
        b=model.b,
        K=model.K,
        beta1=1.0 - p.beta,
        gL=p.gamma_L,
        gF=p.gamma_F,
        irF=1.0 / p.rho_F,
        irL=1.0 / p.rho_L,
        kz=p.rho_w / p.Na * p.zeta_Na,
        ecf_k=p.rho_w / p.Na,
        ecf_base=p.zeta_Na * model.baseline.ECF,
        zci=p.zeta_ci,
        g1F=gains.G1[0],
        g1L=gains.G1[1],
        g1E=gains.G1[2],
        g2F=gains.G2[0],
        g2L=gains.G2[1],
        g2E=gains.G2[2],
        kq=gains.k_q,
        n=n,
        h=1.0 / n,
    )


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
    return _integrate_day(
        _coefficients(model, gains), x, day, EI, delta, ci_ratio, w0, w1, measurement
    )


def _integrate_day(
    k: _Coefficients,
    x: State,
    day: int,
    EI: float,
    delta: float,
    ci_ratio: float,
    w0: float | None,
    w1: float | None,
    measurement: Measurement | None,
) -> State:
    """The body of :func:`observer_day`: ``_replay_kernel.integrate_day`` (the day written
    once) in the interpreter, with missing values as NaN."""
    nan = math.nan
    q, mF, mL, mE = 0.0, nan, nan, nan
    if measurement is not None:
        q = math.exp(-(day - measurement.day) / k.kq)  # q(s) = q(0) exp(-s / k_q)
        mF = measurement.F
        mL = nan if measurement.L is None else measurement.L
        mE = nan if measurement.ECF is None else measurement.ECF
    return _replay_kernel.integrate_day(
        _KERNEL_COEFFICIENTS(k), k.n, x, EI, delta, ci_ratio,
        nan if w0 is None else w0, nan if w1 is None else w1,
        measurement is not None, mF, mL, mE, q,
    )  # fmt: skip


AssumedInputs = Mapping[int, tuple[float, float]]
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

_LOG_FIELDS = attrgetter("day", "weight", "EI", "delta", "ci_ratio")
_MEASUREMENT_FIELDS = attrgetter("day", "F", "L", "ECF")
_KERNEL_COEFFICIENTS = attrgetter(*(f.name for f in _replay_kernel.Coef))  # in the kernel's order


class ReplayArrays(NamedTuple):
    """The estimates of :func:`replay` as columns, one entry per morning (shape (m,) each).

    ``measured_weight`` and ``weight_residual`` are NaN where the morning was not weighed, and
    ``days_since_measurement`` is -1 before the first measurement (None in ``StateEstimate``).
    Units and meanings are those of :class:`StateEstimate`.
    """

    day: IntArray
    F: FloatArray
    L: FloatArray
    ECF: FloatArray
    measured_weight: FloatArray
    q: FloatArray
    days_since_measurement: IntArray
    inputs_assumed: BoolArray
    weight_residual: FloatArray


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
        Logged days, any order, at most one per day. A NaN is read as not logged.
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

    Raises
    ------
    ParameterError
        A log before day 0, two logs or two measurements on one day.

    Notes
    -----
    Over more than ``STEPWISE_MAX_DAYS`` days the day loop runs compiled
    (``app/core/_replay_kernel.py``, the arithmetic of :func:`observer_day`);
    :func:`replay_arrays` gives the same estimates as arrays without building the objects. The
    first call in a process compiles the kernel or loads it from numba's cache: :func:`warm_up`
    does that ahead of time. A shorter replay runs :func:`replay_stepwise`, the same operations
    in the same order in pure Python: the kernel's call costs more than a few days of that.
    """
    if last_day - (0 if start is None else start.day) <= STEPWISE_MAX_DAYS:
        return replay_stepwise(model, gains, logs, measurements, last_day, assumed, start)
    r = replay_arrays(model, gains, logs, measurements, last_day, assumed, start)
    unweighed = np.flatnonzero(np.isnan(r.measured_weight)).tolist()
    weights: list[float | None] = r.measured_weight.tolist()
    residuals: list[float | None] = r.weight_residual.tolist()
    for i in unweighed:
        weights[i] = residuals[i] = None
    since: list[int | None] = r.days_since_measurement.tolist()
    before_first = int(np.count_nonzero(r.days_since_measurement < 0))  # a prefix of the mornings
    since[:before_first] = [None] * before_first
    return list(
        map(
            StateEstimate,
            r.day.tolist(),
            r.F.tolist(),
            r.L.tolist(),
            r.ECF.tolist(),
            weights,
            r.q.tolist(),
            since,
            r.inputs_assumed.tolist(),
            residuals,
        )
    )


# A replay of this many days or fewer runs in pure Python (replay_stepwise), a longer one in
# the kernel. A day write replays one or two days; there, in the service (caches cold from the
# rest of the request), the kernel path took about 230 us and the stepwise one 80 us, and
# with warm caches the two cross near 2-3 days (bench/RESULTS.md section 4, decision 0010).
STEPWISE_MAX_DAYS = 4


def _given(value: float | None) -> float | None:
    """None for a value that was not logged: None or NaN."""
    return None if value is None or value != value else value


def replay_stepwise(
    model: ControlModel,
    gains: ObserverGains,
    logs: Sequence[DayInput],
    measurements: Sequence[Measurement],
    last_day: int,
    assumed: AssumedInputs | None = None,
    start: StateEstimate | None = None,
) -> list[StateEstimate]:
    """:func:`replay` in pure Python, one ``_integrate_day`` call a day.

    Same parameters, checks and results as :func:`replay`: the compiled kernel performs the
    same operations in the same order (tests/core/test_replay_kernel.py holds the two together;
    they agree to rounding, and on x86-64 to the bit). :func:`replay` runs this for short
    replays; over long ones it is the reference the kernel is tested and timed against.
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
    weights = {d: w for d, log in by_day.items() if (w := _given(log.weight)) is not None}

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
        logged_EI = None if today is None else _given(today.EI)
        logged_delta = None if today is None else _given(today.delta)
        if logged_EI is not None and logged_delta is not None:
            EI, delta, was_assumed = logged_EI, logged_delta, False
        else:
            fallback = assumed.get(day, (base_EI, base_delta))
            EI = fallback[0] if logged_EI is None else logged_EI
            delta = fallback[1] if logged_delta is None else logged_delta
            was_assumed = True
        ci = None if today is None else _given(today.ci_ratio)
        if ci is None:
            ci = EI / base_EI
        w0, w1 = w1, weights.get(day + 1)
        x = _integrate_day(coeffs, x, day, EI, delta, ci, w0, w1, latest)
        while i_next < n_meas and meas_days[i_next] <= day + 1:
            latest = meas[i_next]
            i_next += 1
        out.append(estimate(day + 1, x, was_assumed))
    return out


def replay_arrays(
    model: ControlModel,
    gains: ObserverGains,
    logs: Sequence[DayInput],
    measurements: Sequence[Measurement],
    last_day: int,
    assumed: AssumedInputs | None = None,
    start: StateEstimate | None = None,
) -> ReplayArrays:
    """:func:`replay` as columns: the same estimates, one array entry per morning.

    Parameters and errors are those of :func:`replay`; for a caller that stores rows, this
    skips building a :class:`StateEstimate` per morning.

    Returns
    -------
    ReplayArrays
        Mornings ``start.day`` (or 0) through ``last_day``.
    """
    days, cols = _log_columns(logs)
    mday, mF, mL, mE = _measurement_columns(measurements)
    base = model.baseline
    if start is None:
        day0, x0, assumed0 = 0, (base.F, base.L, base.ECF), False
    else:
        day0, x0, assumed0 = int(start.day), start.x, start.inputs_assumed
    m = max(last_day - day0, 0) + 1  # mornings day0 .. last_day
    slot = days - day0
    kept = (slot >= 0) & (slot < m)
    slot = slot[kept]
    W, EI, delta, ci = np.full((4, m), np.nan)
    for out, col in zip((W, EI, delta, ci), cols, strict=True):
        out[slot] = col[kept]
    # the inputs of days day0 .. last_day - 1 move the state; the last morning's lead nowhere
    missing = np.isnan(EI[:-1]) | np.isnan(delta[:-1])
    if missing.any():
        gap = np.flatnonzero(missing)
        fallback = (base.EI, base.delta)
        got = (assumed or {}).get
        fill = np.array([got(d, fallback) for d in (gap + day0).tolist()], dtype=np.float64)
        for j, col in enumerate((EI, delta)):
            col[gap] = np.where(np.isnan(col[gap]), fill[:, j], col[gap])
    ci = np.where(np.isnan(ci), EI / base.EI, ci)
    coeffs = _coefficients(model, gains)
    c = np.array(kernel_coefficients(model, gains), dtype=np.float64)
    F, L, E, q, residual, since = _replay_kernel.run_days(
        c, coeffs.n, day0, np.array(x0, dtype=np.float64), EI, delta, ci, W, mday, mF, mL, mE
    )
    inputs_assumed = np.empty(m, dtype=np.bool_)
    inputs_assumed[0] = assumed0
    inputs_assumed[1:] = missing
    day = np.arange(day0, day0 + m, dtype=np.int64)
    return ReplayArrays(day, F, L, E, W, q, since, inputs_assumed, residual)


def kernel_coefficients(model: ControlModel, gains: ObserverGains) -> tuple[float, ...]:
    """The observer's coefficients for ``model`` and ``gains`` in the kernel's order
    (``_replay_kernel.Coef``)."""
    return tuple(_KERNEL_COEFFICIENTS(_coefficients(model, gains)))


def warm_up() -> None:
    """Compile the replay kernel, or load it from numba's on-disk cache, with a tiny replay.

    The first replay in a process pays this (seconds to compile, a fraction of a second to load);
    the web app calls it at start-up so no request does.
    """
    base = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3000.0)
    model = ControlModel(ModelParameters(), base, a=0.5, b=0.0)
    logs = [DayInput(0, weight=100.0), DayInput(1, weight=100.0, EI=3000.0, delta=0.0)]
    replay_arrays(model, ObserverGains(), logs, [Measurement(1, F=30.0)], last_day=2)


def _log_columns(logs: Sequence[DayInput]) -> tuple[IntArray, tuple[FloatArray, ...]]:
    """Days and the (weight, EI, delta, ci_ratio) columns of the logs, None as NaN; checked."""
    if not logs:
        return np.empty(0, dtype=np.int64), tuple(np.empty(0) for _ in range(4))
    day, *values = zip(*map(_LOG_FIELDS, logs), strict=True)
    days = np.array(day, dtype=np.int64)
    if days[0] < 0 or (len(days) > 1 and not (np.diff(days) > 0).all()):
        _check_days(days)
    return days, tuple(_floats(v) for v in values)


def _check_days(days: IntArray) -> None:
    """Raise for the first log, in the given order, before day 0 or on a day logged before."""
    repeated = np.ones(len(days), dtype=np.bool_)
    repeated[np.unique(days, return_index=True)[1]] = False
    bad = np.flatnonzero((days < 0) | repeated)
    if len(bad):
        d = int(days[bad[0]])
        if d < 0:
            raise ParameterError("day", f"must be >= 0 (the baseline is day 0), got {d}")
        raise ParameterError("day", f"day {d} is logged twice")


def _measurement_columns(
    measurements: Sequence[Measurement],
) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
    """Days, F, L and ECF of the measurements sorted by day, None as NaN; checked."""
    if not measurements:
        return np.empty(0, dtype=np.int64), np.empty(0), np.empty(0), np.empty(0)
    day, F, L, E = zip(*map(_MEASUREMENT_FIELDS, measurements), strict=True)
    days = np.array(day, dtype=np.int64)
    order = np.argsort(days, kind="stable")
    days = days[order]
    if (np.diff(days) == 0).any():
        raise ParameterError("measurements", "two measurements on one day")
    return days, _floats(F)[order], _floats(L)[order], _floats(E)[order]


def _floats(values: tuple[float | None, ...]) -> FloatArray:
    """A float64 array with None as NaN."""
    if values[0] is None and values.count(None) == len(values):  # nobody logged it (ci_ratio)
        return np.full(len(values), np.nan)
    return np.array(values, dtype=np.float64)  # numpy reads None as NaN
