"""Baseline equations against published worked values and the Hall planners' frozen outputs."""

import json
from pathlib import Path

import pytest

from app.core import anthropometry
from app.core.errors import ParameterError

PARITY = Path(__file__).parent / "data" / "hall_parity"


def _day0(name: str) -> tuple[float, float]:
    doc = json.loads((PARITY / f"{name}.json").read_text())
    return doc["Fat_Mass"][0][0], doc["Energy_Intake"][0][0]


def test_mifflin_st_jeor_worked_value() -> None:
    # 9.99 * 76 + 625 * 1.73 - 4.92 * 36 + 5 = 759.24 + 1081.25 - 177.12 + 5
    rmr = anthropometry.rmr_mifflin("male", 36, 1.73, 76)
    assert rmr == pytest.approx(1668.37, abs=1e-9)
    # women: the same terms, -161 instead of +5
    assert anthropometry.rmr_mifflin("female", 36, 1.73, 76) == pytest.approx(rmr - 166.0)


@pytest.mark.parametrize(
    ("name", "sex", "age", "height_m", "weight_kg"),
    [
        ("adult_male_baseline", "male", 36, 1.73, 76),
        ("adult_female_baseline", "female", 30, 1.65, 65),
        ("adult_male_deficit", "male", 40, 1.8, 90),
    ],
)
def test_fat_and_intake_equal_the_planners_day_zero(
    name: str, sex: anthropometry.Sex, age: float, height_m: float, weight_kg: float
) -> None:
    # The frozen outputs (PAL 1.5, the planners' default) print day 0's fat to 1e-13 kg and
    # intake to 1e-12 kcal: the same equations and constants give them to round-off.
    fat, intake = _day0(name)
    assert anthropometry.fat_mass(sex, age, height_m, weight_kg) == pytest.approx(fat, abs=1e-9)
    got = anthropometry.steady_state_intake(sex, age, height_m, weight_kg, pal=1.5)
    assert got == pytest.approx(intake, abs=1e-9)


def test_jackson_worked_value() -> None:
    # a 36-year-old man of BMI 76 / 1.73^2 = 25.39: 0.14 * 36 + 37.31 ln 25.39 - 103.94
    assert anthropometry.body_fat_percent("male", 36, 1.73, 76) == pytest.approx(21.779, abs=1e-3)


def test_intake_scales_with_the_activity_level() -> None:
    low = anthropometry.steady_state_intake("female", 50, 1.6, 80, pal=1.2)
    high = anthropometry.steady_state_intake("female", 50, 1.6, 80, pal=2.4)
    assert high == pytest.approx(2 * low)


@pytest.mark.parametrize("pal", [1.19, 2.51])
def test_activity_level_outside_its_range_is_refused(pal: float) -> None:
    with pytest.raises(ParameterError) as info:
        anthropometry.steady_state_intake("male", 40, 1.8, 80, pal=pal)
    assert info.value.field == "physical_activity_level"


def test_fat_equation_outside_its_range_is_refused() -> None:
    # BMI 11 for a young woman: the equation gives a negative fat mass
    with pytest.raises(ParameterError) as info:
        anthropometry.fat_mass("female", 20, 1.8, 11 * 1.8**2)
    assert info.value.field == "fat_mass_kg"
