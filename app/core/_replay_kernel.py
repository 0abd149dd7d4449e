"""The observer's day, written once (:func:`observer_rhs`, :func:`integrate_day`), and its day
loop compiled with numba (:func:`run_days`).

The interpreter runs :func:`integrate_day` for a single day and for short replays
(``observer.replay_stepwise``); :func:`run_days`, the whole of
:func:`app.core.observer.replay_arrays` after the inputs are resolved, runs it compiled over
every day, with the latest composition measurement advanced as the mornings go by and the
per-morning diagnostics. Compiled without fast-math (no reassociation or fused multiply-adds),
the two give the same numbers: tests/core/test_replay_kernel.py holds them together.

Why compiled: a day is 10 sub-steps of RK4, about 1,300 float operations; in Python each costs
about 13 ns, which puts a year near 5 ms however the code is arranged (docs/decisions/0006).

Missing values are NaN: a morning not weighed, a lean or ECF mass the measurement did not
include. ``cache=True`` keeps the machine code on disk (``__pycache__`` beside this file, or
``NUMBA_CACHE_DIR``) so a new process loads it instead of compiling; when no cache directory
is writable the kernel is compiled in each process instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt
from numba import njit
from numba.extending import register_jitable

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


class Coef(IntEnum):
    """Positions in the coefficient vector: the fields of ``observer._Coefficients`` but ``n``."""

    a = 0
    b = 1
    K = 2
    beta1 = 3
    gL = 4
    gF = 5
    irF = 6
    irL = 7
    kz = 8
    ecf_k = 9
    ecf_base = 10
    zci = 11
    g1F = 12
    g1L = 13
    g1E = 14
    g2F = 15
    g2L = 16
    g2E = 17
    kq = 18
    h = 19


def _compile(fn: Callable[..., Any]) -> Any:
    """``njit(cache=True)``, or no cache where numba finds no writable cache directory.

    ``nogil``: the kernel touches no Python object, so other threads of the web app's pool run
    while it does. No ``fastmath``: it would let LLVM reorder the arithmetic.
    """
    try:
        return njit(cache=True, nogil=True)(fn)
    except RuntimeError:  # "cannot cache function ...: no locator available for file ..."
        return njit(nogil=True)(fn)


@register_jitable
def observer_rhs(
    F: float,
    L: float,
    E: float,
    y: float,
    inflow: float,
    v: float,
    qgF: float,
    qgL: float,
    qgE: float,
    k: tuple[float, ...],
) -> tuple[float, float, float]:
    """The observer's right-hand side, written once: (dF, dL, dECF)/ds in kg/day.

    With S = F + L + E, the weight residual c = v (y - S) (v = 1 - q), N the net energy:

        N  = I - gamma_L L - gamma_F F - dS S,   I = (1 - beta) EI - K - delta y  (``inflow``)
        dF = (1 - r) N / rho_F + G1_F c + q G2_F (m_F - F),    r = clip(a + b F, 0, 1)
        dL = r N / rho_L       + G1_L c + q G2_L (m_L - L)
        dE = e - kz E          + G1_E c + q G2_E (m_E - E)

    ``y``, I at this stage's time; ``qgF`` .. ``qgE`` are q G2 (zero for what was not
    measured); ``k`` = (a, b, gamma_L, gamma_F, 1/rho_F, 1/rho_L, kz, e, dS, G1_F, G1_L, G1_E,
    m_F, m_L, m_E), the day's constants (:func:`integrate_day`). With zero gains this is
    ``ControlModel.derivative`` (tests/core/test_replay_kernel.py). Plain Python for the
    interpreter, compiled into the kernel where the kernel calls it.
    """
    a, b, gL, gF, irF, irL, kz, eE, dS, g1F, g1L, g1E, mF, mL, mE = k
    S = F + L + E
    c = v * (y - S)
    r = a + b * F
    r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
    N = inflow - gL * L - gF * F - dS * S
    rN = r * N
    return (
        (N - rN) * irF + g1F * c + qgF * (mF - F),
        rN * irL + g1L * c + qgL * (mL - L),
        eE - kz * E + g1E * c + qgE * (mE - E),
    )


@register_jitable
def integrate_day(
    c: Any,
    n: int,
    x: tuple[float, float, float],
    EI: float,
    delta: float,
    ci: float,
    w0: float,
    w1: float,
    measured: bool,
    mF: float,
    mL: float,
    mE: float,
    q: float,
) -> tuple[float, float, float]:
    """One day of the observer from a morning by RK4 with ``n`` sub-steps, written once: the
    interpreter runs it for short replays and single days, the kernel has it compiled.

    ``c`` holds the coefficients indexed by :class:`Coef` (a tuple or an array); ``x`` is
    (F, L, ECF); ``w0``, ``w1`` the morning weights (NaN: not weighed; the weight correction is
    on only when both are there, and when neither is, the estimated weight stands in for y in
    the delta y term); ``measured`` False: no measurement yet (q = 0); ``mL``, ``mE`` NaN: not
    measured; ``q`` the switching weight at this morning. Between the weigh-ins the weight is
    the straight line between them; q decays as exp(-s / k_q) over the day.
    """
    a, b, K, beta1 = c[Coef.a], c[Coef.b], c[Coef.K], c[Coef.beta1]
    gL, gF, irF, irL = c[Coef.gL], c[Coef.gF], c[Coef.irF], c[Coef.irL]
    kz, ecf_k, ecf_base, zci = c[Coef.kz], c[Coef.ecf_k], c[Coef.ecf_base], c[Coef.zci]
    g1F, g1L, g1E = c[Coef.g1F], c[Coef.g1L], c[Coef.g1E]
    g2F, g2L, g2E, kq, h = c[Coef.g2F], c[Coef.g2L], c[Coef.g2E], c[Coef.kq], c[Coef.h]
    hh = 0.5 * h
    h6 = h / 6.0
    eE = ecf_k * (ecf_base - zci * (1.0 - ci))
    dS = 0.0
    has0 = not math.isnan(w0)
    has1 = not math.isnan(w1)
    if has0 and has1:
        y0 = w0
        dw = w1 - w0
    else:
        g1F = g1L = g1E = 0.0  # prediction only
        dw = 0.0
        if has0:
            y0 = w0
        elif has1:
            y0 = w1
        else:
            y0 = 0.0
            dS = delta  # the delta * y term uses the estimated weight
    I0 = beta1 * EI - K - delta * y0
    dI = -delta * dw
    decay = 1.0
    if measured:
        decay = math.exp(-hh / kq)  # q over half a sub-step
        if math.isnan(mL):
            mL = 0.0
            g2L = 0.0
        if math.isnan(mE):
            mE = 0.0
            g2E = 0.0
    else:
        q = mF = mL = mE = 0.0
        g2F = g2L = g2E = 0.0
    k = (a, b, gL, gF, irF, irL, kz, eE, dS, g1F, g1L, g1E, mF, mL, mE)
    F, L, E = x
    s = 0.0
    ys = y0
    Is = I0
    for _ in range(n):
        qm = q * decay
        qe = qm * decay
        ym = y0 + dw * (s + hh)
        Im = I0 + dI * (s + hh)
        s += h
        ye = y0 + dw * s
        Ie = I0 + dI * s
        k1 = observer_rhs(F, L, E, ys, Is, 1.0 - q, q * g2F, q * g2L, q * g2E, k)
        v, gF2, gL2, gE2 = 1.0 - qm, qm * g2F, qm * g2L, qm * g2E
        k2 = observer_rhs(
            F + hh * k1[0], L + hh * k1[1], E + hh * k1[2], ym, Im, v, gF2, gL2, gE2, k
        )
        k3 = observer_rhs(
            F + hh * k2[0], L + hh * k2[1], E + hh * k2[2], ym, Im, v, gF2, gL2, gE2, k
        )
        k4 = observer_rhs(
            F + h * k3[0], L + h * k3[1], E + h * k3[2], ye, Ie,
            1.0 - qe, qe * g2F, qe * g2L, qe * g2E, k,
        )  # fmt: skip
        F += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        L += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
        E += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
        q, ys, Is = qe, ye, Ie
    return (F, L, E)


@_compile
def run_days(
    c: FloatArray,
    n: int,
    day0: int,
    x0: FloatArray,
    EI: FloatArray,
    delta: FloatArray,
    ci: FloatArray,
    W: FloatArray,
    mday: IntArray,
    mF: FloatArray,
    mL: FloatArray,
    mE: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, IntArray]:
    """The observer from the morning of ``day0`` over ``len(W) - 1`` days.

    Parameters
    ----------
    c : float64 array, shape (len(Coef),)
        The observer's coefficients, indexed by :class:`Coef`.
    n : int
        RK4 sub-steps a day.
    day0 : int
        The first morning.
    x0 : float64 array, shape (3,)
        The state (F, L, ECF) on the morning of ``day0`` (kg).
    EI, delta, ci : float64 arrays, shape (m,)
        Resolved inputs of days ``day0 .. day0 + m - 1`` (the last entry is not used).
    W : float64 array, shape (m,)
        Morning weights of ``day0 .. day0 + m - 1`` (kg), NaN where not weighed.
    mday : int64 array, shape (k,), sorted; mF, mL, mE : float64 arrays, shape (k,)
        The measurements (days; kg, NaN where not measured).

    Returns
    -------
    F, L, ECF, q, weight_residual : float64 arrays, shape (m,)
        Per morning; the residual is NaN where not weighed.
    days_since_measurement : int64 array, shape (m,)
        -1 before the first measurement.
    """
    m = W.shape[0]
    k = mday.shape[0]
    kq = c[Coef.kq]
    Fo = np.empty(m)
    Lo = np.empty(m)
    Eo = np.empty(m)
    qo = np.empty(m)
    ro = np.empty(m)
    do = np.empty(m, dtype=np.int64)
    j = 0  # the measurements on or before the current morning are mday[:j]
    x = (x0[0], x0[1], x0[2])
    for i in range(m):
        day = day0 + i
        while j < k and mday[j] <= day:
            j += 1
        F, L, E = x
        Fo[i] = F
        Lo[i] = L
        Eo[i] = E
        ro[i] = W[i] - (F + L + E)
        if j:
            d = day - mday[j - 1]
            q = math.exp(-d / kq)
            mf, ml, me = mF[j - 1], mL[j - 1], mE[j - 1]
        else:
            d = -1
            q = 0.0
            mf = ml = me = 0.0
        qo[i] = q
        do[i] = d
        if i + 1 < m:
            x = integrate_day(c, n, x, EI[i], delta[i], ci[i], W[i], W[i + 1], j > 0, mf, ml, me, q)
    return Fo, Lo, Eo, qo, ro, do


@_compile
def run_cohort(
    C: FloatArray,
    n: int,
    day0: int,
    X0: FloatArray,
    EI: FloatArray,
    delta: FloatArray,
    ci: FloatArray,
    W: FloatArray,
    start: IntArray,
    mday: IntArray,
    mF: FloatArray,
    mL: FloatArray,
    mE: FloatArray,
) -> FloatArray:
    """:func:`run_days` from morning ``day0`` for each subject i of a cohort: row i of ``C`` (its
    coefficients), ``X0``, ``EI``, ``delta``, ``ci`` and ``W`` (shape (s, m) each, m mornings),
    and its measurements ``mday[start[i]:start[i + 1]]`` (sorted by subject, then day).
    Returns F, L, ECF and q per subject and morning, shape (4, s, m)."""
    s, m = W.shape
    out = np.empty((4, s, m))
    for i in range(s):
        lo, hi = start[i], start[i + 1]
        # copies: contiguous, so that run_days keeps the one specialisation replays use
        F, L, E, q, _, _ = run_days(
            C[i], n, day0, X0[i], EI[i], delta[i], ci[i], W[i],
            mday[lo:hi].copy(), mF[lo:hi].copy(), mL[lo:hi].copy(), mE[lo:hi].copy(),
        )  # fmt: skip
        out[0, i] = F
        out[1, i] = L
        out[2, i] = E
        out[3, i] = q
    return out
