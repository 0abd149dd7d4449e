"""Plant dynamics of the three-compartment energy-balance model, and its control-affine form.

State x = [F, L, ECF] (kg), indexed by :class:`~app.core.parameters.Compartment`. Inputs are the
energy intake EI (kcal/day), the activity coefficient delta (kcal/kg/day) and the carbohydrate
ratio ci/ci_b (dimensionless; 1 at baseline). Time is in days.

The hot paths (one day's RK4 step, the observer's right-hand side) work on plain Python floats:
for a 3-vector they are several times faster than numpy, and a year of history replays in well
under a millisecond.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from app.core.errors import OutOfPhysicalRange, ParameterError, ShapeError
from app.core.parameters import Baseline, ModelParameters

FloatArray = npt.NDArray[np.float64]
State = tuple[float, float, float]


def forbes_r(F: float, p: ModelParameters) -> float:
    """Forbes partition r = c / (c + F): the share of an energy imbalance that goes to lean mass."""
    c = p.c
    return c / (c + F)


def steady_state_K(baseline: Baseline, p: ModelParameters) -> float:
    """Constant K of the resting metabolic rate from the baseline steady state (kcal/day).

    K = (1 - beta) EI_bar - gamma_L L_bar - gamma_F F_bar - delta_bar BM_bar.
    """
    return (
        (1.0 - p.beta) * baseline.EI
        - p.gamma_L * baseline.L
        - p.gamma_F * baseline.F
        - baseline.delta * baseline.weight
    )


@dataclass(frozen=True, slots=True)
class Plant:
    """The true (simulated or forecast) body of one subject.

    Parameters
    ----------
    params : ModelParameters
        Physiological constants.
    baseline : Baseline
        Steady state on day 0; fixes K, ECF_init and the baseline intake EI_b.
    r_scale : float
        Multiplier on the Forbes ratio r (capped so that r <= 1); 1 is the nominal model. The
        paper's allocation scenarios perturb it by (1 + 0.5 rand).
    """

    params: ModelParameters
    baseline: Baseline
    r_scale: float = 1.0
    K: float = field(init=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.r_scale) and self.r_scale > 0):
            raise ParameterError("r_scale", f"must be > 0, got {self.r_scale!r}")
        object.__setattr__(self, "K", steady_state_K(self.baseline, self.params))

    def energy_balance(self, x: State, EI: float, delta: float) -> tuple[float, float]:
        """Energy balance EB (kcal/day) and the Forbes ratio r used, with EE solved exactly.

        EE contains eta_L dL/dt + eta_F dF/dt, which depend on EB, so EB is implicit:
        EB * D = (1 - beta) EI - delta BM - K - gamma_L L - gamma_F F with
        D = 1 + eta_L r / rho_L + eta_F (1 - r) / rho_F.
        """
        p = self.params
        F, L, ECF = x
        r = min(1.0, self.r_scale * forbes_r(F, p))
        D = 1.0 + p.eta_L * r / p.rho_L + p.eta_F * (1.0 - r) / p.rho_F
        BM = F + L + ECF
        rhs = (1.0 - p.beta) * EI - delta * BM - self.K - p.gamma_L * L - p.gamma_F * F
        return rhs / D, r

    def energy_expenditure(self, x: State, EI: float, delta: float) -> float:
        """EE from its definition (PA + TEF + RMR with the eta terms), in kcal/day."""
        p = self.params
        EB, r = self.energy_balance(x, EI, delta)
        dF = (1.0 - r) * EB / p.rho_F
        dL = r * EB / p.rho_L
        F, L, ECF = x
        return (
            delta * (F + L + ECF)
            + p.beta * EI
            + self.K
            + p.gamma_L * L
            + p.eta_L * dL
            + p.gamma_F * F
            + p.eta_F * dF
        )

    def derivative(self, t: float, x: State, u: tuple[float, float, float]) -> State:
        """dx/dt (kg/day) at state x under u = (EI, delta, ci_ratio); t is unused (autonomous)."""
        p = self.params
        EI, delta, ci_ratio = u
        EB, r = self.energy_balance(x, EI, delta)
        dECF = (p.rho_w / p.Na) * (
            p.zeta_Na * (self.baseline.ECF - x[2]) - p.zeta_ci * (1.0 - ci_ratio)
        )
        return ((1.0 - r) * EB / p.rho_F, r * EB / p.rho_L, dECF)

    def step_day(
        self, x: State, EI: float, delta: float, ci_ratio: float | None = None, substeps: int = 4
    ) -> State:
        """Integrate one day with the inputs held, by RK4 with ``substeps`` sub-steps.

        ``ci_ratio`` defaults to EI / EI_b (carbohydrate share of intake held at baseline).
        """
        ratio = EI / self.baseline.EI if ci_ratio is None else ci_ratio
        return rk4(self.derivative, x, (EI, delta, ratio), 1.0, substeps)

    def state_of(self, x: State) -> State:
        """The plant's state for the compartments ``x``: they are its state."""
        return x

    def compartments(self, x: State) -> State:
        """The compartments [F, L, ECF] of the plant's state ``x``: the state itself."""
        return x


Inputs = tuple[float, float, float]
Derivative = Callable[[float, State, Inputs], State]


def rk4(fun: Derivative, x: State, u: Inputs, dt: float, substeps: int) -> State:
    """Classical RK4 over ``dt`` days in ``substeps`` equal steps with the input ``u`` held."""
    h = dt / substeps
    F, L, E = x
    t = 0.0
    for _ in range(substeps):
        k1 = fun(t, (F, L, E), u)
        k2 = fun(t, (F + 0.5 * h * k1[0], L + 0.5 * h * k1[1], E + 0.5 * h * k1[2]), u)
        k3 = fun(t, (F + 0.5 * h * k2[0], L + 0.5 * h * k2[1], E + 0.5 * h * k2[2]), u)
        k4 = fun(t, (F + h * k3[0], L + h * k3[1], E + h * k3[2]), u)
        F += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        L += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        E += h / 6.0 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        t += h
    return (F, L, E)


@dataclass(frozen=True, slots=True)
class ScheduleEntry:
    """From ``from_day`` on (until the next entry), intake EI (kcal/day) and activity delta."""

    from_day: int
    EI: float
    delta: float


@dataclass(frozen=True, slots=True)
class Forecast:
    """Daily trajectory: row k is the morning of day k (day 0 is the baseline). Arrays (N+1,)."""

    day: FloatArray
    F: FloatArray
    L: FloatArray
    ECF: FloatArray

    @property
    def weight(self) -> FloatArray:
        """Body mass (kg) per day."""
        return self.F + self.L + self.ECF


MAX_BODY_MASS_KG = 400.0
"""The heaviest body a forecast may reach (the largest weight the service accepts)."""


def check_physical(x: Sequence[float], day: int) -> None:
    """Raise :class:`OutOfPhysicalRange` unless fat, lean and ECF are positive and the body
    mass is at most :data:`MAX_BODY_MASS_KG` on the morning of ``day``."""
    F, L, ECF = float(x[0]), float(x[1]), float(x[2])
    for name, value in (("fat mass", F), ("lean mass", L), ("ECF", ECF)):
        if not value > 0.0:  # also NaN
            raise OutOfPhysicalRange(day, f"{name} would fall to {value:.2f} kg")
    if F + L + ECF > MAX_BODY_MASS_KG:
        raise OutOfPhysicalRange(
            day, f"body mass would reach {F + L + ECF:.0f} kg (> {MAX_BODY_MASS_KG:.0f})"
        )


def forecast(
    plant: Plant,
    days: int,
    schedule: Sequence[ScheduleEntry],
    x0: State | None = None,
    substeps: int = 4,
) -> Forecast:
    """Simulate ``days`` days from ``x0`` (default: the baseline) under a step-wise schedule.

    Before the first schedule entry the baseline intake and activity hold.
    """
    if days < 0:
        raise ParameterError("days", f"must be >= 0, got {days!r}")
    entries = sorted(schedule, key=lambda e: e.from_day)
    for e in entries:
        if e.from_day < 0:
            raise ParameterError("schedule.from_day", f"must be >= 0, got {e.from_day!r}")
        if not (math.isfinite(e.EI) and e.EI >= 0):
            raise ParameterError("schedule.energy_intake_kcal", f"must be >= 0, got {e.EI!r}")
        if not (math.isfinite(e.delta) and e.delta >= 0):
            raise ParameterError("schedule.activity_delta", f"must be >= 0, got {e.delta!r}")
    b = plant.baseline
    x: State = (b.F, b.L, b.ECF) if x0 is None else x0
    out = np.empty((days + 1, 3))
    out[0] = x
    EI, delta, idx = b.EI, b.delta, 0
    for k in range(days):
        while idx < len(entries) and entries[idx].from_day <= k:
            EI, delta = entries[idx].EI, entries[idx].delta
            idx += 1
        x = plant.step_day(x, EI, delta, substeps=substeps)
        check_physical(x, k + 1)
        out[k + 1] = x
    return Forecast(
        day=np.arange(days + 1, dtype=np.float64), F=out[:, 0], L=out[:, 1], ECF=out[:, 2]
    )


def fit_forbes_linear(
    F_min: float, F_max: float, p: ModelParameters, n: int = 201
) -> tuple[float, float]:
    """Least-squares fit of 1 / (1 + F/c) by a + b F over F in [F_min, F_max] (kg).

    Returns ``(a, b)``; the fit is over a uniform grid of ``n`` points.
    """
    if not (math.isfinite(F_min) and math.isfinite(F_max) and 0 < F_min < F_max):
        raise ParameterError("fat_range", f"need 0 < F_min < F_max, got {F_min!r}, {F_max!r}")
    F = np.linspace(F_min, F_max, n)
    target = 1.0 / (1.0 + F / p.c)
    design = np.column_stack([np.ones_like(F), F])
    (a, b), *_ = np.linalg.lstsq(design, target, rcond=None)
    return float(a), float(b)


@dataclass(frozen=True, slots=True)
class ControlModel:
    """The control-affine model of the observer and the allocator: x' = f(x, y) + g(x, y) u.

    It replaces 1/(1 + F/c) by a + bF and drops the eta terms, as the paper does, and restores
    the 1/rho_F and 1/rho_L factors its printed f omits. ``y`` is the measured body mass used in
    the delta*BM term. With u = [EI, delta]:

    f = [-(1-r)(K + gamma_L L + gamma_F F)/rho_F, -r(K + gamma_L L + gamma_F F)/rho_L,
         (rho_w/Na)(zeta_Na (ECF_init - ECF) - zeta_ci)]
    g = [[(1-beta)(1-r)/rho_F, -(1-r) y/rho_F], [(1-beta) r/rho_L, -r y/rho_L],
         [(rho_w/Na) zeta_ci / EI_b, 0]]      with r = a + b F.
    """

    params: ModelParameters
    baseline: Baseline
    a: float
    b: float
    K: float = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", steady_state_K(self.baseline, self.params))

    @classmethod
    def fitted(
        cls, params: ModelParameters, baseline: Baseline, F_min: float, F_max: float
    ) -> ControlModel:
        """A control model whose a+bF fit covers the fat range [F_min, F_max] (kg)."""
        a, b = fit_forbes_linear(F_min, F_max, params)
        return cls(params=params, baseline=baseline, a=a, b=b)

    def r(self, F: float) -> float:
        """Linearised Forbes ratio a + b F, kept within [0, 1]."""
        return min(1.0, max(0.0, self.a + self.b * F))

    def derivative(self, x: State, y: float, EI: float, delta: float, ci_ratio: float) -> State:
        """f(x, y) + g(x, y) u with u = (EI, delta) and an explicit carbohydrate ratio."""
        p = self.params
        F, L, ECF = x
        r = self.r(F)
        net = (1.0 - p.beta) * EI - delta * y - self.K - p.gamma_L * L - p.gamma_F * F
        dECF = (p.rho_w / p.Na) * (
            p.zeta_Na * (self.baseline.ECF - ECF) - p.zeta_ci * (1.0 - ci_ratio)
        )
        return ((1.0 - r) * net / p.rho_F, r * net / p.rho_L, dECF)

    def expenditure(self, x: State, y: float, EI: float, delta: float) -> float:
        """Energy expenditure (kcal/day) at ``x`` under (EI, delta): the intake less the energy
        balance ``net`` of :meth:`derivative`, beta EI + K + gamma_L L + gamma_F F + delta y."""
        p = self.params
        F, L, _ = x
        return p.beta * EI + self.K + p.gamma_L * L + p.gamma_F * F + delta * y

    def f(self, x: Sequence[float], y: float) -> FloatArray:
        """Drift f(x, y) (kg/day), shape (3,), for u = [EI, delta] with ci/ci_b = EI/EI_b."""
        xs = _state(x)
        p = self.params
        r = self.r(xs[0])
        rest = self.K + p.gamma_L * xs[1] + p.gamma_F * xs[0]
        return np.array(
            [
                -(1.0 - r) * rest / p.rho_F,
                -r * rest / p.rho_L,
                (p.rho_w / p.Na) * (p.zeta_Na * (self.baseline.ECF - xs[2]) - p.zeta_ci),
            ]
        )

    def g(self, x: Sequence[float], y: float) -> FloatArray:
        """Input matrix g(x, y), shape (3, 2): columns EI (kg/day per kcal/day) and delta."""
        r = self.r(float(_state(x)[0]))
        p = self.params
        return np.array(
            [
                [(1.0 - p.beta) * (1.0 - r) / p.rho_F, -(1.0 - r) * y / p.rho_F],
                [(1.0 - p.beta) * r / p.rho_L, -r * y / p.rho_L],
                [(p.rho_w / p.Na) * p.zeta_ci / self.baseline.EI, 0.0],
            ]
        )

    def mean_slope(
        self, x: Sequence[float], y: float, days: float
    ) -> tuple[FloatArray, FloatArray]:
        """The mean slope of each compartment over the next ``days`` days under a constant
        input u, as ``d + G u`` (kg/day): returns ``(d, G)``, shapes (3,) and (3, 2).

        F and L move slowly, so their slopes are taken at ``x``. ECF relaxes at
        ``ecf_rate`` (about one day) towards the level the input sets, so its mean slope is its
        slope now times ``(1 - exp(-k days)) / (k days)``: over a week a change of intake moves
        ECF by its new equilibrium's shift, not seven days of its first day's slope.
        """
        if not (math.isfinite(days) and days > 0.0):
            raise ParameterError("days", f"must be > 0, got {days!r}")
        f, g = self.f(x, y), self.g(x, y)
        kt = self.params.ecf_rate * days
        share = np.array([1.0, 1.0, -math.expm1(-kt) / kt])
        return f * share, g * share[:, None]


def _state(x: Sequence[float] | FloatArray) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.shape != (3,):
        raise ShapeError(f"x: expected shape (3,), got {arr.shape}")
    return arr
