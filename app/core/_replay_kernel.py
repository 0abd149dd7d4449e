"""The observer's day loop compiled with numba: the arithmetic of ``observer._integrate_day``.

:func:`run_days` is the whole of :func:`app.core.observer.replay_arrays` after the inputs are
resolved: RK4 with ``n`` sub-steps a day over every day, the latest composition measurement
advanced as the mornings go by, and the per-morning diagnostics. Every operation is the one
:func:`app.core.observer._integrate_day` does, in the same order (no fast-math, so no
reassociation or fused multiply-adds), and the pure-Python integrator stays the reference:
tests/core/test_replay_kernel.py holds the two together to 1e-10 kg.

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


@_compile
def _day(
    c: FloatArray,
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
    """One day of RK4 from a morning: ``observer._integrate_day`` line for line.

    ``x`` is (F, L, ECF); ``measured`` False runs the q-free loop (no measurement yet); ``q`` is
    the switching weight at this morning.
    """
    a, b, K, beta1 = c[Coef.a], c[Coef.b], c[Coef.K], c[Coef.beta1]
    gL, gF, irF, irL = c[Coef.gL], c[Coef.gF], c[Coef.irF], c[Coef.irL]
    kz, ecf_k, ecf_base, zci = c[Coef.kz], c[Coef.ecf_k], c[Coef.ecf_base], c[Coef.zci]
    g1F, g1L, g1E = c[Coef.g1F], c[Coef.g1L], c[Coef.g1E]
    g2F, g2L, g2E, kq, h = c[Coef.g2F], c[Coef.g2L], c[Coef.g2E], c[Coef.kq], c[Coef.h]
    hh = 0.5 * h
    h6 = h / 6.0
    inflow = beta1 * EI - K
    eE = ecf_k * (ecf_base - zci * (1.0 - ci))
    dS = 0.0
    has0 = not math.isnan(w0)
    has1 = not math.isnan(w1)
    if has0 and has1:
        y0 = w0
        dw = w1 - w0
    else:
        g1F = g1L = g1E = 0.0
        dw = 0.0
        if has0:
            y0 = w0
        elif has1:
            y0 = w1
        else:
            y0 = 0.0
            dS = delta
    I0 = inflow - delta * y0
    dI = -delta * dw
    F, L, E = x
    s = 0.0
    ys = y0
    Is = I0
    if not measured:
        for _ in range(n):
            ym = y0 + dw * (s + hh)
            Im = I0 + dI * (s + hh)
            s += h
            ye = y0 + dw * s
            Ie = I0 + dI * s
            S = F + L + E
            cc = ys - S
            r = a + b * F
            r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
            N = Is - gL * L - gF * F - dS * S
            rN = r * N
            k1F = (N - rN) * irF + g1F * cc
            k1L = rN * irL + g1L * cc
            k1E = eE - kz * E + g1E * cc
            F2 = F + hh * k1F
            L2 = L + hh * k1L
            E2 = E + hh * k1E
            S = F2 + L2 + E2
            cc = ym - S
            r = a + b * F2
            r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
            N = Im - gL * L2 - gF * F2 - dS * S
            rN = r * N
            k2F = (N - rN) * irF + g1F * cc
            k2L = rN * irL + g1L * cc
            k2E = eE - kz * E2 + g1E * cc
            F2 = F + hh * k2F
            L2 = L + hh * k2L
            E2 = E + hh * k2E
            S = F2 + L2 + E2
            cc = ym - S
            r = a + b * F2
            r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
            N = Im - gL * L2 - gF * F2 - dS * S
            rN = r * N
            k3F = (N - rN) * irF + g1F * cc
            k3L = rN * irL + g1L * cc
            k3E = eE - kz * E2 + g1E * cc
            F2 = F + h * k3F
            L2 = L + h * k3L
            E2 = E + h * k3E
            S = F2 + L2 + E2
            cc = ye - S
            r = a + b * F2
            r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
            N = Ie - gL * L2 - gF * F2 - dS * S
            rN = r * N
            F += h6 * (k1F + 2.0 * (k2F + k3F) + (N - rN) * irF + g1F * cc)
            L += h6 * (k1L + 2.0 * (k2L + k3L) + rN * irL + g1L * cc)
            E += h6 * (k1E + 2.0 * (k2E + k3E) + eE - kz * E2 + g1E * cc)
            ys = ye
            Is = Ie
        return F, L, E

    if math.isnan(mL):
        mL = 0.0
        g2L = 0.0
    if math.isnan(mE):
        mE = 0.0
        g2E = 0.0
    decay = math.exp(-hh / kq)
    for _ in range(n):
        qm = q * decay
        qe = qm * decay
        ym = y0 + dw * (s + hh)
        Im = I0 + dI * (s + hh)
        s += h
        ye = y0 + dw * s
        Ie = I0 + dI * s
        S = F + L + E
        cc = (1.0 - q) * (ys - S)
        r = a + b * F
        r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
        N = Is - gL * L - gF * F - dS * S
        rN = r * N
        k1F = (N - rN) * irF + g1F * cc + q * g2F * (mF - F)
        k1L = rN * irL + g1L * cc + q * g2L * (mL - L)
        k1E = eE - kz * E + g1E * cc + q * g2E * (mE - E)
        F2 = F + hh * k1F
        L2 = L + hh * k1L
        E2 = E + hh * k1E
        S = F2 + L2 + E2
        cc = (1.0 - qm) * (ym - S)
        r = a + b * F2
        r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
        N = Im - gL * L2 - gF * F2 - dS * S
        rN = r * N
        k2F = (N - rN) * irF + g1F * cc + qm * g2F * (mF - F2)
        k2L = rN * irL + g1L * cc + qm * g2L * (mL - L2)
        k2E = eE - kz * E2 + g1E * cc + qm * g2E * (mE - E2)
        F2 = F + hh * k2F
        L2 = L + hh * k2L
        E2 = E + hh * k2E
        S = F2 + L2 + E2
        cc = (1.0 - qm) * (ym - S)
        r = a + b * F2
        r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
        N = Im - gL * L2 - gF * F2 - dS * S
        rN = r * N
        k3F = (N - rN) * irF + g1F * cc + qm * g2F * (mF - F2)
        k3L = rN * irL + g1L * cc + qm * g2L * (mL - L2)
        k3E = eE - kz * E2 + g1E * cc + qm * g2E * (mE - E2)
        F2 = F + h * k3F
        L2 = L + h * k3L
        E2 = E + h * k3E
        S = F2 + L2 + E2
        cc = (1.0 - qe) * (ye - S)
        r = a + b * F2
        r = 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
        N = Ie - gL * L2 - gF * F2 - dS * S
        rN = r * N
        k4F = (N - rN) * irF + g1F * cc + qe * g2F * (mF - F2)
        k4L = rN * irL + g1L * cc + qe * g2L * (mL - L2)
        k4E = eE - kz * E2 + g1E * cc + qe * g2E * (mE - E2)
        F += h6 * (k1F + 2.0 * (k2F + k3F) + k4F)
        L += h6 * (k1L + 2.0 * (k2L + k3L) + k4L)
        E += h6 * (k1E + 2.0 * (k2E + k3E) + k4E)
        q = qe
        ys = ye
        Is = Ie
    return F, L, E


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
            x = _day(c, n, x, EI[i], delta[i], ci[i], W[i], W[i + 1], j > 0, mf, ml, me, q)
    return Fo, Lo, Eo, qo, ro, do
