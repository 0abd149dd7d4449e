"""The model-mismatch state of the allocation controllers."""

from __future__ import annotations

from dataclasses import replace

import pytest

from app.core import mismatch
from app.core.errors import ParameterError
from app.core.mismatch import MismatchGains
from app.core.model import ControlModel
from app.core.parameters import Baseline, ModelParameters
from app.core.scenarios import configure
from app.core.simulation import run


def _model() -> ControlModel:
    return ControlModel.fitted(ModelParameters(), Baseline(30.0, 45.0, 25.0, EI=3500.0), 10, 35)


def test_filter_converges_to_a_constant_residual() -> None:
    gains, bias = MismatchGains(rate=0.1), 0.0
    for _ in range(200):
        bias = mismatch.update(bias, measured_slope=-0.08, predicted=-0.05, gains=gains)
    # The model misses -0.03 kg/day of the measured slope: the bias settles there.
    assert bias == pytest.approx(-0.03, abs=1e-9)


def test_prediction_at_the_baseline_is_balance() -> None:
    model = _model()
    assert mismatch.predicted_slope(model, (30.0, 45.0, 25.0), 100.0, 3500.0, 0.0, 1.0) == (
        pytest.approx(0.0, abs=1e-12)
    )


def test_fat_output_takes_the_fat_share_of_the_bias() -> None:
    model = _model()
    share = mismatch.output_bias(model, "fat_mass", (30.0, 45.0, 25.0), 100.0, -0.1) / -0.1
    assert 0.5 < share < 1.0
    assert mismatch.output_bias(model, "body_mass", (30.0, 45.0, 25.0), 100.0, -0.1) == -0.1


def test_rate_must_be_a_share_of_a_day() -> None:
    with pytest.raises(ParameterError, match="rate"):
        MismatchGains(rate=0.0)


def test_mismatch_state_removes_the_hall_plant_lag_of_the_sliding_mode() -> None:
    # Without disturbances the paper's SMC falls behind the reference on Hall's physiology
    # (baseline activity costs less as weight falls; the paper's model keeps it in K).
    cfg = replace(configure("allocation-smc", 365, disturbance=False), plant="hall")
    plain = run(cfg, None)
    held = run(replace(cfg, mismatch_gains=MismatchGains()), None)
    late = slice(300, None)
    assert abs(held.error[late]).max() < 0.5 * abs(plain.error[late]).max()
    assert abs(held.error[-1]) < 0.05
