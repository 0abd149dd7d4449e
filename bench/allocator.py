"""Allocation QP: the production allocator against cvxpy's own re-solve, a per-call rebuild,
the closed form and SLSQP, on 1,000 random instances.

    python bench/allocator.py [--instances 1000] [--rounds 3] [--profile]

Every method solves the same instances (slope rows ``C g`` of random states, demanded slopes of
which about 40% the bounds cannot deliver, EI bounds from random plan days); the answers are
compared with the closed form. Writes ``bench/results/allocator.json``. Targets: production
<= 0.3x the rebuild; stretch <= 50 us a solve with Clarabel on cvxpy's compiled data.

``production`` is ``Allocator.solve`` as shipped: cvxpy compiles both problems once, and each
solve runs Clarabel directly on that compiled data (``allocation._CompiledClarabel``: the
parameter-to-data map read off once, ``DefaultSolver.update`` + ``solve`` per call).
``cvxpy_resolve`` is the same allocator with that path switched off, i.e. ``problem.solve`` on
the compiled DPP problem (what production did before). ``clarabel_only`` times the Clarabel
update + solve alone on one instance, the floor of the stretch goal.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import cvxpy as cp
import numpy as np
from common import PARAMS, table, write_json
from scipy.optimize import minimize

from app.core import allocation as al
from app.core.model import ControlModel
from app.core.parameters import Baseline

TARGET_RATIO = 0.3
STRETCH_US = 50.0


@dataclass(frozen=True)
class Instance:
    A: np.ndarray
    b: float
    u_bar: np.ndarray
    limits: al.AllocationLimits


def instances(n: int, seed: int = 0) -> list[Instance]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        ei_bar = 2500.0 + 1000.0 * rng.random()
        delta_bar = 0.0 if rng.random() < 0.5 else 4.0 * rng.random()
        F, L = 12.0 + 28.0 * rng.random(), 40.0 + 15.0 * rng.random()
        E = 0.5 * L + 3.0 * rng.random()
        base = Baseline(F=F, L=L, ECF=E, EI=ei_bar, delta=delta_bar)
        model = ControlModel.fitted(PARAMS, base, 0.5 * F, 1.2 * F)
        y = F + L + E + 0.3 * rng.standard_normal()
        A = model.g((F, L, E), y).sum(axis=0)  # C g with C = [1 1 1]
        t = 60.0 * rng.random()
        ei_min = al.ei_lower_bound(t, ei_bar) if rng.random() < 0.9 else ei_bar  # day 0: no room
        limits = al.AllocationLimits(ei_min, ei_bar, 0.0, 20.0)
        target = np.array([ei_min - 250.0 * rng.random(), 26.0 * rng.random()])
        out.append(Instance(A, float(A @ target), np.array([ei_bar, delta_bar]), limits))
    return out


# -- the comparison methods ------------------------------------------------------------------


def rebuilt(inst: Instance, tol: float = 1e-10) -> al.AllocationResult:
    """The production formulation rebuilt as a fresh cvxpy problem (constants) on every call."""
    opts = {"tol_gap_abs": tol, "tol_gap_rel": tol, "tol_feas": tol}
    pre = al._prepare(inst.A, inst.b, inst.u_bar, inst.limits, np.sqrt(al.DEFAULT_WEIGHTS))
    if pre.degenerate:
        return al._degenerate_result(pre)
    mid, half = 0.5 * (pre.z_lower + pre.z_upper), 0.5 * (pre.z_upper - pre.z_lower)

    def solve(rhs: float, soft: bool) -> np.ndarray:
        z, v = cp.Variable(2), cp.Variable(2)
        box = [z - cp.multiply(half, v) == mid, v >= -1.0, v <= 1.0]
        distance = 0.5 * cp.sum_squares(z)
        if soft:
            s = cp.Variable()
            scale = 1.0 / (1.0 + al.DEFAULT_PENALTY * pre.min_residual)
            cost = scale * (distance + 0.5 * al.DEFAULT_PENALTY * cp.square(s))
            prob = cp.Problem(cp.Minimize(cost), [pre.row @ z - s == rhs, *box])
        else:
            prob = cp.Problem(cp.Minimize(distance), [pre.row @ z == rhs, *box])
        prob.solve(solver=cp.CLARABEL, **opts)
        return np.asarray(z.value)

    if al._reachable(pre):
        return al._result(pre, pre.to_u(solve(pre.rhs, False)), "ok", "optimal")
    z = solve(pre.rhs, True)
    lo, hi = pre.reach
    z = solve(min(max(float(pre.row @ z), lo), hi), False)  # the production polish
    return al._result(pre, pre.to_u(z), "saturated", "optimal")


def slsqp(inst: Instance) -> al.AllocationResult:
    """scipy SLSQP in the original units (the paper's fmincon analogue); soft form if it fails."""
    w = np.asarray(al.DEFAULT_WEIGHTS)
    lo, hi = inst.limits.lower, inst.limits.upper
    x0 = np.clip(inst.u_bar, lo, hi)
    bounds = list(zip(lo, hi, strict=True))

    def f(u: np.ndarray) -> float:
        d = u - inst.u_bar
        return 0.5 * float(d @ (w * d))

    def grad(u: np.ndarray) -> np.ndarray:
        return w * (u - inst.u_bar)

    eq = {"type": "eq", "fun": lambda u: inst.A @ u - inst.b, "jac": lambda u: inst.A}
    res = minimize(f, x0, jac=grad, bounds=bounds, constraints=[eq], method="SLSQP",
                   options={"ftol": 1e-12, "maxiter": 200})  # fmt: skip
    status: al.Status = "ok"
    if not res.success or abs(inst.A @ res.x - inst.b) > 1e-9:
        norm = float(inst.A @ (inst.A / w))
        pen = al.DEFAULT_PENALTY / norm

        def soft(u: np.ndarray) -> float:
            return f(u) + 0.5 * pen * float(inst.A @ u - inst.b) ** 2

        def soft_grad(u: np.ndarray) -> np.ndarray:
            return grad(u) + pen * float(inst.A @ u - inst.b) * inst.A

        res = minimize(soft, x0, jac=soft_grad, bounds=bounds, method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 500})  # fmt: skip
        status = "saturated"
    u = np.clip(res.x, lo, hi)
    pre = al._prepare(inst.A, inst.b, inst.u_bar, inst.limits, np.sqrt(w))
    return al._result(pre, u, status, "slsqp")


# -- the run ----------------------------------------------------------------------------------


def timeit_repeat(fn: object, number: int, repeat: int = 5) -> list[float]:
    import timeit

    return [t / number for t in timeit.repeat(fn, number=number, repeat=repeat)]  # type: ignore[arg-type]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=1000)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--rebuild-sample", type=int, default=300,
                    help="instances timed for the (slow) rebuild; all are solved once")  # fmt: skip
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    cases = instances(args.instances)
    allocator = al.Allocator()
    if allocator._direct is None:
        print("note: the direct Clarabel path is unavailable; production uses problem.solve")
    via_cvxpy = al.Allocator()
    via_cvxpy._direct = None  # bench-only: the allocator as it was, cvxpy's problem.solve
    closed = [al.solve_closed_form(c.A, c.b, c.u_bar, c.limits) for c in cases]
    methods = {
        "production": lambda c: allocator.solve(c.A, c.b, c.u_bar, c.limits),
        "cvxpy_resolve": lambda c: via_cvxpy.solve(c.A, c.b, c.u_bar, c.limits),
        "rebuilt": rebuilt,
        "closed_form": lambda c: al.solve_closed_form(c.A, c.b, c.u_bar, c.limits),
        "slsqp": slsqp,
    }
    answers: dict[str, list[al.AllocationResult]] = {}
    with contextlib.redirect_stdout(io.StringIO()):  # Clarabel may print on odd instances
        for name, fn in methods.items():
            answers[name] = [fn(c) for c in cases]
    per_call: dict[str, list[float]] = {name: [] for name in methods}
    cpu_call: dict[str, list[float]] = {name: [] for name in methods}
    for _ in range(args.rounds):  # interleaved rounds; the rebuild on a sample (it is slow)
        for name, fn in methods.items():
            sample = cases[: args.rebuild_sample] if name == "rebuilt" else cases
            c0, t0 = time.process_time(), time.perf_counter()
            for c in sample:
                fn(c)
            per_call[name].append((time.perf_counter() - t0) / len(sample))
            cpu_call[name].append((time.process_time() - c0) / len(sample))
    best = {name: min(v) for name, v in per_call.items()}
    saturated = sum(r.status == "saturated" for r in closed)
    rows, doc = [], {"instances": args.instances, "saturated": saturated, "methods": {}}
    for name in methods:
        res = answers[name]
        d_ei = [abs(r.energy_intake - o.energy_intake) for r, o in zip(res, closed, strict=True)]
        d_dl = [abs(r.delta - o.delta) for r, o in zip(res, closed, strict=True)]
        agree = sum(r.status == o.status for r, o in zip(res, closed, strict=True))
        ratio = best[name] / best["rebuilt"]
        rows.append((name, best[name] * 1e6, min(cpu_call[name]) * 1e6, ratio,
                     best[name] / best["production"], max(d_ei), statistics.median(d_ei),
                     max(d_dl), f"{agree}/{len(cases)}"))  # fmt: skip
        doc["methods"][name] = {
            "best_us": best[name] * 1e6,
            "per_round_us": [t * 1e6 for t in per_call[name]],
            "cpu_best_us": min(cpu_call[name]) * 1e6,
            "ratio_to_rebuilt": ratio,
            "ratio_to_production": best[name] / best["production"],
            "max_abs_ei_diff_kcal": max(d_ei),
            "median_abs_ei_diff_kcal": statistics.median(d_ei),
            "max_abs_delta_diff": max(d_dl),
            "status_agrees": agree,
        }
    print(
        f"{args.instances} instances, {saturated} saturated (closed form); answers vs closed form"
    )
    print(table(["method", "us/solve", "cpu us", "x rebuilt", "x production", "max |dEI| kcal",
                 "median |dEI|", "max |d delta|", "status agrees"], rows))  # fmt: skip
    # per-instance medians by outcome (a saturated day is three Clarabel solves, not one)
    split = {}
    for outcome in ("ok", "saturated"):
        subset = [c for c, r in zip(cases, closed, strict=True) if r.status == outcome]
        times = []
        for c in subset:
            t0 = time.perf_counter()
            allocator.solve(c.A, c.b, c.u_bar, c.limits)
            times.append(time.perf_counter() - t0)
        split[outcome] = statistics.median(times) * 1e6 if times else math.nan
    c = cases[0]
    allocator.solve(c.A, c.b, c.u_bar, c.limits)  # leaves that instance's parameter values
    floor = math.nan
    if allocator._direct is not None:
        hard = allocator._direct[id(allocator.problems[0])]
        values = allocator._values
        floor = min(timeit_repeat(lambda: hard.solve(values), 200)) * 1e6
    prod_ratio = best["production"] / best["rebuilt"]
    doc["targets"] = {
        "production_over_rebuilt": prod_ratio,
        "meets_ratio": prod_ratio <= TARGET_RATIO,
        "production_over_cvxpy_resolve": best["production"] / best["cvxpy_resolve"],
        "production_median_us": split,
        "clarabel_only_us": floor,
        "meets_stretch": split["ok"] <= STRETCH_US,
    }
    print(
        f"production / rebuilt = {prod_ratio:.3f} (target <= {TARGET_RATIO}); production / "
        f"cvxpy re-solve = {best['production'] / best['cvxpy_resolve']:.3f}"
    )
    print(f"production median per solve: {split['ok']:.0f} us on a feasible day, "
          f"{split['saturated']:.0f} us on a saturated one (stretch <= {STRETCH_US:.0f} us); "
          f"Clarabel update + solve alone: {floor:.0f} us")  # fmt: skip
    path = write_json("allocator", doc)
    print(f"wrote {path}")
    if args.profile:
        from pyinstrument import Profiler

        for name in ("production", "cvxpy_resolve"):
            prof = Profiler(interval=0.00005)
            with prof:
                for c in cases:
                    methods[name](c)
            print(f"--- {name}")
            print(prof.output_text(unicode=False, color=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
