"""Units of mass and energy: exact factors, names by suffix, per-unit decimals, limits."""

from __future__ import annotations

import pytest

from app.core import units

LB = units.Units(mass="lb")
KJ = units.Units(energy="kJ")
BOTH = units.Units(mass="lb", energy="kJ")


def test_factors_are_the_exact_definitions() -> None:
    # 1 lb = 0.45359237 kg (1959), 1 kcal = 4.184 kJ (thermochemical): written out, not derived
    assert units.to_si(1.0, "mass", LB) == 0.45359237
    assert units.from_si(1.0, "energy", KJ) == 4.184
    assert units.to_si(4.184, "energy", KJ) == pytest.approx(1.0, rel=1e-15)
    assert units.from_si(0.45359237, "mass", LB) == pytest.approx(1.0, rel=1e-15)
    # a mass rate converts as a mass; SI is the identity
    assert units.from_si(-0.1, "mass_rate", LB) == pytest.approx(-0.220462262, rel=1e-9)
    assert units.from_si(3.7, "mass", units.SI) == 3.7


@pytest.mark.parametrize("value", [0.0, 20.0, 99.4, 100.0, 399.999, 1e-3])
def test_mass_round_trips_through_pounds(value: float) -> None:
    there = units.from_si(value, "mass", LB)
    assert units.to_si(there, "mass", LB) == pytest.approx(value, rel=1e-14, abs=1e-14)


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("weight_lb", ("weight_kg", "mass", LB)),
        ("residual_slope_lb_per_day", ("residual_slope_kg_per_day", "mass_rate", LB)),
        ("energy_intake_kj", ("energy_intake_kcal", "energy", KJ)),
        ("weight_kg", None),
        ("activity_delta", None),
        ("_lb", None),
    ],
)
def test_a_name_in_other_units_has_its_si_name(name: str, expected: object) -> None:
    assert units.si_name(name) == expected


def test_every_si_name_has_its_other_name() -> None:
    assert units.other_names("fat_mass_low_kg") == {"fat_mass_low_lb": LB}
    assert units.other_names("initial_slope_kg_per_day") == {"initial_slope_lb_per_day": LB}
    assert units.other_names("maintenance_sd_kcal") == {"maintenance_sd_kj": KJ}
    assert units.other_names("weight_lb") == {}
    assert units.other_names("carbohydrate_g") == {}


def test_shown_rounds_per_unit_from_the_rounded_si_figure() -> None:
    # 99.4 kg -> 219.1395... lb, 2 decimals; 3144.2 kcal -> 13155.3 kJ, whole kJ
    assert units.shown(99.4, "mass", BOTH) == 219.14
    assert units.shown(3144.2, "energy", BOTH) == 13155.0
    assert units.shown(-0.05, "mass_rate", BOTH) == -0.11
    # the SI figure is rounded first (to 1 g), so every path shows the same digits
    assert units.shown(99.40049, "mass", BOTH) == units.shown(99.4, "mass", BOTH)
    assert units.shown(-1e-9, "mass", BOTH) == 0.0
    assert str(units.shown(-1e-9, "mass", BOTH)) == "0.0"  # never -0.0


def test_limits_round_inwards_so_a_shown_limit_is_accepted() -> None:
    top = units.limit_in(400.0, "mass", LB, upper=True)
    bottom = units.limit_in(20.0, "mass", LB, upper=False)
    assert (top, bottom) == (881.84, 44.1)
    assert units.to_si(top, "mass", LB) <= 400.0
    assert units.to_si(bottom, "mass", LB) >= 20.0
    # an exact limit stays exact: 15000 kcal is 62760 kJ
    assert units.limit_in(15000.0, "energy", KJ, upper=True) == 62760.0


def test_unknown_units_are_refused() -> None:
    with pytest.raises(ValueError, match="mass unit"):
        units.Units(mass="stone")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="energy unit"):
        units.Units(energy="cal")  # type: ignore[arg-type]


def test_a_figure_sent_in_lb_or_kj_reads_back_as_sent() -> None:
    """Every 0.01 lb from 44.1 to 881.84, every whole kJ to 62760 and every 0.001 lb/day to
    2 lb/day: stored in SI, shown in SI decimals, converted back, it is what was sent."""
    for hundredths in range(4410, 88185):
        sent = hundredths / 100
        assert units.shown(units.to_si(sent, "mass", LB), "mass", LB) == sent
    for sent_kj in range(62761):
        back = units.shown(units.to_si(float(sent_kj), "energy", KJ), "energy", KJ)
        assert back == sent_kj
    for thousandths in range(-2000, 2001):
        sent = thousandths / 1000
        assert units.shown(units.to_si(sent, "mass_rate", LB), "mass_rate", LB) == sent
