"""Closed-loop daily simulation: plant, observer and controller with seeded disturbances.

Each day k: the plant's morning state x_k is weighed (y_k, with noise where the scenario has
it); on DXA days the fat mass is measured; the observer moves its estimate from morning k-1 to k
with the commanded inputs of day k-1; the controller computes day k's command from the output (the
measured weight, or the estimated fat mass); the plant moves to morning k+1 under the command with
the disturbances applied. Disturbances hit the plant only: controllers and observer see their own
commands, while the plant, its fluid term included (carbohydrate held at its share of what was
eaten), is driven by what the subject actually ate. ``rand`` is uniform on [0, 1), drawn from
the passed Generator.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from app.core import mismatch
from app.core.allocation import AllocationLimits, Allocator, ei_lower_bound, solve_closed_form
from app.core.control import (
    AllocationGains,
    DeltaBounds,
    SwitchingGains,
    TDCGains,
    allocation_demand,
    switching,
    tdc,
)
from app.core.hall_plant import HallPlant, HallSubject
from app.core.model import ControlModel, FloatArray, Plant, State
from app.core.observer import Measurement, observer_day
from app.core.parameters import Baseline, ModelParameters, ObserverGains
from app.core.trajectory import CubicReference
from app.core.vocabulary import Controller, Output

PlantName = Literal["paper", "hall"]


@dataclass(frozen=True, slots=True)
class ScenarioConfig:
    """Everything one closed-loop run needs. Defaults are the paper's body-mass TDC scenario."""

    controller: Controller = "tdc"
    output: Output = "body_mass"
    horizon_days: int = 500
    duration_days: int = 600
    y0: float = 100.0
    s0: float = -0.05
    y1: float = 70.0
    s1: float = 0.0
    x0: State = (30.0, 45.0, 25.0)
    x_hat0: State = (31.0, 44.0, 26.0)
    ei_bar: float = 3492.0
    delta_bar: float = 0.0
    dxa_period_days: int | None = 90
    disturbance: bool = True
    delta_bounds: DeltaBounds | None = None
    fat_fit_range: tuple[float, float] = (10.0, 35.0)
    params: ModelParameters = field(default_factory=ModelParameters)
    observer_gains: ObserverGains = field(default_factory=ObserverGains)
    tdc_gains: TDCGains = field(default_factory=TDCGains)
    switching_gains: SwitchingGains = field(default_factory=SwitchingGains)
    allocation_gains: AllocationGains = field(default_factory=AllocationGains)
    allocation_weights: tuple[float, float] = (0.2, 1000.0)
    ei_rho: tuple[float, float, float] = (500.0, 1.0, 5.0)
    plant: PlantName = "paper"
    hall_subject: HallSubject = field(default_factory=HallSubject)
    # None is the paper's allocation law; gains add the model-mismatch state (app.core.mismatch).
    mismatch_gains: mismatch.MismatchGains | None = None

    @property
    def allocation(self) -> bool:
        """True for the allocation controllers (EI and delta both commanded)."""
        return self.controller.startswith("allocation")


@dataclass(frozen=True, slots=True)
class SimulationResult:
    """Daily records of one run; arrays have one entry per day 0..duration-1."""

    config: ScenarioConfig
    seed: int | None
    reference: FloatArray
    output: FloatArray
    x: FloatArray  # (N, 3) true state each morning
    x_hat: FloatArray  # (N, 3) estimate each morning
    energy_intake: FloatArray  # commanded EI
    delta: FloatArray  # commanded delta
    status: list[str]
    qp_error: FloatArray  # (N, 2) |cvxpy - closed form| for EI and delta (NaN if not allocation)

    @property
    def error(self) -> FloatArray:
        """True output minus reference (kg)."""
        return self.output - self.reference


def run(
    config: ScenarioConfig,
    rng: np.random.Generator | None,
    allocator: Allocator | None = None,
    on_day: Callable[[int], None] | None = None,
) -> SimulationResult:
    """Simulate ``config.duration_days`` days. ``rng`` None means no disturbance and no noise."""
    cfg = config if rng is not None else replace(config, disturbance=False)
    disturb = cfg.disturbance and rng is not None
    baseline = Baseline(*cfg.x0, EI=cfg.ei_bar, delta=cfg.delta_bar)
    plant = Plant(cfg.params, baseline)
    # The simulated person: the paper's model, or Hall's seen in the paper's compartments.
    hall_plant = (
        HallPlant.for_scenario(cfg.hall_subject, cfg.x0, cfg.ei_bar, cfg.delta_bar)
        if cfg.plant == "hall"
        else None
    )
    model = ControlModel.fitted(cfg.params, baseline, *cfg.fat_fit_range)
    ref = CubicReference(cfg.y0, cfg.s0, cfg.y1, cfg.s1, float(cfg.horizon_days))
    if cfg.allocation and allocator is None:
        allocator = Allocator(cfg.allocation_weights)
    N = cfg.duration_days
    rec_x = np.empty((N, 3))
    rec_xh = np.empty((N, 3))
    rec_ref = np.empty(N)
    rec_out = np.empty(N)
    rec_ei = np.empty(N)
    rec_delta = np.empty(N)
    qp_err = np.full((N, 2), np.nan)
    status: list[str] = []

    def rand() -> float:
        return float(rng.random()) if disturb and rng is not None else 0.0

    x, xh = cfg.x0, cfg.x_hat0
    xs = hall_plant.initial if hall_plant is not None else None
    if hall_plant is not None and xs is not None:
        x = hall_plant.compartments(xs)
    y_prev: float | None = None
    u_prev = (cfg.ei_bar, cfg.delta_bar)
    meas: Measurement | None = None
    integral = 0.0
    bias = 0.0  # model-mismatch slope (kg/day); stays 0 without mismatch_gains
    out_prev: float | None = None
    for k in range(N):
        noise = 0.1 * rand() if cfg.allocation else 0.0
        y = x[0] + x[1] + x[2] + noise
        if k > 0 and cfg.mismatch_gains is not None and y_prev is not None:
            predicted = mismatch.predicted_slope(
                model, xh, y_prev, u_prev[0], u_prev[1], u_prev[0] / cfg.ei_bar
            )
            bias = mismatch.update(bias, y - y_prev, predicted, cfg.mismatch_gains)
        if k > 0:
            xh = observer_day(
                model, cfg.observer_gains, xh, k - 1, u_prev[0], u_prev[1],
                u_prev[0] / cfg.ei_bar, y_prev, y, meas,
            )  # fmt: skip
        if cfg.dxa_period_days and k > 0 and k % cfg.dxa_period_days == 0:
            meas = Measurement(day=k, F=x[0])
        out = y if cfg.output == "body_mass" else xh[0]
        true_out = x[0] + x[1] + x[2] if cfg.output == "body_mass" else x[0]
        yd, yd_slope = ref.value(k), ref.slope(k)
        if cfg.controller == "switching":
            yd, yd_slope = cfg.y1, 0.0
        e = out - yd
        st = "ok"
        EI, delta = cfg.ei_bar, u_prev[1]
        if cfg.controller == "tdc":
            slope_prev = 0.0 if out_prev is None else out - out_prev
            delta = tdc(u_prev[1], yd_slope, slope_prev, e, cfg.tdc_gains)
            if cfg.delta_bounds is not None:
                delta, clipped = cfg.delta_bounds.clip(delta)
                st = "saturated" if clipped else "ok"
        elif cfg.controller == "switching":
            step = switching(integral, cfg.y0, out, e, cfg.switching_gains, cfg.delta_bounds)
            delta, integral = step.delta, step.integral
            st = "saturated" if step.clipped else "ok"
        else:
            assert allocator is not None
            integral += e
            mode: Literal["fl", "smc"] = "fl" if cfg.controller == "allocation_fl" else "smc"
            A, b = allocation_demand(
                model, cfg.output, xh, y, yd_slope, e, mode, cfg.allocation_gains, integral,
                mismatch.output_bias(model, cfg.output, xh, y, bias),
            )  # fmt: skip
            db = cfg.delta_bounds or DeltaBounds(0.0, 30.0)
            limits = AllocationLimits(
                ei_min=ei_lower_bound(k, cfg.ei_bar, *cfg.ei_rho),
                ei_max=cfg.ei_bar,
                delta_min=db.lower,
                delta_max=db.upper,
            )
            u_bar = (cfg.ei_bar, 0.0)
            res = allocator.solve(A, b, u_bar, limits)
            oracle = solve_closed_form(A, b, u_bar, limits, cfg.allocation_weights)
            qp_err[k] = (
                abs(res.energy_intake - oracle.energy_intake),
                abs(res.delta - oracle.delta),
            )
            EI, delta, st = res.energy_intake, res.delta, res.status
        rec_x[k], rec_xh[k] = x, xh
        rec_ref[k], rec_out[k] = yd, true_out
        rec_ei[k], rec_delta[k] = EI, delta
        status.append(st)
        # Disturbed inputs reach the plant only.
        if cfg.allocation:
            ei_true = EI * (1.0 + 0.01 * rand())
            delta_true = delta * (1.0 - 0.1 * rand())
            r_scale = 1.0 + 0.5 * rand()
        else:
            ei_true = cfg.ei_bar * (1.0 + 0.02 * rand())
            delta_true = delta * (1.0 - 0.2 * rand())
            r_scale = 1.0
        if hall_plant is not None and xs is not None:
            xs = hall_plant.step_day(xs, ei_true, delta_true, r_scale)
            x = hall_plant.compartments(xs)
        else:
            day_plant = plant if r_scale == 1.0 else replace(plant, r_scale=r_scale)
            x = day_plant.step_day(x, ei_true, delta_true, ci_ratio=ei_true / cfg.ei_bar)
        u_prev = (EI, delta)
        y_prev, out_prev = y, out
        if on_day is not None:
            on_day(k)
    return SimulationResult(
        config=cfg,
        seed=None,
        reference=rec_ref,
        output=rec_out,
        x=rec_x,
        x_hat=rec_xh,
        energy_intake=rec_ei,
        delta=rec_delta,
        status=status,
        qp_error=qp_err,
    )


def metrics(result: SimulationResult, settle_day: int = 30) -> dict[str, object]:
    """Per-run figures of the ``metrics.json`` contract (tracking over days >= ``settle_day``)."""
    err = result.error[settle_day:]
    est_err = result.x_hat - result.x
    peak = int(np.argmax(result.delta))
    finite_qp = result.qp_error[~np.isnan(result.qp_error[:, 0])]
    out: dict[str, object] = {
        "seed": result.seed,
        "tracking": {
            "rms_kg": _rms(err),
            "max_abs_kg": float(np.max(np.abs(err))) if err.size else math.nan,
            "final_kg": float(result.error[-1]),
        },
        "observer": {
            "rms_fat_kg": _rms(est_err[:, 0]),
            "rms_lean_kg": _rms(est_err[:, 1]),
            "rms_ecf_kg": _rms(est_err[:, 2]),
        },
        "delta": {
            "min": float(np.min(result.delta)),
            "max": float(np.max(result.delta)),
            "peak_day": peak,
        },
        "energy_intake_kcal": {
            "min": float(np.min(result.energy_intake)),
            "max": float(np.max(result.energy_intake)),
        },
        # Counted over the same window as tracking; the settling days are reported beside it
        # (the initial 1 kg ECF estimate error makes the first allocation days infeasible).
        "saturated_days": sum(1 for s in result.status[settle_day:] if s == "saturated"),
        "saturated_days_settling": sum(1 for s in result.status[:settle_day] if s == "saturated"),
    }
    if finite_qp.size:
        out["qp_vs_closed_form"] = {
            "max_energy_intake_kcal": float(np.max(finite_qp[:, 0])),
            "max_delta": float(np.max(finite_qp[:, 1])),
        }
    return out


def _rms(v: FloatArray) -> float:
    return float(np.sqrt(np.mean(np.square(v)))) if v.size else math.nan
