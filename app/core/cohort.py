"""The soft-switching observer for many subjects at once: the replay kernel's day loop over every
subject, compiled (``_replay_kernel.run_cohort``), so the maths, day conventions and
integration are those of :func:`app.core.observer.replay`, operation for operation.

The cohort is described by arrays rather than by :class:`~app.core.observer.DayInput` objects
(ten thousand subjects by a year are 3.65 million of them): :func:`history_from_logs` builds the
arrays from per-subject logs with ``replay``'s fallbacks, for tests and small cohorts.

Shapes: n subjects, days 0 .. D. Morning quantities have D + 1 columns, daily inputs D.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from app.core import _replay_kernel, observer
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
    if x0 is None:
        x0 = np.array([[m.baseline.F, m.baseline.L, m.baseline.ECF] for m in models])
    elif x0.shape != (n, 3):
        raise ShapeError(f"x0: expected shape {(n, 3)}, got {x0.shape}")
    C = np.array([observer.kernel_coefficients(m, gains) for m in models], dtype=np.float64)
    # the kernel takes an input per morning (the last one moves nothing)
    EI = np.zeros((n, days + 1))
    delta = np.zeros((n, days + 1))
    ci = np.ones((n, days + 1))
    EI[:, :days], delta[:, :days] = history.EI, history.delta
    EI_b = np.array([[m.baseline.EI] for m in models])
    ci[:, :days] = EI[:, :days] / EI_b
    if history.ci_ratio is not None:
        ci[:, :days] = np.where(np.isnan(history.ci_ratio), ci[:, :days], history.ci_ratio)
    meas = history.measurements
    order = np.lexsort((meas.day, meas.subject))
    start = np.searchsorted(meas.subject[order], np.arange(n + 1)).astype(np.int64)
    out = _replay_kernel.run_cohort(
        C, gains.substeps, 0, np.ascontiguousarray(x0, dtype=np.float64), EI, delta, ci,
        np.ascontiguousarray(history.weight, dtype=np.float64), start,
        meas.day[order].astype(np.int64), meas.F[order], meas.L[order], meas.ECF[order],
    )  # fmt: skip
    return CohortEstimates(F=out[0], L=out[1], ECF=out[2], q=out[3])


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
