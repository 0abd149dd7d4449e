"""The soft-switching observer for many subjects at once, vectorised over subjects with numpy.

Same maths, day conventions and integration scheme as :func:`app.core.observer.replay` (RK4 with
``gains.substeps`` sub-steps a day, the straight line between two weigh-ins, prediction only on
a day whose either morning was not weighed, the latest composition measurement held and weighed
by q = exp(-(t - t_j) / k_q)); the states agree with ``replay`` to rounding (about 1e-12 kg over
a year). One Python loop runs over days and sub-steps; every operation inside it acts on the
whole cohort, so 10,000 subjects cost little more per day than a hundred.

The cohort is described by arrays rather than by :class:`~app.core.observer.DayInput` objects
(ten thousand subjects by a year are 3.65 million of them): :func:`history_from_logs` builds the
arrays from per-subject logs with ``replay``'s fallbacks, for tests and small cohorts.

Shapes: n subjects, days 0 .. D. Morning quantities have D + 1 columns, daily inputs D.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from app.core.errors import ParameterError, ShapeError
from app.core.model import ControlModel
from app.core.observer import DayInput, Measurement
from app.core.parameters import ObserverGains

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True, slots=True)
class CohortMeasurements:
    """Composition measurements of a cohort, one row each (any order, at most one per subject-day).

    Parameters
    ----------
    subject, day : int arrays, shape (m,)
        Row of the subject in the cohort, and the morning of the measurement (days).
    F : float array, shape (m,)
        Fat mass (kg), always measured.
    L, ECF : float arrays, shape (m,)
        Lean and extracellular-fluid mass (kg), NaN where that measurement did not include it.
    """

    subject: IntArray
    day: IntArray
    F: FloatArray
    L: FloatArray
    ECF: FloatArray

    @classmethod
    def empty(cls) -> CohortMeasurements:
        """No measurement at all."""
        none = np.empty(0)
        return cls(np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64), none, none, none)


@dataclass(frozen=True, slots=True)
class CohortHistory:
    """A cohort's logs over days 0 .. D as arrays.

    Parameters
    ----------
    weight : float array, shape (n, D + 1)
        Morning body mass (kg); NaN where that morning was not weighed.
    EI, delta : float arrays, shape (n, D)
        The inputs that move day d to day d + 1 (kcal/day, kcal/kg/day): the logged value, else
        the one assumed for that day (the issued recommendation), else the baseline's. No NaN.
    ci_ratio : float array, shape (n, D), or None
        Carbohydrate ratio ci/ci_b; NaN (or None for all) holds the baseline share EI / EI_b.
    measurements : CohortMeasurements
        Composition measurements; one on morning j acts from the integration of day j onwards.
    """

    weight: FloatArray
    EI: FloatArray
    delta: FloatArray
    ci_ratio: FloatArray | None
    measurements: CohortMeasurements

    @property
    def shape(self) -> tuple[int, int]:
        """(n subjects, D days of inputs)."""
        n, d = self.EI.shape
        return int(n), int(d)


@dataclass(frozen=True, slots=True)
class CohortEstimates:
    """The observer's estimate for every subject and morning: arrays of shape (n, D + 1).

    ``q`` is the switching weight at each morning (0 before a subject's first measurement).
    """

    F: FloatArray
    L: FloatArray
    ECF: FloatArray
    q: FloatArray

    @property
    def weight(self) -> FloatArray:
        """Estimated body mass (kg), shape (n, D + 1)."""
        return self.F + self.L + self.ECF


def _check(history: CohortHistory, n_models: int) -> tuple[int, int]:
    n, days = history.shape
    if n != n_models:
        raise ShapeError(f"history has {n} subjects but {n_models} models were given")
    if history.weight.shape != (n, days + 1):
        raise ShapeError(f"weight: expected shape {(n, days + 1)}, got {history.weight.shape}")
    if history.delta.shape != (n, days):
        raise ShapeError(f"delta: expected shape {(n, days)}, got {history.delta.shape}")
    if history.ci_ratio is not None and history.ci_ratio.shape != (n, days):
        raise ShapeError(f"ci_ratio: expected shape {(n, days)}, got {history.ci_ratio.shape}")
    if not (np.all(np.isfinite(history.EI)) and np.all(np.isfinite(history.delta))):
        raise ParameterError("inputs", "EI and delta must be finite for every subject and day")
    m = history.measurements
    if len(m.subject) and (m.subject.min() < 0 or m.subject.max() >= n or m.day.min() < 0):
        raise ParameterError("measurements", "subject row or day out of range")
    if len(np.unique(m.subject * (days + 2) + m.day)) != len(m.subject):
        raise ParameterError("measurements", "two measurements for one subject on one day")
    return n, days


def replay_cohort(
    models: Sequence[ControlModel],
    gains: ObserverGains,
    history: CohortHistory,
    x0: FloatArray | None = None,
) -> CohortEstimates:
    """Run the observer over every subject's history at once.

    Parameters
    ----------
    models : sequence of ControlModel, length n
        Each subject's control model; they must share one :class:`ModelParameters` (the
        baselines and a+bF fits differ). The baselines are the initial estimates.
    gains : ObserverGains
        One observer tuning for the cohort.
    history : CohortHistory
        The logs, as arrays.
    x0 : float array, shape (n, 3), optional
        Initial estimates [F, L, ECF] on morning 0 instead of the baselines.

    Returns
    -------
    CohortEstimates
        Mornings 0 .. D.

    Raises
    ------
    ShapeError, ParameterError
        On inconsistent shapes, non-finite inputs, mixed model parameters or duplicate
        measurements.
    """
    n, days = _check(history, len(models))
    p = models[0].params
    if any(m.params != p for m in models):
        raise ParameterError("models", "a cohort shares one set of model parameters")
    a = np.array([m.a for m in models])
    b = np.array([m.b for m in models])
    K = np.array([m.K for m in models])
    ecf0 = np.array([m.baseline.ECF for m in models])
    EI_b = np.array([m.baseline.EI for m in models])
    if x0 is None:
        x0 = np.array([[m.baseline.F, m.baseline.L, m.baseline.ECF] for m in models])
    elif x0.shape != (n, 3):
        raise ShapeError(f"x0: expected shape {(n, 3)}, got {x0.shape}")

    beta1, gL, gF = 1.0 - p.beta, p.gamma_L, p.gamma_F
    irF, irL = 1.0 / p.rho_F, 1.0 / p.rho_L
    ecf_k = p.rho_w / p.Na
    kz = ecf_k * p.zeta_Na
    g1F, g1L, g1E = gains.G1
    g2F, g2L, g2E = gains.G2
    kq = gains.k_q
    steps = gains.substeps
    h = 1.0 / steps
    hh, h6 = 0.5 * h, h / 6.0
    decay = math.exp(-hh / kq)
    ecf_base = p.zeta_Na * ecf0

    # measurements grouped by morning
    meas = history.measurements
    order = np.argsort(meas.day, kind="stable")
    m_day, m_sub = meas.day[order], meas.subject[order]
    m_F, m_L, m_E = meas.F[order], meas.L[order], meas.ECF[order]
    bounds = np.searchsorted(m_day, np.arange(days + 2))
    # the held measurement per subject; its missing rows enter with a zero gain
    mF, mL, mE = np.zeros(n), np.zeros(n), np.zeros(n)
    kF, kL, kE = np.zeros(n), np.zeros(n), np.zeros(n)
    t_j = np.zeros(n)
    measured = np.zeros(n, dtype=bool)

    def take_measurements(day: int) -> FloatArray:
        lo, hi = bounds[day], bounds[day + 1]
        if hi > lo:
            rows = m_sub[lo:hi]
            mF[rows] = m_F[lo:hi]
            has_L, has_E = ~np.isnan(m_L[lo:hi]), ~np.isnan(m_E[lo:hi])
            mL[rows] = np.where(has_L, m_L[lo:hi], 0.0)
            mE[rows] = np.where(has_E, m_E[lo:hi], 0.0)
            kF[rows] = g2F
            kL[rows] = np.where(has_L, g2L, 0.0)
            kE[rows] = np.where(has_E, g2E, 0.0)
            t_j[rows] = day
            measured[rows] = True
        q: FloatArray = np.where(measured, np.exp(-(day - t_j) / kq), 0.0)
        return q

    # time-major copies: a day's column of an (n, D) array is strided, a row of (D, n) is not
    W = np.ascontiguousarray(history.weight.T)
    EI_t, delta_t = np.ascontiguousarray(history.EI.T), np.ascontiguousarray(history.delta.T)
    ci_t = None if history.ci_ratio is None else np.ascontiguousarray(history.ci_ratio.T)
    out = np.empty((4, days + 1, n))
    F, L, E = (x0[:, 0].astype(np.float64), x0[:, 1].astype(np.float64),
               x0[:, 2].astype(np.float64))  # fmt: skip
    consts = (a, b, gL, gF, irF, irL, kz, g1F, g1L, g1E)
    for day in range(days):
        q = take_measurements(day)
        out[0, day], out[1, day], out[2, day], out[3, day] = F, L, E, q
        EI, delta = EI_t[day], delta_t[day]
        ci = EI / EI_b
        if ci_t is not None:
            ci = np.where(np.isnan(ci_t[day]), ci, ci_t[day])
        w0, w1 = W[day], W[day + 1]
        has0, has1 = ~np.isnan(w0), ~np.isnan(w1)
        on = (has0 & has1).astype(np.float64)  # weight correction switched on
        y0 = np.where(has0, w0, np.where(has1, w1, 0.0))
        dw = np.where(on > 0.0, w1 - w0, 0.0)
        dS = np.where(has0 | has1, 0.0, delta)  # unweighed: the estimated weight stands in for y
        I0 = beta1 * EI - K - delta * y0
        dI = -delta * dw
        eE = ecf_k * (ecf_base - p.zeta_ci * (1.0 - ci))
        g2 = (mF, mL, mE, kF, kL, kE) if measured.any() else None
        s = 0.0
        for _ in range(steps):
            F, L, E = _rk4_substep(
                F, L, E, s, (hh, h, h6), (y0, dw, I0, dI, dS, eE, on), q, decay, consts, g2
            )
            s += h
            q = q * (decay * decay)
    q = take_measurements(days)
    out[0, days], out[1, days], out[2, days], out[3, days] = F, L, E, q
    out = np.ascontiguousarray(out.transpose(0, 2, 1))
    return CohortEstimates(F=out[0], L=out[1], ECF=out[2], q=out[3])


def _rk4_substep(
    F: FloatArray,
    L: FloatArray,
    E: FloatArray,
    s: float,
    steps: tuple[float, float, float],
    day: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray],
    q: FloatArray,
    decay: float,
    consts: tuple[FloatArray, FloatArray, float, float, float, float, float, float, float, float],
    g2: tuple[FloatArray, ...] | None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One RK4 sub-step from s to s + h for the whole cohort (the stages of the single-subject
    integrator, :func:`app.core.observer._integrate_day`). ``g2`` None: nobody measured yet.

    What does not depend on the state (the weight line y, the net intake I, the weights 1 - q
    and q G2) is evaluated once per stage time: the two middle stages share theirs."""
    hh, h, h6 = steps
    y0, dw, I0, dI, dS, eE, on = day
    a, b, gL, gF, irF, irL, kz, g1F, g1L, g1E = consts
    times = (s, s + hh, s + h)
    ys = [y0 + t * dw for t in times]
    Is = [I0 + t * dI for t in times]
    qs = (q, q * decay, q * (decay * decay))
    if g2 is None:
        vs = [on, on, on]
        qk: list[tuple[FloatArray, FloatArray, FloatArray]] = []
        mF = mL = mE = on  # unused
    else:
        mF, mL, mE, kF, kL, kE = g2
        vs = [(1.0 - qt) * on for qt in qs]
        qk = [(qt * kF, qt * kL, qt * kE) for qt in qs]

    def rhs(i: int, Fs: FloatArray, Ls: FloatArray, Es: FloatArray) -> tuple[FloatArray, ...]:
        S = Fs + Ls + Es
        c = (ys[i] - S) * vs[i]
        r = a + b * Fs
        np.clip(r, 0.0, 1.0, out=r)
        N = Is[i] - gL * Ls - gF * Fs - dS * S
        rN = r * N
        dF = (N - rN) * irF + g1F * c
        dL = rN * irL + g1L * c
        dE = eE - kz * Es + g1E * c
        if qk:
            qF, qL, qE = qk[i]
            dF += qF * (mF - Fs)
            dL += qL * (mL - Ls)
            dE += qE * (mE - Es)
        return dF, dL, dE

    k1 = rhs(0, F, L, E)
    k2 = rhs(1, F + hh * k1[0], L + hh * k1[1], E + hh * k1[2])
    k3 = rhs(1, F + hh * k2[0], L + hh * k2[1], E + hh * k2[2])
    k4 = rhs(2, F + h * k3[0], L + h * k3[1], E + h * k3[2])
    return (
        F + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
        L + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
        E + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
    )


def history_from_logs(
    models: Sequence[ControlModel],
    logs: Sequence[Sequence[DayInput]],
    measurements: Sequence[Sequence[Measurement]],
    last_day: int,
    assumed: Sequence[Mapping[int, tuple[float, float]] | None] | None = None,
) -> CohortHistory:
    """Per-subject logs as a :class:`CohortHistory`, with the fallbacks of ``replay``.

    A day whose intake or activity was not logged takes the assumed value for that day, else the
    subject's baseline; a logged carbohydrate ratio is kept, else EI / EI_b holds.
    """
    n = len(models)
    if not (len(logs) == len(measurements) == n) or (assumed is not None and len(assumed) != n):
        raise ShapeError("models, logs, measurements and assumed must have one entry per subject")
    weight = np.full((n, last_day + 1), np.nan)
    EI = np.empty((n, last_day))
    delta = np.empty((n, last_day))
    ci = np.full((n, last_day), np.nan)
    rows: list[tuple[int, int, float, float, float]] = []
    for i, model in enumerate(models):
        base = model.baseline
        taken = (assumed[i] if assumed is not None else None) or {}
        EI[i], delta[i] = base.EI, base.delta
        for day, (ei, dl) in taken.items():
            if 0 <= day < last_day:
                EI[i, day], delta[i, day] = ei, dl
        seen: set[int] = set()
        for log in logs[i]:
            if log.day in seen:
                raise ParameterError("day", f"day {log.day} is logged twice")
            seen.add(log.day)
            if log.weight is not None and log.day <= last_day:
                weight[i, log.day] = log.weight
            if log.day < last_day:
                EI[i, log.day] = EI[i, log.day] if log.EI is None else log.EI
                delta[i, log.day] = delta[i, log.day] if log.delta is None else log.delta
                if log.ci_ratio is not None:
                    ci[i, log.day] = log.ci_ratio
        nan = float("nan")
        rows.extend(
            (i, m.day, m.F, nan if m.L is None else m.L, nan if m.ECF is None else m.ECF)
            for m in measurements[i]
        )
    cols: list[tuple[float, ...]] = list(zip(*rows, strict=True)) if rows else [()] * 5
    meas = CohortMeasurements(
        subject=np.asarray(cols[0], dtype=np.int64),
        day=np.asarray(cols[1], dtype=np.int64),
        F=np.asarray(cols[2], dtype=np.float64),
        L=np.asarray(cols[3], dtype=np.float64),
        ECF=np.asarray(cols[4], dtype=np.float64),
    )
    return CohortHistory(weight=weight, EI=EI, delta=delta, ci_ratio=ci, measurements=meas)
