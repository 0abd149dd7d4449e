"""Plant, steady state, energy-balance identity, Forbes ratio, a+bF fit and control model."""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.integrate import solve_ivp

from app.core.errors import ParameterError
from app.core.model import (
    ControlModel,
    Plant,
    ScheduleEntry,
    fit_forbes_linear,
    forbes_r,
    forecast,
    steady_state_K,
)
from app.core.parameters import Baseline, ModelParameters

P = ModelParameters()
BASE = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3492.0)


def test_forbes_constant_and_ratio() -> None:
    assert P.c == pytest.approx(10.4 * 1800 / 9400)
    assert forbes_r(30.0, P) == pytest.approx(P.c / (P.c + 30.0))
    assert forbes_r(0.0, P) == 1.0


def test_baseline_is_a_steady_state() -> None:
    plant = Plant(P, BASE)
    assert pytest.approx(0.76 * 3492 - 22 * 45 - 3.2 * 30) == plant.K
    assert_allclose(plant.derivative(0.0, (30.0, 45.0, 25.0), (3492.0, 0.0, 1.0)), 0.0, atol=1e-12)
    # With baseline activity the steady state accounts for it.
    active = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3492.0, delta=5.0)
    assert steady_state_K(active, P) == pytest.approx(plant.K - 5.0 * 100.0)
    x = Plant(P, active).step_day((30.0, 45.0, 25.0), 3492.0, 5.0)
    assert_allclose(x, (30.0, 45.0, 25.0), atol=1e-12)


@pytest.mark.parametrize(("EI", "delta"), [(3000.0, 0.0), (3800.0, 4.0), (2500.0, 12.0)])
def test_energy_expenditure_identity(EI: float, delta: float) -> None:
    plant = Plant(P, BASE)
    x = (28.0, 44.0, 24.5)
    EB, _ = plant.energy_balance(x, EI, delta)
    # EE recomputed from its definition (with the eta terms) equals EI - EB to rounding.
    assert plant.energy_expenditure(x, EI, delta) == pytest.approx(EI - EB, abs=1e-9)


def test_ecf_steady_state_after_intake_cut() -> None:
    base = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3500.0)
    plant = Plant(P, base)
    traj = forecast(plant, 60, [ScheduleEntry(0, 3000.0, 0.0)])
    # (rho_w/Na)(zeta_Na (ECF0 - ECF) - zeta_ci/7) = 0 in the ECF equation alone
    assert 25.0 - traj.ECF[-1] == pytest.approx((4.0 / 3.0) * (1.0 / 7.0), rel=1e-6)


def test_rk4_day_step_matches_solve_ivp_over_1000_days() -> None:
    plant = Plant(P, BASE)
    x = (30.0, 45.0, 25.0)
    xs = [x]
    for _ in range(1000):
        x = plant.step_day(x, 3000.0, 6.0)
        xs.append(x)
    sol = solve_ivp(
        lambda t, y: plant.derivative(t, (y[0], y[1], y[2]), (3000.0, 6.0, 3000.0 / 3492.0)),
        (0.0, 1000.0),
        [30.0, 45.0, 25.0],
        rtol=1e-11,
        atol=1e-11,
        t_eval=np.arange(0.0, 1001.0),
    )
    assert_allclose(np.array(xs), sol.y.T, atol=1e-4)


def test_forecast_contract_shape_and_schedule() -> None:
    plant = Plant(P, BASE)
    traj = forecast(plant, 10, [ScheduleEntry(5, 3000.0, 0.0)])
    assert traj.F.shape == (11,)
    assert_allclose(traj.weight[:6], 100.0, atol=1e-12)  # baseline holds before day 5
    assert traj.weight[-1] < 100.0
    with pytest.raises(ParameterError, match=r"schedule\.energy_intake_kcal"):
        forecast(plant, 3, [ScheduleEntry(0, -1.0, 0.0)])


def test_linear_forbes_fit() -> None:
    a, b = fit_forbes_linear(10.0, 35.0, P)
    F = np.linspace(10.0, 35.0, 51)
    exact = 1.0 / (1.0 + F / P.c)
    assert b < 0
    # a straight line over a convex curve on 10-35 kg: within 0.03 of r at worst
    assert np.max(np.abs(a + b * F - exact)) < 0.03

    def sse(aa: float, bb: float) -> float:
        grid = np.linspace(10.0, 35.0, 201)
        return float(np.sum((aa + bb * grid - 1.0 / (1.0 + grid / P.c)) ** 2))

    # it is the least-squares optimum: any perturbation fits worse
    for da, db in [(1e-3, 0.0), (-1e-3, 0.0), (0.0, 1e-4), (0.0, -1e-4)]:
        assert sse(a + da, b + db) > sse(a, b)
    with pytest.raises(ParameterError, match="fat_range"):
        fit_forbes_linear(35.0, 10.0, P)


def test_control_model_input_matrix_matches_plant_finite_difference() -> None:
    base = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3500.0)
    cm = ControlModel.fitted(P, base, 25.0, 35.0)
    plant = Plant(P.__class__(eta_L=0.0, eta_F=0.0), base)
    x = (30.0, 45.0, 25.0)
    C = np.ones(3)
    Cg = C @ cm.g(x, 100.0)

    def ydot(EI: float, delta: float) -> float:
        return float(C @ np.array(plant.derivative(0.0, x, (EI, delta, EI / 3500.0))))

    h_ei, h_d = 1.0, 1e-3
    fd = np.array(
        [
            (ydot(3500 + h_ei, 0.0) - ydot(3500 - h_ei, 0.0)) / (2 * h_ei),
            (ydot(3500.0, h_d) - ydot(3500.0, -h_d)) / (2 * h_d),
        ]
    )
    # a+bF at F = 30 differs from the exact Forbes ratio by < 1e-3 on this narrow fit
    assert_allclose(Cg, fd, rtol=2e-2)
    # f + g u reproduces the plant's slope (no eta terms) to the same accuracy
    u = np.array([3000.0, 5.0])
    drift = cm.f(x, 100.0) + cm.g(x, 100.0) @ u
    assert_allclose(
        drift, plant.derivative(0.0, x, (3000.0, 5.0, 3000 / 3500)), rtol=2e-2, atol=1e-6
    )


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"rho_F": -1.0}, "rho_F"), ({"beta": 1.5}, "beta"), ({"gamma_L": float("nan")}, "gamma_L")],
)
def test_bad_parameters_name_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(ParameterError, match=field):
        ModelParameters(**kwargs)


def test_baseline_validation() -> None:
    with pytest.raises(ParameterError, match="EI"):
        Baseline(30.0, 45.0, 25.0, EI=0.0)
    with pytest.raises(ParameterError, match="lean_mass_kg"):
        Baseline.from_weight(100.0, 30.0, 3500.0, L=60.0, ECF=25.0)
    with pytest.raises(ParameterError, match="fat_mass_kg"):
        Baseline.from_weight(100.0, 120.0, 3500.0)
    b = Baseline.from_weight(100.0, 30.0, 3500.0)
    assert b.weight == pytest.approx(100.0)
    assert pytest.approx(25.0) == b.ECF
