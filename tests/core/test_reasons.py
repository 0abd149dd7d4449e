"""A recommendation's reasons from its facts, and the sentences made from them."""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any, get_args

import pytest
import textstat

from app.core.errors import ParameterError
from app.core.explanation import (
    BIAS_TOLD_KCAL,
    PRIORITY,
    SENTENCES,
    Units,
    explain,
    sentence,
)
from app.core.model import ControlModel
from app.core.parameters import Baseline, ModelParameters
from app.core.reasons import Facts, Reason, as_json, from_json, reasons_of
from app.core.vocabulary import REASON_CODES, STATUSES
from app.schemas.estimate import ActiveBound

LB = 0.45359237  # kg per pound, by definition
KJ = 4.184  # kJ per kcal (thermochemical calorie)
MAX_GRADE = 9.0  # about grade 8 (Flesch-Kincaid), with a grade's margin

FACTS = Facts(
    status="ok",
    active_bounds=(),
    output="body_mass",
    output_kg=92.37,
    reference_kg=91.2,
    body_mass_kg=92.37,
    energy_intake_kcal=1834.0,
    model_energy_intake_kcal=2246.0,
    intake_bias_kcal=412.0,
    activity_delta=2.5,
    physical_activity_kcal=230.9,
    limits=(1650.0, 1950.0, 1.5, 6.5),
    clinical_floor_kcal=1200.0,
    max_weekly_loss_fraction=0.01,
    max_lean_fraction_of_loss=0.25,
    expenditure_kcal=2457.0,
    residual_slope_kg_per_day=0.0,
)


def _by_code(reasons: tuple[Reason, ...]) -> dict[str, Reason]:
    codes = [r.code for r in reasons]
    assert len(codes) == len(set(codes)), codes
    return {r.code: r for r in reasons}


def _kg(value: float) -> str:
    return f"{abs(value):,.1f} kg"


def _kcal(value: float) -> str:
    return f"{round(abs(value) / 10) * 10:,.0f} kcal"


# statuses


def test_every_status_and_bound_has_a_code_and_every_code_a_sentence() -> None:
    assert set(STATUSES) <= set(REASON_CODES)
    assert set(get_args(ActiveBound)) <= set(REASON_CODES)
    assert set(SENTENCES) == set(REASON_CODES) == set(PRIORITY)


def test_ok_advice_says_ok_first() -> None:
    reasons = reasons_of(FACTS)
    assert reasons[0] == Reason("ok")
    assert [r.code for r in reasons].count("ok") == 1


def test_saturated_advice_carries_its_residual_slope() -> None:
    reasons = reasons_of(replace(FACTS, status="saturated", residual_slope_kg_per_day=0.06))
    assert reasons[0].code == "saturated"
    assert reasons[0].figures == {"residual_slope_kg_per_day": 0.06}
    # 0.06 kg/day is 0.42 kg a week behind the plan
    assert "0.4 kg a week" in explain(reasons)


def test_stale_advice_carries_the_days_since_the_latest_log() -> None:
    reasons = reasons_of(replace(FACTS, status="stale", days_since_log=9))
    assert reasons[0] == Reason("stale", {"days_since_log": 9.0})
    # the gap is the status's own figure, not told twice
    assert "days_unlogged" not in _by_code(reasons)
    assert explain(reasons).startswith("Nothing was logged for 9 days")


def test_insufficient_data_carries_the_days_since_the_latest_weigh_in() -> None:
    reasons = reasons_of(replace(FACTS, status="insufficient_data", days_since_weigh_in=8))
    assert reasons[0] == Reason("insufficient_data", {"days_since_weigh_in": 8.0})
    assert "8 days ago" in explain(reasons)
    never = reasons_of(replace(FACTS, status="insufficient_data", days_since_weigh_in=None))
    assert never[0] == Reason("insufficient_data")
    assert "no weigh-in yet" in explain(never)


# bounds: (name, facts changed, figure name, expected value, the figure as a sentence shows it)
BOUNDS: list[tuple[str, dict[str, Any], str, float, str]] = [
    ("ei_min", {}, "energy_intake_kcal", 1650.0, "1,650 kcal"),
    ("ei_max", {}, "energy_intake_kcal", 1950.0, "1,950 kcal"),
    ("delta_min", {}, "physical_activity_kcal", 1.5 * 92.37, "140 kcal"),
    ("delta_max", {}, "physical_activity_kcal", 6.5 * 92.37, "600 kcal"),
    ("clinical_floor", {"clinical_floor_kcal": 1300.0}, "clinical_floor_kcal", 1300.0,
     "1,300 kcal"),
    ("max_weekly_loss", {"max_weekly_loss_fraction": 0.008}, "max_weekly_loss_kg",
     0.008 * 92.37, "0.7 kg a week"),
    ("max_lean_fraction_of_loss", {"max_lean_fraction_of_loss": 0.2},
     "max_lean_fraction_of_loss_fraction", 0.2, "lean tissue"),
]  # fmt: skip


def test_the_bound_table_covers_every_bound() -> None:
    assert {b[0] for b in BOUNDS} == set(get_args(ActiveBound))


@pytest.mark.parametrize(("bound", "changes", "figure", "value", "shown"), BOUNDS,
                         ids=[b[0] for b in BOUNDS])  # fmt: skip
def test_a_bound_that_held_is_a_reason_with_its_figure(
    bound: str, changes: dict[str, Any], figure: str, value: float, shown: str
) -> None:
    facts = replace(FACTS, status="saturated", active_bounds=(bound,), **changes)
    reasons = _by_code(reasons_of(facts))
    assert reasons[bound].figures[figure] == pytest.approx(value, rel=1e-12)
    text = sentence(reasons[bound])
    assert text is not None
    assert shown in text
    # a safety limit is told before the bounds of the plan and before the status
    if bound in ("clinical_floor", "max_weekly_loss", "max_lean_fraction_of_loss"):
        assert explain(tuple(reasons.values())).startswith(text)


def test_activity_bounds_carry_the_coefficient_and_its_energy() -> None:
    reasons = _by_code(reasons_of(replace(FACTS, active_bounds=("delta_min", "delta_max"))))
    assert reasons["delta_min"].figures["activity_delta"] == 1.5
    assert reasons["delta_max"].figures["activity_delta"] == 6.5


def test_the_clinical_floor_carries_the_intake_told_beside_it() -> None:
    reasons = _by_code(reasons_of(replace(FACTS, active_bounds=("ei_min", "clinical_floor"))))
    assert reasons["clinical_floor"].figures["energy_intake_kcal"] == 1834.0
    assert list(reasons)[:3] == ["ok", "ei_min", "clinical_floor"]


def test_a_lean_goal_unknown_leaves_the_reason_without_its_figure() -> None:
    facts = replace(FACTS, active_bounds=("max_lean_fraction_of_loss",),
                    max_lean_fraction_of_loss=None)  # fmt: skip
    assert _by_code(reasons_of(facts))["max_lean_fraction_of_loss"].figures == {}


# the estimate behind the advice


def test_the_expenditure_and_the_intake_correction_are_reasons_with_their_figures() -> None:
    reasons = _by_code(reasons_of(FACTS))
    assert reasons["expenditure"].figures == {"expenditure_kcal": 2457.0}
    assert reasons["intake_correction"].figures == {
        "intake_bias_kcal": 412.0, "model_energy_intake_kcal": 2246.0, "energy_intake_kcal": 1834.0
    }  # fmt: skip
    assert sentence(reasons["expenditure"]) == "Your body uses about 2,460 kcal a day."
    told = sentence(reasons["intake_correction"])
    assert told is not None
    assert "miss about 410 kcal" in told


def test_an_over_reported_log_is_told_as_such_and_a_small_bias_not_at_all() -> None:
    over = _by_code(reasons_of(replace(FACTS, intake_bias_kcal=-260.0)))["intake_correction"]
    assert "log about 260 kcal a day more than you eat" in (sentence(over) or "")
    small = _by_code(reasons_of(replace(FACTS, intake_bias_kcal=BIAS_TOLD_KCAL / 2)))
    assert small["intake_correction"].figures["intake_bias_kcal"] == BIAS_TOLD_KCAL / 2
    assert sentence(small["intake_correction"]) is None
    assert "log" not in explain(tuple(small.values()))


def test_no_bias_estimate_and_no_expenditure_leave_their_reasons_out() -> None:
    codes = _by_code(reasons_of(replace(FACTS, intake_bias_kcal=None, expenditure_kcal=None)))
    assert "intake_correction" not in codes
    assert "expenditure" not in codes


@pytest.mark.parametrize(("output", "code", "what"), [
    ("body_mass", "distance_to_plan", "You are"),
    ("fat_mass", "fat_distance_to_plan", "Your fat mass is"),
])  # fmt: skip
def test_the_distance_to_plan_is_the_output_less_the_reference(
    output: Any, code: str, what: str
) -> None:
    above = _by_code(reasons_of(replace(FACTS, output=output)))[code]
    assert above.figures == {
        "distance_kg": pytest.approx(92.37 - 91.2, abs=1e-12), "output_kg": 92.37,
        "reference_kg": 91.2,
    }  # fmt: skip
    assert sentence(above) == f"{what} 1.2 kg above your plan today."
    below = _by_code(reasons_of(replace(FACTS, output=output, output_kg=90.0)))[code]
    assert sentence(below) == f"{what} 1.2 kg below your plan today."
    on = _by_code(reasons_of(replace(FACTS, output=output, output_kg=91.22)))[code]
    assert sentence(on) == f"{what} on the path of your plan today."


# the weigh-in and gaps


@pytest.mark.parametrize("flag", ["suspected_fluid_shift", "suspected_wrong_person"])
def test_a_flagged_weigh_in_is_a_reason_with_its_score(flag: str) -> None:
    reasons = reasons_of(replace(FACTS, flags=(flag,), weight_score_sd=5.3))
    assert _by_code(reasons)[flag].figures == {"weight_score_sd": 5.3}
    # told before the estimate it moved
    assert (
        explain(reasons)
        == f"{sentence(Reason(flag))} {sentence(_by_code(reasons)['intake_correction'])}"
    )  # type: ignore[arg-type]


def test_gaps_in_the_logs_are_reasons() -> None:
    reasons = _by_code(reasons_of(replace(FACTS, days_since_log=3, inputs_assumed=True)))
    assert reasons["days_unlogged"].figures == {"days": 3.0}
    assert reasons["inputs_assumed"].figures == {}
    assert "for the last 3 days" in (sentence(reasons["days_unlogged"]) or "")
    one = _by_code(reasons_of(replace(FACTS, days_since_log=1)))["days_unlogged"]
    assert "the last 1 day," in (sentence(one) or "")
    assert "days_unlogged" not in _by_code(reasons_of(FACTS))


# sentences


def test_at_most_two_sentences_in_priority_order() -> None:
    facts = replace(FACTS, status="saturated", active_bounds=("ei_min", "max_weekly_loss"),
                    residual_slope_kg_per_day=0.03, flags=("suspected_fluid_shift",))  # fmt: skip
    reasons = reasons_of(facts)
    told = explain(reasons)
    codes = _by_code(reasons)
    assert (
        told == f"{sentence(codes['suspected_fluid_shift'])} {sentence(codes['max_weekly_loss'])}"
    )
    assert explain(reasons[::-1]) == told  # the order given does not matter
    assert explain([]) == ""
    assert explain([Reason("ok")]) == "The advice follows your plan."


def test_changing_units_changes_the_numbers_in_the_sentences() -> None:
    facts = replace(FACTS, active_bounds=("ei_max",), output_kg=93.37)
    reasons = _by_code(reasons_of(facts))
    assert sentence(reasons["distance_to_plan"], Units("lb")) == (
        f"You are {2.17 / LB:.1f} lb above your plan today."  # 4.8 lb
    )
    assert sentence(reasons["ei_max"], Units(energy="kJ")) == (
        f"Intake stays at the high end allowed today, {round(1950 * KJ / 50) * 50:,} kJ a day."
    )
    assert (
        sentence(reasons["ei_max"])
        == "Intake stays at the high end allowed today, 1,950 kcal a day."
    )
    kg_kcal = explain(tuple(reasons.values()))
    lb_kj = explain(tuple(reasons.values()), Units("lb", "kJ"))
    assert "1,950 kcal" in kg_kcal
    assert "8,150 kJ" in lb_kj  # 1950 kcal = 8158.8 kJ, to the nearest 50
    assert "kcal" not in lb_kj


def test_sentences_are_made_from_the_figures_not_stored() -> None:
    stored = as_json(reasons_of(replace(FACTS, active_bounds=("ei_min",))))
    assert all(set(item) == {"code", "figures"} for item in stored)
    stored[1]["figures"]["energy_intake_kcal"] = 1720.0
    assert "1,720 kcal" in explain(from_json(stored))


def test_the_stored_form_round_trips_and_skips_unknown_codes() -> None:
    reasons = reasons_of(replace(FACTS, status="stale", days_since_log=8, inputs_assumed=True))
    assert from_json(as_json(reasons)) == reasons
    assert from_json(None) == ()
    assert from_json([{"code": "from_a_later_version", "figures": {"x_kg": 1.0}},
                      {"code": "ok", "figures": {}}]) == (Reason("ok"),)  # fmt: skip


def test_a_reason_refuses_an_unknown_code_and_a_figure_not_finite() -> None:
    with pytest.raises(ParameterError, match="code"):
        Reason("plateau")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"figures\.distance_kg"):
        Reason("distance_to_plan", {"distance_kg": float("nan")})


def _variants() -> list[Facts]:
    """Facts that reach every sentence, each branch of it (signs, no weigh-in, one day) and
    figures from small to large."""
    bounds = tuple(get_args(ActiveBound))
    out = []
    for scale in (0.01, 1.0, 7.0):
        for status in STATUSES:
            out.append(replace(
                FACTS, status=status, active_bounds=bounds, days_since_log=round(9 * scale) or 1,
                days_since_weigh_in=None if scale < 1 else round(8 * scale),
                intake_bias_kcal=-412.0 * scale, expenditure_kcal=2457.0 * scale,
                output_kg=FACTS.reference_kg + (0.01 - 2 * scale), output="fat_mass",
                residual_slope_kg_per_day=0.05 * scale, inputs_assumed=True,
                flags=("suspected_fluid_shift", "suspected_wrong_person"),
                weight_score_sd=5.0 * scale,
            ))  # fmt: skip
            out.append(replace(FACTS, status=status, intake_bias_kcal=412.0 * scale,
                               output_kg=FACTS.reference_kg + scale))  # fmt: skip
    return out


UNITS = [Units(m, e) for m in ("kg", "lb") for e in ("kcal", "kJ")]


def _grade(text: str, sentences: int) -> float:
    """Flesch-Kincaid grade from textstat's word and syllable counts with the number of
    sentences known: textstat's own sentence count ends one at the point of 0.4 kg, which
    would halve the sentence length and flatter the grade."""
    words = textstat.lexicon_count(text)
    return 0.39 * words / sentences + 11.8 * textstat.syllable_count(text) / words - 15.59


def test_every_sentence_reads_at_about_grade_eight() -> None:
    """Flesch-Kincaid grade <= 9 for every sentence of every code, in every units, for figures
    from small to large, and for every explanation of two of them."""
    sentences = {
        text
        for facts in _variants()
        for reason in reasons_of(facts)
        for units in UNITS
        if (text := sentence(reason, units)) is not None
    }
    reached = {r.code for facts in _variants() for r in reasons_of(facts)}
    assert reached == set(REASON_CODES)
    assert len(sentences) > 2 * len(REASON_CODES)  # the branches and units differ
    for text in sentences:
        assert _grade(text, 1) <= MAX_GRADE, text
        assert text[0].isupper(), text
        assert text.endswith("."), text
        assert text.count(". ") == 0, text  # one sentence
    pairs = {
        explain(pair, units)
        for facts in _variants()
        for pair in itertools.combinations(reasons_of(facts), 2)
        for units in UNITS[::3]
    }
    for text in pairs:
        assert _grade(text, text.count(". ") + 1) <= MAX_GRADE, text


# the expenditure the reasons report


def test_the_control_models_expenditure_is_the_intake_at_baseline_balance() -> None:
    """At the baseline steady state (K from balance) the expenditure under the baseline's
    inputs is the baseline intake: the energy balance of the model's derivative is 0."""
    base = Baseline(F=30.0, L=45.0, ECF=25.0, EI=2500.0, delta=1.5)
    model = ControlModel.fitted(ModelParameters(), base, 25.0, 35.0)
    x = (base.F, base.L, base.ECF)
    assert model.expenditure(x, base.weight, base.EI, base.delta) == pytest.approx(
        2500.0, rel=1e-12
    )
    dF, dL, _ = model.derivative(x, base.weight, 2000.0, base.delta, 1.0)
    # 500 kcal/day under the expenditure at 2000 kcal/day: the balance the derivative splits
    spent = model.expenditure(x, base.weight, 2000.0, base.delta)
    p = model.params
    assert dF * p.rho_F + dL * p.rho_L == pytest.approx(2000.0 - spent, rel=1e-12)
