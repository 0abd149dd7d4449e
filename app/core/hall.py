"""Hall's adult dynamic model of body weight: a second physiology to simulate a person with.

The model of Hall et al. (Lancet 2011, 378:826-37, web appendix; Hall, Am J Physiol Endocrinol
Metab 2010, 298:E449-66; Chow & Hall, PLoS Comput Biol 2008), with the baseline equations and
constants of the open R package ``bw`` (adult model), which is the source of the parity data in
``tests/core/data/hall_parity/``. Glycogen's energy flux enters the balance as rho_G dG/dt
(kcal/day), as the appendix writes it.

=========  ===================================================  ===========
symbol     meaning                                              unit
=========  ===================================================  ===========
F, L       fat mass; lean tissue without glycogen and its water kg
G          glycogen (each kg carries 2.7 kg of water)           kg
ECF        extracellular fluid                                  kg
AT         adaptive thermogenesis                               kcal/day
BW         body weight F + L + ECF + 3.7 G                      kg
EI         energy intake; dEI = EI - EI_b its change            kcal/day
CI         carbohydrate intake, pcarb * EI                      kcal/day
delta      activity coefficient, PA = delta * BW                kcal/kg/day
dNa        change in sodium intake                              mg/day
p          Forbes partition C / (C + F), C = 10.4 rho_L / rho_F 1
=========  ===================================================  ===========

Dynamics (x = [F, L, G, ECF, AT], the state is indexed by :class:`HallState`):

    rho_G G'  = CI - k_G G^2                      k_G = CI_b / G_b^2
    AT'       = (beta_AT dEI - AT) / tau_AT
    Na ECF'   = dNa - zeta_Na (ECF - ECF_b) - zeta_CI (1 - CI / CI_b)
    EE        = K + gamma_F F + gamma_L L + delta BW + beta_TEF dEI + AT + eta_F F' + eta_L L'
    rho_L L'  = p (EI - EE - rho_G G'),   rho_F F' = (1 - p) (EI - EE - rho_G G')

EE holds F' and L', so the balance is solved exactly: with X = EI - rho_G G' - (EE without the
eta terms) and D = 1 + p eta_L / rho_L + (1 - p) eta_F / rho_F, rho_L L' = p X / D and
rho_F F' = (1 - p) X / D.

Activity: ``delta`` in the input is the paper's activity coefficient, added to the baseline
delta_b = ((1 - beta_TEF) PAL - 1) RMR / BW_b. The same energy (PA = delta * BW) enters both
models' expenditure, so the paper's delta is Hall's delta - delta_b. A change dPAL of the
physical-activity level at baseline weight is delta = (1 - beta_TEF) RMR dPAL / BW_b
(:func:`delta_from_pal_change`).

Integration: one day with the inputs held, in one step (the package's dt = 1 day) of the
package's staged RK4 by default (:func:`step_day`): RK4 on [G, ECF, AT], then RK4 on [F, L] with
the day's mean G, ECF and AT at the mid stages. The package holds fat on the integrated Forbes
curve F = F_b exp(rho_L (L - L_b) / (rho_F C)); here F is a state (RK4 keeps it on that curve
to ~1e-10 kg a year), which lets a day's partition p be perturbed. Classical RK4 on the whole
state is the other ``scheme``; ``tests/core/test_hall.py`` measures both.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Literal

import numpy as np
import numpy.typing as npt

from app.core.anthropometry import Sex, body_fat_percent, ecf_silva, rmr_mifflin
from app.core.errors import ParameterError

FloatArray = npt.NDArray[np.float64]
HallVector = tuple[float, float, float, float, float]


class HallState(IntEnum):
    """Index of each entry of a Hall state vector x = [F, L, G, ECF, AT]."""

    F = 0
    L = 1
    G = 2
    ECF = 3
    AT = 4


@dataclass(frozen=True, slots=True)
class HallParameters:
    """The adult model's constants (defaults: the package's)."""

    # The appendix gives kJ; these are its values in kcal as the package rounds them
    # (17.6, 39.5, 7.6 MJ/kg; 13, 92 kJ/kg/day; 750, 960 kJ/kg).
    rho_G: float = 4206.501  # kcal/kg
    rho_F: float = 9440.727  # kcal/kg
    rho_L: float = 1816.444  # kcal/kg
    gamma_F: float = 3.107075  # kcal/kg/day
    gamma_L: float = 21.98853  # kcal/kg/day
    eta_F: float = 179.2543  # kcal/kg
    eta_L: float = 229.4455  # kcal/kg
    beta_TEF: float = 0.1
    beta_AT: float = 0.14
    tau_AT: float = 14.0  # days
    Na: float = 3220.0  # mg/l: sodium concentration of ECF
    zeta_Na: float = 3000.0  # mg/day per l (kg) of ECF off its baseline
    zeta_CI: float = 4000.0  # mg/day
    forbes_kk: float = 10.4  # kg
    glycogen_water: float = 2.7  # kg of water per kg of glycogen
    G_base: float = 0.5  # kg

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ParameterError(name, f"must be finite and >= 0, got {value!r}")
        for name in ("rho_G", "rho_F", "rho_L", "tau_AT", "Na", "zeta_Na", "forbes_kk", "G_base"):
            if getattr(self, name) <= 0:
                raise ParameterError(name, f"must be > 0, got {getattr(self, name)!r}")

    @property
    def C(self) -> float:
        """Forbes constant C = 10.4 rho_L / rho_F (kg), about 2.0 kg."""
        return self.forbes_kk * self.rho_L / self.rho_F


@dataclass(frozen=True, slots=True)
class HallBaseline:
    """A subject on day 0: composition, intake and the constants the steady state fixes.

    Build one with :meth:`build`. ``EI`` is the baseline intake (the reference of dEI and CI_b);
    ``K`` is fixed by balance at the expenditure PAL * RMR, so an ``EI`` given apart from it
    starts the subject out of balance, as in the package.
    """

    sex: Sex
    age: float  # years
    height_m: float
    weight: float  # kg
    PAL: float
    F: float
    L: float
    G: float
    ECF: float
    EI: float  # kcal/day
    delta: float  # kcal/kg/day
    K: float  # kcal/day
    CI_b: float  # kcal/day
    k_G: float  # kcal/day/kg^2
    pcarb_base: float

    @classmethod
    def build(
        cls,
        sex: Sex,
        age: float,
        height_m: float,
        weight_kg: float,
        PAL: float = 1.5,
        fat_mass_kg: float | None = None,
        body_fat_percent_: float | None = None,
        energy_intake: float | None = None,
        pcarb_base: float = 0.5,
        params: HallParameters | None = None,
    ) -> HallBaseline:
        """Baseline from sex, age (years), height (m), weight (kg) and PAL.

        Fat mass is ``fat_mass_kg``, else ``body_fat_percent_`` of the weight, else the
        age-and-BMI equation (:func:`body_fat_percent`). ECF is Silva's, glycogen 0.5 kg, lean
        the remainder; the energy intake defaults to the balanced PAL * RMR.
        """
        p = params or HallParameters()
        if sex not in ("male", "female"):
            raise ParameterError("sex", f"must be 'male' or 'female', got {sex!r}")
        for name, value in (("age", age), ("height_m", height_m), ("weight_kg", weight_kg),
                            ("PAL", PAL)):  # fmt: skip
            if not (math.isfinite(value) and value > 0):
                raise ParameterError(name, f"must be finite and > 0, got {value!r}")
        if not 0.0 < pcarb_base <= 1.0:
            raise ParameterError("pcarb_base", f"must be in (0, 1], got {pcarb_base!r}")
        rmr = rmr_mifflin(sex, age, height_m, weight_kg)
        if fat_mass_kg is not None:
            F = fat_mass_kg
        elif body_fat_percent_ is not None:
            F = weight_kg * body_fat_percent_ / 100.0
        else:
            F = weight_kg * body_fat_percent(sex, age, height_m, weight_kg) / 100.0
        ECF = ecf_silva(sex, age, height_m, weight_kg)
        G = p.G_base
        L = weight_kg - (ECF + F + (1.0 + p.glycogen_water) * G)
        if not (F > 0 and L > 0 and ECF > 0):
            raise ParameterError("fat_mass_kg", f"gives F={F:.3f}, L={L:.3f}, ECF={ECF:.3f} kg")
        EI = rmr * PAL if energy_intake is None else energy_intake
        if not (math.isfinite(EI) and EI > 0):
            raise ParameterError("energy_intake", f"must be > 0, got {EI!r}")
        delta = ((1.0 - p.beta_TEF) * PAL - 1.0) * rmr / weight_kg
        K = rmr * PAL - p.gamma_L * L - p.gamma_F * F - delta * weight_kg
        CI_b = pcarb_base * EI
        return cls(sex, age, height_m, weight_kg, PAL, F, L, G, ECF, EI, delta, K, CI_b,
                   CI_b / G**2, pcarb_base)  # fmt: skip

    @property
    def rmr(self) -> float:
        """Resting metabolic rate at baseline (kcal/day)."""
        return rmr_mifflin(self.sex, self.age, self.height_m, self.weight)

    @property
    def state(self) -> HallVector:
        """The day-0 state [F, L, G, ECF, AT] (AT = 0 at balance)."""
        return (self.F, self.L, self.G, self.ECF, 0.0)


def delta_from_pal_change(baseline: HallBaseline, dPAL: float, params: HallParameters) -> float:
    """The activity coefficient (kcal/kg/day) of a change dPAL in the activity level."""
    return (1.0 - params.beta_TEF) * baseline.rmr * dPAL / baseline.weight


@dataclass(frozen=True, slots=True)
class HallInput:
    """One day's inputs: intake EI (kcal/day), the paper's activity delta (kcal/kg/day, added to
    the baseline's), the sodium change dNa (mg/day) and the carbohydrate share of intake
    (None: the baseline share)."""

    EI: float
    delta: float = 0.0
    sodium_change: float = 0.0
    carb_fraction: float | None = None


@dataclass(frozen=True, slots=True)
class HallModel:
    """Constants and a baseline; ``r_scale`` multiplies the Forbes partition p (capped at 1)."""

    params: HallParameters = field(default_factory=HallParameters)
    baseline: HallBaseline = field(
        default_factory=lambda: HallBaseline.build("male", 40.0, 1.80, 100.0, fat_mass_kg=30.0)
    )
    r_scale: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.r_scale) and self.r_scale > 0):
            raise ParameterError("r_scale", f"must be > 0, got {self.r_scale!r}")


def weight(x: Sequence[float], params: HallParameters) -> float:
    """Body weight BW = F + L + ECF + (1 + 2.7) G (kg)."""
    return x[0] + x[1] + x[3] + (1.0 + params.glycogen_water) * x[2]


def dynamics(t: float, x: Sequence[float], u: HallInput, model: HallModel) -> HallVector:
    """dx/dt of x = [F, L, G, ECF, AT] (kg/day and kcal/day/day); autonomous, t is unused."""
    p, b = model.params, model.baseline
    F, L, G, ECF, AT = x
    dEI = u.EI - b.EI
    CI = (b.pcarb_base if u.carb_fraction is None else u.carb_fraction) * u.EI
    dG = (CI - b.k_G * G * G) / p.rho_G
    dAT = (p.beta_AT * dEI - AT) / p.tau_AT
    dECF = (u.sodium_change - p.zeta_Na * (ECF - b.ECF) - p.zeta_CI * (1.0 - CI / b.CI_b)) / p.Na
    BW = F + L + ECF + (1.0 + p.glycogen_water) * G
    expenditure = (
        b.K + p.gamma_F * F + p.gamma_L * L + (b.delta + u.delta) * BW + p.beta_TEF * dEI + AT
    )
    X = u.EI - p.rho_G * dG - expenditure
    C = p.C
    share = min(1.0, model.r_scale * C / (C + F))
    D = 1.0 + share * p.eta_L / p.rho_L + (1.0 - share) * p.eta_F / p.rho_F
    return ((1.0 - share) * X / (D * p.rho_F), share * X / (D * p.rho_L), dG, dECF, dAT)


Scheme = Literal["rk4", "staged"]


def step_day(
    x: Sequence[float],
    u: HallInput,
    model: HallModel,
    substeps: int = 1,
    scheme: Scheme = "staged",
) -> HallVector:
    """Integrate one day with ``u`` held, in ``substeps`` equal steps.

    ``scheme="rk4"`` is classical RK4 on the whole state. ``scheme="staged"`` is the package's
    order: RK4 on the fast block [G, ECF, AT] (which does not depend on F or L), then RK4 on
    [F, L] with the fast block at the step's start, its mean over the step (both mid stages)
    and its end. The two agree to about 0.005 kg a year after a 500 kcal/day step; classical RK4
    converges to the exact solution as ``substeps`` grows, the staged one carries an O(dt) error.
    """
    if substeps < 1:
        raise ParameterError("substeps", f"must be >= 1, got {substeps!r}")
    h = 1.0 / substeps
    s = tuple(float(v) for v in x)
    for _ in range(substeps):
        s = _rk4(s, u, model, h) if scheme == "rk4" else _staged(s, u, model, h)
    F, L, G, ECF, AT = s
    return (F, L, G, ECF, AT)


def _rk4(s: tuple[float, ...], u: HallInput, model: HallModel, h: float) -> tuple[float, ...]:
    k1 = dynamics(0.0, s, u, model)
    k2 = dynamics(0.0, tuple(v + 0.5 * h * k for v, k in zip(s, k1, strict=True)), u, model)
    k3 = dynamics(0.0, tuple(v + 0.5 * h * k for v, k in zip(s, k2, strict=True)), u, model)
    k4 = dynamics(0.0, tuple(v + h * k for v, k in zip(s, k3, strict=True)), u, model)
    return tuple(
        v + h / 6.0 * (a + 2.0 * b + 2.0 * c + d)
        for v, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)
    )


def _staged(s: tuple[float, ...], u: HallInput, model: HallModel, h: float) -> tuple[float, ...]:
    fast = _rk4(s, u, model, h)[2:]  # G, ECF, AT: F and L do not enter their derivatives
    mid = tuple(0.5 * (a + b) for a, b in zip(s[2:], fast, strict=True))
    F, L = s[0], s[1]
    k1 = dynamics(0.0, s, u, model)
    k2 = dynamics(0.0, (F + 0.5 * h * k1[0], L + 0.5 * h * k1[1], *mid), u, model)
    k3 = dynamics(0.0, (F + 0.5 * h * k2[0], L + 0.5 * h * k2[1], *mid), u, model)
    k4 = dynamics(0.0, (F + h * k3[0], L + h * k3[1], *fast), u, model)
    F += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    L += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    return (F, L, *fast)


@dataclass(frozen=True, slots=True)
class HallTrajectory:
    """Row k is the morning of day k (row 0 the baseline); every array has shape (N + 1,)."""

    x: FloatArray  # (N + 1, 5): F, L, G, ECF, AT
    weight: FloatArray

    def __getitem__(self, which: HallState) -> FloatArray:
        return self.x[:, which]


def simulate(
    model: HallModel,
    days: int,
    energy_intake: Sequence[float] | float | None = None,
    delta: Sequence[float] | float = 0.0,
    sodium_change: Sequence[float] | float = 0.0,
    carb_fraction: float | None = None,
    substeps: int = 1,
    scheme: Scheme = "staged",
) -> HallTrajectory:
    """Run ``days`` days from the baseline; per-day inputs are scalars or sequences of ``days``.

    ``energy_intake`` defaults to the baseline intake; ``delta`` is the paper's activity
    coefficient (kcal/kg/day above the baseline's).
    """
    if days < 0:
        raise ParameterError("days", f"must be >= 0, got {days!r}")
    ei = _per_day("energy_intake", model.baseline.EI if energy_intake is None else energy_intake,
                  days)  # fmt: skip
    dl, na = _per_day("delta", delta, days), _per_day("sodium_change", sodium_change, days)
    out = np.empty((days + 1, 5))
    x = model.baseline.state
    out[0] = x
    for k in range(days):
        x = step_day(x, HallInput(ei[k], dl[k], na[k], carb_fraction), model, substeps, scheme)
        out[k + 1] = x
    g = 1.0 + model.params.glycogen_water
    bw = out[:, 0] + out[:, 1] + out[:, 3] + g * out[:, 2]
    return HallTrajectory(x=out, weight=bw)


def _per_day(name: str, value: Sequence[float] | float, days: int) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(days, float(arr))
    if arr.shape != (days,):
        raise ParameterError(name, f"expected a scalar or shape ({days},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError(name, "must be finite")
    return arr


def steady_state(model: HallModel, u: HallInput) -> HallVector:
    """The state the body settles at under ``u`` held forever (nominal partition, r_scale 1).

    Closed forms for the fast states: G = G_b sqrt(CI / CI_b), AT = beta_AT dEI and
    ECF = ECF_b + (dNa - zeta_CI (1 - CI / CI_b)) / zeta_Na. Fat and lean move along the
    integrated Forbes curve F = F_b exp(rho_L (L - L_b) / (rho_F C)) to where the energy balance
    X vanishes (a scalar root, bracketed and solved by Brent's method).
    """
    from scipy.optimize import brentq

    p, b = model.params, model.baseline
    CI = (b.pcarb_base if u.carb_fraction is None else u.carb_fraction) * u.EI
    G = b.G * math.sqrt(CI / b.CI_b)
    AT = p.beta_AT * (u.EI - b.EI)
    ECF = b.ECF + (u.sodium_change - p.zeta_CI * (1.0 - CI / b.CI_b)) / p.zeta_Na
    scale = p.rho_F * p.C / p.rho_L

    def balance(L: float) -> float:
        F = b.F * math.exp((L - b.L) / scale)
        return dynamics(0.0, (F, L, G, ECF, AT), u, model)[HallState.L]

    lo, hi = 0.2 * b.L, 3.0 * b.L
    L = float(brentq(balance, lo, hi, xtol=1e-12))
    return (b.F * math.exp((L - b.L) / scale), L, G, ECF, AT)
