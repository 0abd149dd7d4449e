"""Can a person follow the advice? The service's advice path on simulated patients who under-log.

Each patient lives 180 days: the plant (the paper's model, or Hall's with ``--plant hall``) eats
the advised intake (+-3%) and does the advised activity (-10% to 0), weighs in each morning
(scale noise sd 0.4 kg) and has a DXA every 90 days (sd 0.7 kg); the log says what was eaten
times (1 - under-reporting). The observer reads the logs (as the service does) and the advice is
the service's own (``advisor.advise_from`` with the plan's bounds, rails and allocator). Printed
per patient and pooled: mean |dEI| (kcal/day) and mean |d delta| (kcal/kg/day) between
consecutive days' advice, the share of days ``saturated``, the lowest advised intake and the
lowest plan bound, and how many days the advice left the plan's intake bounds.

    python bench/advice.py [--plant paper|hall] [--days 180] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core import advisor, vocabulary
from app.core.allocation import Allocator
from app.core.control import DeltaBounds
from app.core.hall_plant import HallPlant, HallSubject
from app.core.model import ControlModel, Plant
from app.core.observer import Measurement, StateEstimate, observer_day
from app.core.parameters import Baseline, ModelParameters, ObserverGains
from app.core.trajectory import CubicReference


@dataclass(frozen=True)
class Patient:
    name: str
    x0: tuple[float, float, float]
    ei_bar: float
    under: float  # share of the intake left out of the log
    ei_min: float
    controller: vocabulary.Controller
    loss: float  # planned loss, share of body mass over the days
    sex: str = "male"


PATIENTS = (
    Patient("paper-100kg", (30.0, 45.0, 25.0), 3500.0, 0.00, 3000.0, "allocation_fl", 0.08),
    Patient("male-95kg-u10", (32.0, 40.0, 23.0), 3000.0, 0.10, 2200.0, "allocation_fl", 0.06),
    Patient("female-85kg-u20", (36.0, 31.0, 18.0), 2400.0, 0.20, 1200.0, "allocation_smc", 0.06,
            "female"),
    Patient("female-70kg-u30", (26.0, 29.0, 15.0), 2300.0, 0.30, 1200.0, "allocation_fl", 0.05,
            "female"),
    Patient("male-120kg-u35", (48.0, 46.0, 26.0), 3600.0, 0.35, 2000.0, "allocation_smc", 0.08),
    Patient("male-80kg-u15", (18.0, 40.0, 22.0), 2800.0, 0.15, 1800.0, "allocation_fl", 0.04),
)  # fmt: skip


def live(
    p: Patient, plant_name: str, days: int, seed: int, allocator: Allocator
) -> dict[str, float]:
    rng = np.random.default_rng(seed)
    params = ModelParameters()
    base = Baseline(*p.x0, EI=p.ei_bar)
    model = ControlModel.fitted(params, base, 0.5 * base.F, 1.2 * base.F)
    bm0 = base.weight
    ref = CubicReference(bm0, -1.5 * p.loss * bm0 / days, bm0 * (1 - p.loss), 0.0, float(days))
    plan = advisor.PlanSpec(
        output="body_mass", controller=p.controller, reference=ref, ei_min=p.ei_min,
        ei_max=p.ei_bar, delta_bounds=DeltaBounds(0.0, 15.0),
    )  # fmt: skip
    if plant_name == "hall":
        hall = HallPlant.for_scenario(HallSubject(sex=p.sex), p.x0, p.ei_bar, 0.0)  # type: ignore[arg-type]
        state: object = hall.initial
        step = lambda s, ei, d: hall.step_day(s, ei, d)  # noqa: E731
        comp = hall.compartments
    else:
        paper = Plant(params, base)
        state = p.x0
        step = lambda s, ei, d: paper.step_day(s, ei, d, ci_ratio=ei / p.ei_bar)  # noqa: E731
        comp = lambda s: s  # noqa: E731
    gains = ObserverGains()
    xh = (p.x0[0] + 1.0, p.x0[1] - 1.0, p.x0[2])
    meas: Measurement | None = None
    logged = (p.ei_bar * (1 - p.under), 0.0)
    memory, y_prev = 0.0, None
    out_prev: float | None = None
    advised: tuple[float, float] | None = None
    ei_adv, d_adv, sat, outside = [], [], 0, 0
    for k in range(days):
        x = comp(state)  # type: ignore[operator]
        y = x[0] + x[1] + x[2] + 0.4 * rng.standard_normal()
        if k > 0:
            xh = observer_day(model, gains, xh, k - 1, logged[0], logged[1],
                              logged[0] / p.ei_bar, y_prev, y, meas)  # fmt: skip
        if k > 0 and k % 90 == 0:
            meas = Measurement(day=k, F=x[0] + 0.7 * rng.standard_normal())
        est = StateEstimate(k, *xh, measured_weight=y, q=0.0, days_since_measurement=None,
                            inputs_assumed=False, weight_residual=None)  # fmt: skip
        inputs = advisor.AdviceInputs(est, out_prev, memory, k, logged, advised)
        a = advisor.advise_from(model, plan, inputs, allocator)
        memory = advisor.memory_after(plan, memory, k, advisor.output_of(plan.output, est))
        advised = (a.energy_intake, a.delta)
        ei_adv.append(a.energy_intake)
        d_adv.append(a.delta)
        sat += a.status == "saturated"
        floor = advisor.plan_floor(plan, k)
        outside += not (floor - 1e-6 <= a.energy_intake <= plan.ei_max + 1e-6)
        eaten = a.energy_intake * (1.0 + 0.03 * (2 * rng.random() - 1))
        done = a.delta * (1.0 - 0.1 * rng.random())
        state = step(state, eaten, done)
        logged = (eaten * (1 - p.under), done)
        y_prev, out_prev = y, y
    ei, dl = np.asarray(ei_adv), np.asarray(d_adv)
    xf = comp(state)  # type: ignore[operator]
    return {
        "mean_abs_dEI": float(np.mean(np.abs(np.diff(ei)))),
        "mean_abs_ddelta": float(np.mean(np.abs(np.diff(dl)))),
        "saturated_fraction": sat / days,
        "min_EI": float(ei.min()),
        "plan_ei_min": p.ei_min,
        "days_outside_bounds": float(outside),
        "final_error_kg": float(sum(xf) - ref.value(days)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plant", choices=("paper", "hall"), default="paper")
    parser.add_argument("--days", type=int, default=180)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    allocator = Allocator()
    rows = {}
    for p in PATIENTS:
        runs = [live(p, args.plant, args.days, s, allocator) for s in range(args.seeds)]
        rows[p.name] = {k: float(np.mean([r[k] for r in runs])) for k in runs[0]}
        rows[p.name]["min_EI"] = min(r["min_EI"] for r in runs)
    pooled = {k: float(np.mean([r[k] for r in rows.values()])) for k in next(iter(rows.values()))}
    pooled["min_EI"] = min(r["min_EI"] for r in rows.values())
    pooled["days_outside_bounds"] = sum(r["days_outside_bounds"] for r in rows.values())
    keys = list(pooled)
    print(f"plant {args.plant}, {args.days} days, {args.seeds} seeds per patient")
    print(f"{'patient':18}" + "".join(f"{k:>20}" for k in keys))
    for name, r in {**rows, "pooled": pooled}.items():
        print(f"{name:18}" + "".join(f"{r[k]:>20.3f}" for k in keys))
    if args.json:
        args.json.write_text(json.dumps({"plant": args.plant, "patients": rows, "pooled": pooled},
                                        indent=2) + "\n")  # fmt: skip


if __name__ == "__main__":
    main()
