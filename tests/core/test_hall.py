"""Hall's adult model against the bw package's frozen trajectories and its own closed forms."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from app.core import hall
from app.core.errors import ParameterError
from app.core.hall import HallInput, HallModel, HallState

DATA = Path(__file__).parent / "data" / "hall_parity"
CASES: dict[str, Any] = json.loads((DATA / "cases.json").read_text())
SERIES = {
    HallState.F: "Fat_Mass",
    HallState.L: "Lean_Mass",
    HallState.G: "Glycogen",
    HallState.ECF: "Extracellular_Fluid",
    HallState.AT: "Adaptive_Thermogenesis",
}


def _runs(name: str, scheme: hall.Scheme) -> list[tuple[hall.HallTrajectory, dict[str, Any], int]]:
    case, ref = CASES[name], json.loads((DATA / f"{name}.json").read_text())
    days = len(ref["Time"]) - 1
    out = []
    for i, subject in enumerate(case["subjects"]):
        model = HallModel(baseline=hall.HallBaseline.build(**subject))
        ei = model.baseline.EI + case["energy_intake_change"]
        out.append((hall.simulate(model, days, energy_intake=ei, scheme=scheme), ref, i))
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_staged_scheme_reproduces_the_package_trajectory(name: str) -> None:
    for traj, ref, i in _runs(name, "staged"):
        # The same equations, constants and stage order: only the operation order differs
        # (measured 3.5e-10 kg); 1e-7 leaves room for that and catches any equation change.
        assert_allclose(traj.weight, ref["Body_Weight"][i], rtol=0, atol=1e-7)
        for idx, key in SERIES.items():
            assert_allclose(traj[idx], ref[key][i], rtol=0, atol=1e-7, err_msg=key)


@pytest.mark.parametrize("name", sorted(CASES))
def test_classical_rk4_is_within_ten_grams_of_the_package(name: str) -> None:
    for traj, ref, i in _runs(name, "rk4"):
        # The parity target: 0.01 kg on weight, fat and lean along the whole run.
        assert np.max(np.abs(traj.weight - ref["Body_Weight"][i])) <= 0.01
        assert np.max(np.abs(traj[HallState.F] - ref["Fat_Mass"][i])) <= 0.01
        assert np.max(np.abs(traj[HallState.L] - ref["Lean_Mass"][i])) <= 0.01


def test_glycogen_flux_enters_the_balance_in_kcal() -> None:
    # Without rho_G on the glycogen flux the deficit year differs from the package by 0.03 kg;
    # the staged scheme's agreement at 1e-7 above therefore checks the unit fix. Here, directly:
    # a day's energy is conserved, EI = EE + rho_F F' + rho_L L' + rho_G G'.
    model = HallModel(baseline=hall.HallBaseline.build("male", 40, 1.80, 90))
    b, p = model.baseline, model.params
    x = (b.F - 1.0, b.L + 0.5, b.G * 0.8, b.ECF - 0.3, -20.0)
    u = HallInput(b.EI - 500.0, delta=3.0)
    dF, dL, dG, _, _ = hall.dynamics(0.0, x, u, model)
    bw = hall.weight(x, p)
    ee = (b.K + p.gamma_F * x[0] + p.gamma_L * x[1] + (b.delta + u.delta) * bw
          + p.beta_TEF * (u.EI - b.EI) + x[4] + p.eta_F * dF + p.eta_L * dL)  # fmt: skip
    assert_allclose(u.EI, ee + p.rho_F * dF + p.rho_L * dL + p.rho_G * dG, rtol=1e-12)
    assert dL / dF == pytest.approx(
        (p.C / (p.C + x[0])) / (1 - p.C / (p.C + x[0])) * p.rho_F / p.rho_L
    )


def test_baseline_is_a_steady_state() -> None:
    model = HallModel(baseline=hall.HallBaseline.build("female", 50, 1.62, 80, PAL=1.7))
    dx = hall.dynamics(0.0, model.baseline.state, HallInput(model.baseline.EI), model)
    assert_allclose(dx, 0.0, atol=1e-12)
    assert hall.weight(model.baseline.state, model.params) == pytest.approx(80.0, abs=1e-12)


def test_rk4_converges_to_the_exact_solution() -> None:
    model = HallModel(baseline=hall.HallBaseline.build("male", 40, 1.80, 90))
    u = HallInput(model.baseline.EI - 500.0, sodium_change=500.0, carb_fraction=0.3)
    sol = solve_ivp(lambda t, x: hall.dynamics(t, x, u, model), (0.0, 60.0),
                    model.baseline.state, rtol=1e-11, atol=1e-11, t_eval=[60.0])  # fmt: skip
    x = model.baseline.state
    errs = []
    for substeps in (1, 4):
        x = model.baseline.state
        for _ in range(60):
            x = hall.step_day(x, u, model, substeps=substeps, scheme="rk4")
        errs.append(np.max(np.abs(np.asarray(x[:4]) - sol.y[:4, -1])))
    # One RK4 step a day is accurate to a few grams; four sub-steps gain two orders (h^4).
    assert errs[0] < 5e-3
    assert errs[1] < errs[0] / 50


def test_fat_stays_on_the_integrated_forbes_curve() -> None:
    model = HallModel(baseline=hall.HallBaseline.build("male", 40, 1.80, 90))
    b, p = model.baseline, model.params
    traj = hall.simulate(model, 365, energy_intake=b.EI - 800.0, scheme="rk4")
    curve = b.F * np.exp((traj[HallState.L] - b.L) * p.rho_L / (p.rho_F * p.C))
    # RK4's drift off the invariant curve after a year of an 800 kcal/day cut: 2.3e-6 kg.
    assert_allclose(traj[HallState.F], curve, rtol=0, atol=1e-5)


def test_carbohydrate_cut_shifts_ecf_and_glycogen_by_their_closed_forms() -> None:
    model = HallModel(baseline=hall.HallBaseline.build("male", 40, 1.80, 100, fat_mass_kg=30))
    b, p = model.baseline, model.params
    ratio = 0.3 / b.pcarb_base  # CI / CI_b at unchanged intake and sodium
    traj = hall.simulate(model, 60, carb_fraction=0.3)
    assert traj[HallState.ECF][-1] - b.ECF == pytest.approx(
        -p.zeta_CI / p.zeta_Na * (1 - ratio), abs=1e-9
    )
    assert traj[HallState.G][-1] == pytest.approx(b.G * math.sqrt(ratio), abs=1e-9)


def test_long_run_settles_at_the_steady_state() -> None:
    model = HallModel(baseline=hall.HallBaseline.build("male", 40, 1.80, 100, fat_mass_kg=30))
    u = HallInput(model.baseline.EI - 300.0, delta=1.0)
    traj = hall.simulate(model, 6000, energy_intake=u.EI, delta=u.delta)
    assert_allclose(traj.x[-1], hall.steady_state(model, u), rtol=0, atol=2e-3)


def test_lancet_rule_of_thumb_for_an_overweight_adult() -> None:
    # About 1 kg of eventual change per 100 kJ (24 kcal) a day, half of it in about a year and
    # 95% in about three (Hall et al. 2011).
    model = HallModel(baseline=hall.HallBaseline.build("male", 40, 1.75, 90, PAL=1.6))
    b = model.baseline
    u = HallInput(b.EI - 24.0)
    change = hall.weight(hall.steady_state(model, u), model.params) - b.weight
    assert -1.2 < change < -0.8
    traj = hall.simulate(model, 2500, energy_intake=u.EI)
    half = int(np.argmax(traj.weight - b.weight <= 0.5 * change))
    most = int(np.argmax(traj.weight - b.weight <= 0.95 * change))
    assert 0.5 * 365 < half < 1.5 * 365
    assert 2.5 * 365 < most < 4 * 365


def test_pal_change_maps_to_the_same_baseline_delta() -> None:
    p = hall.HallParameters()
    low = hall.HallBaseline.build("male", 40, 1.80, 90, PAL=1.5)
    high = hall.HallBaseline.build("male", 40, 1.80, 90, PAL=1.7)
    assert low.delta + hall.delta_from_pal_change(low, 0.2, p) == pytest.approx(high.delta)


def test_partition_scale_moves_energy_to_lean() -> None:
    b = hall.HallBaseline.build("male", 40, 1.80, 100, fat_mass_kg=30)
    u = HallInput(b.EI - 500.0)
    nominal = hall.dynamics(0.0, b.state, u, HallModel(baseline=b))
    scaled = hall.dynamics(0.0, b.state, u, HallModel(baseline=b, r_scale=1.5))
    assert scaled[HallState.L] < nominal[HallState.L] < 0
    assert nominal[HallState.F] < scaled[HallState.F] < 0


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"sex": "other"}, "sex"),
        ({"height_m": 0.0}, "height_m"),
        ({"pcarb_base": 1.5}, "pcarb_base"),
        ({"fat_mass_kg": 80.0}, "fat_mass_kg"),
    ],
)
def test_impossible_baselines_are_rejected(kwargs: dict[str, Any], field: str) -> None:
    args: dict[str, Any] = {"sex": "male", "age": 40, "height_m": 1.8, "weight_kg": 90} | kwargs
    with pytest.raises(ParameterError) as err:
        hall.HallBaseline.build(**args)
    assert err.value.field == field


def test_per_day_inputs_must_cover_the_run() -> None:
    with pytest.raises(ParameterError, match="energy_intake"):
        hall.simulate(HallModel(), 10, energy_intake=[2500.0] * 9)
