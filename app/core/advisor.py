"""Next-day advice for one subject from its history: the service's single entry to the controllers.

The controllers' memories (error integrals, the last applied input, the previous day's output)
are rebuilt from the history each time, so the advice for a day is a pure function of the
baseline, the plan and the logs. Only that day's QP is solved; past advice is never recomputed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal, Protocol, TypeVar

from app.core.allocation import AllocationLimits, Allocator, SlopeFloor, Smoothing, ei_lower_bound
from app.core.control import (
    AllocationGains,
    DeltaBounds,
    SwitchingGains,
    TDCGains,
    allocation_demand,
    switching,
    tdc,
)
from app.core.errors import ParameterError
from app.core.model import ControlModel, State, check_physical
from app.core.observer import StateEstimate
from app.core.trajectory import CubicReference
from app.core.vocabulary import Cadence, Controller, Output, Status

S = TypeVar("S")


class DayPlant(Protocol[S]):
    """The person a projection steps: a state of its own type ``S``, started from and seen in
    the paper's compartments [F, L, ECF] (kg). :class:`app.core.model.Plant` (S = the
    compartments) and :class:`app.core.hall_plant.HallPlant` (S = Hall's five states) are two."""

    def state_of(self, x: State) -> S:
        """The state at the compartments ``x``."""
        ...

    def step_day(self, x: S, EI: float, delta: float) -> S:
        """One day under intake EI (kcal/day) and activity delta (kcal/kg/day)."""
        ...

    def compartments(self, x: S) -> State:
        """The compartments [F, L, ECF] of ``x``."""
        ...


@dataclass(frozen=True, slots=True)
class SafetyRails:
    """Limits every recommendation respects whatever the controller asks.

    ``max_ei_step`` (kcal/day) and ``max_delta_step`` (kcal/kg/day) cap the change from the
    previous day's applied input, inside the plan's bounds (a rail never pushes the advice out
    of them); ``stale_weight_days`` is how old the latest weigh-in may be before the advice is
    ``insufficient_data`` (inputs held instead of a new command). ``clinical_floor`` (kcal/day)
    is the lowest intake ever advised, whatever the plan's bounds; ``max_weekly_loss`` the
    largest planned loss of body mass per week as a share of the body mass (the allocation
    controllers never ask for a faster one). ``stale_log_days``: advice for a day more than this
    many days past the latest log is ``stale``, holding what was last told (decision 0033).
    """

    max_ei_step: float = 300.0
    max_delta_step: float = 5.0
    stale_weight_days: int = 7
    clinical_floor: float = 1200.0
    max_weekly_loss: float = 0.01
    stale_log_days: int = 7

    def __post_init__(self) -> None:
        if not (math.isfinite(self.clinical_floor) and self.clinical_floor >= 0):
            raise ParameterError("clinical_floor", f"must be >= 0, got {self.clinical_floor!r}")
        if not (math.isfinite(self.max_weekly_loss) and 0 < self.max_weekly_loss <= 0.05):
            raise ParameterError(
                "max_weekly_loss", f"must be in (0, 0.05], got {self.max_weekly_loss!r}"
            )
        if not self.max_ei_step > 0:
            raise ParameterError("max_ei_step", f"must be > 0, got {self.max_ei_step!r}")
        if not self.max_delta_step > 0:
            raise ParameterError("max_delta_step", f"must be > 0, got {self.max_delta_step!r}")
        if self.stale_weight_days < 1:
            raise ParameterError("stale_weight_days", "must be >= 1")
        if self.stale_log_days < 1:
            raise ParameterError("stale_log_days", "must be >= 1")


DEFAULT_CHANGE_WEIGHTS: tuple[float, float] = (200.0, 2e6)
"""The allocation controllers' day-to-day change weights R: per (kcal/day)^2 and per
(kcal/kg/day)^2 (:class:`app.core.allocation.Smoothing`). 1000 times the habit weights W
(0.2, 1000) with their 1:10^4 ratio kept (a change of 50 kcal/day costs as much as one of 0.5
kcal/kg/day), so the pull back to the habit is 0.1% a day (decision 0022)."""

DEFAULT_TRACKING: float = 0.05
"""Share-setting weight of the demanded slope when the change is penalised: each day the advice
moves about 5% of the way to the slope the feedback law asks (decision 0022)."""


CHECK_IN_DAYS = 7
"""Weekly cadence: a check-in every this many days from the plan's start."""

DEFAULT_MAINTENANCE_BAND_KG = 1.0
"""Weekly cadence: the band around a flat reference inside which the targets do not move (about
the day-to-day swing of a morning weight)."""


@dataclass(frozen=True, slots=True)
class PlanSpec:
    """A plan version in core terms (days count from the subject's baseline, masses in kg)."""

    output: Output
    controller: Controller
    reference: CubicReference
    ei_min: float
    ei_max: float
    delta_bounds: DeltaBounds = field(default_factory=DeltaBounds)
    ei_rho2: float = 1.0
    ei_tau: float = 5.0
    tdc_gains: TDCGains = field(default_factory=TDCGains)
    switching_gains: SwitchingGains = field(default_factory=SwitchingGains)
    allocation_gains: AllocationGains = field(default_factory=AllocationGains)
    rails: SafetyRails = field(default_factory=SafetyRails)
    change_weights: tuple[float, float] | None = DEFAULT_CHANGE_WEIGHTS
    tracking: float = DEFAULT_TRACKING
    max_lean_fraction_of_loss: float | None = None
    cadence: Cadence = "daily"
    """``weekly``: one intake and one activity target a week (:func:`week_holds`)."""
    maintenance_band: float = DEFAULT_MAINTENANCE_BAND_KG
    """Weekly cadence: on a flat reference (a maintenance plan, or any plan after its date) the
    week's targets stay last week's while the output is within this many kg of it."""

    def __post_init__(self) -> None:
        if not self.ei_min <= self.ei_max:
            raise ParameterError("energy_intake_kcal.min", "must be <= energy_intake_kcal.max")
        f = self.max_lean_fraction_of_loss
        if f is not None and not 0.0 < f <= 1.0:
            raise ParameterError("max_lean_fraction_of_loss", f"must be in (0, 1], got {f!r}")
        if self.cadence == "weekly" and self.controller not in ("allocation_fl", "allocation_smc"):
            raise ParameterError("cadence", "weekly advice needs an allocation controller")
        if not (math.isfinite(self.maintenance_band) and self.maintenance_band > 0):
            raise ParameterError("maintenance_band", "must be > 0")

    @property
    def start_day(self) -> int:
        """Day (since the baseline) the plan starts."""
        return int(self.reference.start_day)

    def check_in_day(self, day: int) -> int:
        """The latest check-in on or before ``day``: the plan's start and every
        :data:`CHECK_IN_DAYS` after it (``day`` itself before the plan starts)."""
        if day < self.start_day:
            return day
        return day - (day - self.start_day) % CHECK_IN_DAYS


def week_holds(plan: PlanSpec, day: int, told_day: int | None) -> bool:
    """Whether the advice for ``day`` is what was told on ``told_day``: under a weekly cadence,
    advice told on or after this week's check-in stands for the rest of the week (it changes at
    most once a week). A week whose check-in day passed with nothing told has its check-in on
    the first day advice is asked for; the next one is still the plan's weekday."""
    return (
        plan.cadence == "weekly"
        and told_day is not None
        and day >= plan.start_day
        and plan.check_in_day(day) <= told_day < day
    )


def weekly_tracking(daily: float) -> float:
    """The change penalty's tracking for one solve a week that moves the advice as far as seven
    daily solves at ``daily`` would: each solve moves ``t / (1 + t)`` of the way (decision
    0022), so ``1 - (1 - s)^7`` a week."""
    s = daily / (1.0 + daily)
    week = 1.0 - (1.0 - s) ** CHECK_IN_DAYS
    return week / (1.0 - week)


@dataclass(frozen=True, slots=True)
class Advice:
    """The recommendation for ``day``: intake (kcal/day), activity (kcal/kg/day) and context."""

    day: int
    energy_intake: float
    delta: float
    physical_activity: float
    reference: float
    output: float
    controller: Controller
    status: Status
    active_bounds: tuple[str, ...]
    residual_slope: float
    limits: tuple[float, float, float, float]
    """The bounds in force that day, (EI min, EI max, delta min, delta max): the plan's, the
    time-varying intake floor and the daily-step rails combined."""


@dataclass(frozen=True, slots=True)
class AdviceInputs:
    """Everything the advice for one morning depends on besides the model and the plan.

    The controllers' memories are folded into ``memory``: the running integral through the
    morning before ``estimate.day`` (see :func:`memory_after`), so a caller that stores the
    memory with each estimate can advise from the last two mornings alone.

    Attributes
    ----------
    estimate : StateEstimate
        The advised morning's estimate.
    previous_output : float or None
        The controlled output the morning before (None when there is none).
    memory : float
        The controller memory through the morning before.
    last_weighed : int or None
        The latest weighed morning on or before the advised one.
    previous_inputs : tuple of float
        (EI, delta) that drove the day before.
    previous_advice : tuple of float or None
        (EI, delta) advised for the day before, if any: the allocation controllers' daily rails
        and change penalty start from it (a subject who under-logs is not walked down to the
        floor by his own logs); else from ``previous_inputs``.
    last_logged : int or None
        The latest day with any log or measurement before the advised morning (None: the
        morning before it, as when advice follows the latest log).
    """

    estimate: StateEstimate
    previous_output: float | None
    memory: float
    last_weighed: int | None
    previous_inputs: tuple[float, float]
    previous_advice: tuple[float, float] | None = None
    last_logged: int | None = None


def output_of(output: Output, estimate: StateEstimate, cadence: Cadence = "daily") -> float:
    """The controlled output of one morning: the measured weight (the estimate when not
    weighed), or the estimated fat. Weekly, the body mass is the estimate's, which weighs the
    week's weigh-ins together, not the check-in morning's alone."""
    if output == "body_mass" and cadence == "weekly":
        return estimate.weight
    if output == "body_mass":
        w = estimate.measured_weight
        return w if w is not None else estimate.F + estimate.L + estimate.ECF
    return estimate.F


def memory_after(plan: PlanSpec, memory: float, day: int, y: float) -> float:
    """The controller memory through morning ``day`` from the one through the morning before.

    Switching: the INC/PI integral with conditional integration after morning ``day``'s step;
    allocation: the sum of the output errors y_k - r(k) through ``day``; TDC keeps none. Zero
    before the plan starts.
    """
    if day < plan.start_day or plan.controller == "tdc":
        return 0.0
    ref = plan.reference
    if plan.controller == "switching":
        return switching(
            memory, ref.y0, y, y - ref.y1, plan.switching_gains, plan.delta_bounds
        ).integral
    return memory + (y - ref.value(day))


def memories(
    plan: PlanSpec, estimates: Sequence[StateEstimate], memory: float = 0.0
) -> list[float]:
    """The controller memory through each of consecutive mornings, starting from ``memory``
    (the memory through the morning before the first; 0 from day 0)."""
    out = []
    for est in estimates:
        memory = memory_after(plan, memory, est.day, output_of(plan.output, est))
        out.append(memory)
    return out


def advice_inputs(
    plan: PlanSpec,
    estimates: Sequence[StateEstimate],
    applied: Mapping[int, tuple[float, float]],
    baseline_inputs: tuple[float, float],
    advised: Mapping[int, tuple[float, float]] | None = None,
) -> AdviceInputs:
    """The advice inputs for ``estimates[-1].day`` from consecutive mornings (from day 0, or at
    least from the plan's start); ``advised``: the advice issued per past day, if known."""
    if not estimates:
        raise ParameterError("estimates", "need at least one estimate")
    day = estimates[-1].day
    mem = memories(plan, estimates[:-1])
    last_weighed = max(
        (est.day for est in estimates if est.measured_weight is not None), default=None
    )
    return AdviceInputs(
        estimate=estimates[-1],
        previous_output=output_of(plan.output, estimates[-2]) if len(estimates) > 1 else None,
        memory=mem[-1] if mem else 0.0,
        last_weighed=last_weighed,
        previous_inputs=applied.get(day - 1, baseline_inputs),
        previous_advice=None if advised is None else advised.get(day - 1),
    )


def advise(
    model: ControlModel,
    plan: PlanSpec,
    estimates: Sequence[StateEstimate],
    applied: Mapping[int, tuple[float, float]],
    allocator: Allocator | None,
    advised: Mapping[int, tuple[float, float]] | None = None,
) -> Advice:
    """Advice for the day of the last estimate, ``estimates[-1].day`` (its morning is predicted).

    Parameters
    ----------
    model : ControlModel
        The subject's control model.
    plan : PlanSpec
        The plan in force.
    estimates : sequence of StateEstimate
        Consecutive mornings from day 0 (or at least from the plan's start) to the advised day.
    applied : mapping day -> (EI, delta)
        The inputs that drove each past day (logged, else assumed).
    allocator : Allocator or None
        Needed for the allocation controllers.
    advised : mapping day -> (EI, delta), optional
        The advice issued for past days (see :attr:`AdviceInputs.previous_advice`).
    """
    base = model.baseline
    inputs = advice_inputs(plan, estimates, applied, (base.EI, base.delta), advised)
    return advise_from(model, plan, inputs, allocator)


def advise_from(
    model: ControlModel, plan: PlanSpec, inputs: AdviceInputs, allocator: Allocator | None
) -> Advice:
    """Advice for the morning of ``inputs.estimate`` from its :class:`AdviceInputs`."""
    est = inputs.estimate
    day = est.day
    weekly = plan.cadence == "weekly"
    y = output_of(plan.output, est, plan.cadence)
    base = model.baseline
    prev_ei, prev_delta = inputs.previous_inputs
    ref = plan.reference
    yd = ref.value(day) if plan.controller != "switching" else ref.y1
    e = y - yd
    last_weighed = inputs.last_weighed
    gap = None if inputs.last_logged is None else day - inputs.last_logged - 1
    if gap is not None and gap > plan.rails.stale_log_days:
        # nothing logged for longer than a gap: what the subject was last told is held
        held_ei, held_delta = inputs.previous_advice or inputs.previous_inputs
        return _held(day, held_ei, held_delta, est, yd, y, plan, "stale")
    stale = last_weighed is None or day - last_weighed > plan.rails.stale_weight_days
    if stale or day < plan.start_day:
        return _held(day, prev_ei, prev_delta, est, yd, y, plan, "insufficient_data")

    delta_box = DeltaBounds(*_railed(plan.delta_bounds.lower, plan.delta_bounds.upper,
                                     prev_delta, plan.rails.max_delta_step))  # fmt: skip
    if plan.controller in ("tdc", "switching"):
        if plan.controller == "tdc":
            y_prev = inputs.previous_output
            slope_prev = y - y_prev if y_prev is not None else 0.0
            raw = tdc(prev_delta, ref.slope(day), slope_prev, e, plan.tdc_gains)
        else:
            raw = switching(
                inputs.memory, ref.y0, y, e, plan.switching_gains, plan.delta_bounds
            ).delta
        delta, clipped = delta_box.clip(raw)
        bounds = _active_delta(delta, delta_box) if clipped else ()
        status: Status = "saturated" if clipped else "ok"
        weight = est.measured_weight or est.weight
        ei = _clamp(base.EI, plan.ei_min, plan.ei_max)  # these laws hold the habitual intake
        if ei < plan.rails.clinical_floor:
            ei = plan.rails.clinical_floor
            bounds = (*bounds, "clinical_floor")
        box = (ei, ei, delta_box.lower, delta_box.upper)
        return Advice(day, ei, delta, delta * weight, yd, y, plan.controller, status,
                      bounds, 0.0, box)  # fmt: skip

    if allocator is None:
        raise ParameterError("allocator", "the allocation controllers need an allocator")
    if inputs.previous_advice is not None:
        prev_ei, prev_delta = inputs.previous_advice
        delta_box = DeltaBounds(*_railed(plan.delta_bounds.lower, plan.delta_bounds.upper,
                                         prev_delta, plan.rails.max_delta_step))  # fmt: skip
        band = plan.maintenance_band
        if weekly and abs(ref.y1 - yd) <= band and abs(e) <= band:
            # on a maintenance reference and inside its band: last week's targets stand
            return _held(day, prev_ei, prev_delta, est, yd, y, plan, "ok")
    y_bm = est.measured_weight if est.measured_weight is not None else est.weight
    if weekly:
        y_bm = est.weight
    # weekly, the feedback answers the error of the check-in, not the sum of the past ones:
    # a missed week is not made up (no catch-up)
    integral = 0.0 if weekly else memory_after(plan, inputs.memory, day, y)
    mode: Literal["fl", "smc"] = "fl" if plan.controller == "allocation_fl" else "smc"
    A, b = allocation_demand(model, plan.output, est.x, y_bm, ref.slope(day), e, mode,
                             plan.allocation_gains, integral)  # fmt: skip
    floor, limit = _loss_floor(model, plan, est, y_bm)
    # The plan's floor that day and the clinical floor; the daily rails only inside them.
    ei_floor = max(plan_floor(plan, day), plan.rails.clinical_floor)
    ei_lo, ei_hi = _railed(ei_floor, max(plan.ei_max, ei_floor), prev_ei, plan.rails.max_ei_step)
    limits = AllocationLimits(ei_min=ei_lo, ei_max=ei_hi, delta_min=delta_box.lower,
                              delta_max=delta_box.upper)  # fmt: skip
    smoothing = None
    if plan.change_weights is not None:
        tracking = weekly_tracking(plan.tracking) if weekly else plan.tracking
        smoothing = Smoothing((prev_ei, prev_delta), plan.change_weights, tracking)
    res = allocator.solve(A, b, (base.EI, 0.0), limits, smoothing, floor)
    bounds = res.active_bounds
    if "ei_min" in bounds and ei_floor > plan_floor(plan, day) and ei_lo == ei_floor:
        bounds = (*bounds, "clinical_floor")
    limited = (limit,) if res.floor_active else ()
    return Advice(
        day=day,
        energy_intake=res.energy_intake,
        delta=res.delta,
        physical_activity=res.delta * y_bm,
        reference=yd,
        output=y,
        controller=plan.controller,
        status=res.status,
        active_bounds=(*bounds, *limited),
        residual_slope=res.residual,
        limits=(ei_lo, ei_hi, delta_box.lower, delta_box.upper),
    )


def _clamp(value: float, lower: float, upper: float) -> float:
    return min(upper, max(lower, value))


def _railed(low: float, high: float, previous: float, step: float) -> tuple[float, float]:
    """The bounds ``[low, high]`` narrowed to ``previous +- step``; when the rail lies wholly
    outside them (yesterday far out of the plan's range), the nearest bound alone: a rail never
    pushes the advice out of the plan's bounds."""
    lo, hi = max(low, previous - step), min(high, previous + step)
    if lo <= hi:
        return lo, hi
    edge = low if previous + step < low else high
    return edge, edge


WEEK_DAYS = 7.0
"""The weekly loss cap holds the mean slope of body mass over this many days."""


def _loss_floor(
    model: ControlModel, plan: PlanSpec, est: StateEstimate, y_bm: float
) -> tuple[SlopeFloor, str]:
    """The safety limit on the advice's loss of body mass, with its name: the mean slope over
    the next week under the advised input (:meth:`ControlModel.mean_slope`) no faster than
    ``max_weekly_loss * BM / 7``, and no loss at all when the model's lean share of a loss
    exceeds the plan's goal.

    A week, not the slope of the next morning: the model's ECF answers a change of intake within
    a day, so its first day's slope is many times its week's (with a 300 kcal cut, 0.17 kg/day
    of water against 0.02 of fat) and a cap on it would forbid every cut. The lean share of a
    loss, ``g_L / (g_F + g_L)`` for intake, depends on the fat mass only (Forbes), so a goal it
    exceeds can only be kept by not losing. The allocator holds the advice to the floor as a
    half-plane, not by raising the demand, so a noisy demand is averaged by the change penalty
    before the floor acts (decision 0022)."""
    d, G = model.mean_slope(est.x, y_bm, WEEK_DAYS)
    row = G.sum(axis=0)
    floor, limit = -plan.rails.max_weekly_loss * y_bm / WEEK_DAYS, "max_weekly_loss"
    g = model.g(est.x, y_bm)
    goal = plan.max_lean_fraction_of_loss
    if goal is not None and float(g[1, 0] / (g[0, 0] + g[1, 0])) > goal:
        floor, limit = 0.0, "max_lean_fraction_of_loss"
    return SlopeFloor((float(row[0]), float(row[1])), floor - float(d.sum())), limit


def plan_floor(plan: PlanSpec, day: int) -> float:
    """The plan's intake floor on ``day`` (kcal/day): from EI max on the plan's first day down
    to EI min with the plan's time constant (:func:`ei_lower_bound`)."""
    t_plan = max(0.0, float(day - plan.start_day))
    return ei_lower_bound(t_plan, plan.ei_max, plan.ei_max - plan.ei_min, plan.ei_rho2,
                          plan.ei_tau)  # fmt: skip


def _active_delta(delta: float, box: DeltaBounds) -> tuple[str, ...]:
    return ("delta_min",) if delta <= box.lower else ("delta_max",)


def _held(
    day: int,
    ei: float,
    delta: float,
    est: StateEstimate,
    yd: float,
    y: float,
    plan: PlanSpec,
    status: Status,
) -> Advice:
    """Yesterday's inputs held, inside the plan's bounds and above the clinical floor."""
    weight = est.measured_weight or est.weight
    floor = max(plan.ei_min, plan.rails.clinical_floor)
    ei = min(max(ei, floor), max(plan.ei_max, floor))
    delta = min(max(delta, plan.delta_bounds.lower), plan.delta_bounds.upper)
    held = (ei, ei, delta, delta)
    return Advice(day, ei, delta, delta * weight, yd, y, plan.controller, status, (), 0.0, held)


def project(
    model: ControlModel,
    plant: DayPlant[S],
    plan: PlanSpec,
    history: Sequence[StateEstimate],
    applied: Mapping[int, tuple[float, float]],
    days: int,
    allocator: Allocator | None,
) -> tuple[list[StateEstimate], list[Advice]]:
    """Forecast ``days`` days ahead under the plan's controller, without disturbances.

    The subject is assumed to follow every recommendation, to weigh in each morning, and the
    estimate to be exact (the forecast is of the plan, not of the observer): ``plant`` starts
    at the last history morning's compartments and the controllers see its compartments each
    morning. Returns the projected mornings (the last history morning first) and the advice
    of each projected day.
    """
    if days < 1:
        raise ParameterError("days", f"must be >= 1, got {days!r}")
    estimates = list(history)
    inputs = dict(applied)
    advice: list[Advice] = []
    start = estimates[-1]
    states = [replace(start, measured_weight=start.weight)]
    estimates[-1] = states[0]
    body = plant.state_of(start.x)
    for _ in range(days):
        a = advise(model, plan, estimates, inputs, allocator)
        advice.append(a)
        inputs[a.day] = (a.energy_intake, a.delta)
        body = plant.step_day(body, a.energy_intake, a.delta)
        x = plant.compartments(body)
        check_physical(x, a.day + 1)
        nxt = StateEstimate(
            day=a.day + 1, F=x[0], L=x[1], ECF=x[2], measured_weight=x[0] + x[1] + x[2],
            q=0.0, days_since_measurement=None, inputs_assumed=True, weight_residual=0.0,
        )  # fmt: skip
        estimates.append(nxt)
        states.append(nxt)
    return states, advice
