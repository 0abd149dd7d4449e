"""Plain sentences from a recommendation's reasons, in the reader's units.

One or two short sentences (about a grade-8 reading level), made from the stored codes and
figures each time a record is read: the reasons most worth telling first (:data:`PRIORITY`),
one sentence each. Masses in kg or lb (1 lb = 0.45359237 kg, one decimal), energies in kcal or
kJ (1 kcal = 4.184 kJ, to the nearest 10 kcal or 50 kJ), per day unless a week is said.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

from app.core.reasons import WEEK_DAYS, Reason
from app.core.units import KG_PER_LB, KJ_PER_KCAL, Units
from app.core.vocabulary import ReasonCode

# the step each unit is rounded to in a sentence
_ENERGY_STEP: dict[str, float] = {"kcal": 10.0, "kJ": 50.0}
_MASS_DECIMALS = 1

BIAS_TOLD_KCAL = 50.0
"""An intake bias smaller than this (kcal/day) is not told: it is within the noise of a log."""
ON_PATH_KG = 0.05
"""A distance to plan smaller than this (kg) is told as on the plan's path."""
MAX_SENTENCES = 2


def mass_text(units: Units, kg: float) -> str:
    """``kg`` (a magnitude) in the mass unit, one decimal: "1.2 kg", "2.6 lb"."""
    value = abs(kg) if units.mass == "kg" else abs(kg) / KG_PER_LB
    return f"{value:,.{_MASS_DECIMALS}f} {units.mass}"


def energy_text(units: Units, kcal: float) -> str:
    """``kcal`` (a magnitude) in the energy unit, rounded to its step: "2,450 kcal"."""
    value = abs(kcal) if units.energy == "kcal" else abs(kcal) * KJ_PER_KCAL
    step = _ENERGY_STEP[units.energy]
    return f"{round(value / step) * step:,.0f} {units.energy}"


def _days(n: float) -> str:
    count = round(n)
    return "1 day" if count == 1 else f"{count} days"


Template = Callable[[Mapping[str, float], Units], str | None]


def _stale(f: Mapping[str, float], u: Units) -> str:
    return (
        f"Nothing was logged for {_days(f['days_since_log'])}, so this repeats the advice "
        "you were last given."
    )


def _insufficient(f: Mapping[str, float], u: Units) -> str:
    if "days_since_weigh_in" in f:
        return (
            f"Your last weigh-in was {_days(f['days_since_weigh_in'])} ago, so this keeps "
            "your recent intake and activity."
        )
    return "There is no weigh-in yet, so this keeps your usual intake and activity."


def _saturated(f: Mapping[str, float], u: Units) -> str:
    weekly = abs(f["residual_slope_kg_per_day"]) * WEEK_DAYS
    if weekly < ON_PATH_KG:
        return "The limits hold the advice back from the pace of your plan."
    return (
        f"The limits hold the advice back, so you may drift from your plan by "
        f"{mass_text(u, weekly)} a week."
    )


def _intake_bound(side: str) -> Template:
    def say(f: Mapping[str, float], u: Units) -> str:
        return (
            f"Intake stays at the {side} end allowed today, "
            f"{energy_text(u, f['energy_intake_kcal'])} a day."
        )

    return say


def _activity_bound(side: str) -> Template:
    def say(f: Mapping[str, float], u: Units) -> str:
        return (
            f"Activity stays at the {side} end allowed today, about "
            f"{energy_text(u, f['physical_activity_kcal'])} a day."
        )

    return say


def _floor(f: Mapping[str, float], u: Units) -> str:
    return (
        f"Intake is kept at or above the safe minimum of "
        f"{energy_text(u, f['clinical_floor_kcal'])} a day."
    )


def _weekly(f: Mapping[str, float], u: Units) -> str:
    return (
        f"Weight loss is capped at {mass_text(u, f['max_weekly_loss_kg'])} a week to keep it safe."
    )


def _lean(f: Mapping[str, float], u: Units) -> str:
    return "More loss now would cost too much lean tissue, so the advice holds your weight."


def _correction(f: Mapping[str, float], u: Units) -> str | None:
    bias = f["intake_bias_kcal"]
    if abs(bias) < BIAS_TOLD_KCAL:
        return None
    if bias > 0:
        return (
            f"Your log seems to miss about {energy_text(u, bias)} a day, so the target you "
            "log is set lower."
        )
    return (
        f"You seem to log about {energy_text(u, bias)} a day more than you eat, so the "
        "target you log is set higher."
    )


def _distance(what: str) -> Template:
    def say(f: Mapping[str, float], u: Units) -> str:
        d = f["distance_kg"]
        if abs(d) < ON_PATH_KG:
            return f"{what} on the path of your plan today."
        side = "above" if d > 0 else "below"
        return f"{what} {mass_text(u, d)} {side} your plan today."

    return say


def _expenditure(f: Mapping[str, float], u: Units) -> str:
    return f"Your body uses about {energy_text(u, f['expenditure_kcal'])} a day."


def _fluid(f: Mapping[str, float], u: Units) -> str:
    return "Your last weigh-in jumped, most likely from water, so it counts for less."


def _wrong_person(f: Mapping[str, float], u: Units) -> str:
    return "Your last weigh-in is far from your trend, so please check the scale and the number."


def _unlogged(f: Mapping[str, float], u: Units) -> str:
    return (
        f"Nothing was logged for the last {_days(f['days'])}, so your usual intake stands in "
        "for them."
    )


def _assumed(f: Mapping[str, float], u: Units) -> str:
    return "Your last day's food or activity was not logged, so an estimate stands in for it."


def _ok(f: Mapping[str, float], u: Units) -> str:
    return "The advice follows your plan."


SENTENCES: dict[ReasonCode, Template] = {
    "stale": _stale,
    "insufficient_data": _insufficient,
    "suspected_wrong_person": _wrong_person,
    "suspected_fluid_shift": _fluid,
    "clinical_floor": _floor,
    "max_weekly_loss": _weekly,
    "max_lean_fraction_of_loss": _lean,
    "saturated": _saturated,
    "ei_min": _intake_bound("low"),
    "ei_max": _intake_bound("high"),
    "delta_min": _activity_bound("low"),
    "delta_max": _activity_bound("high"),
    "days_unlogged": _unlogged,
    "inputs_assumed": _assumed,
    "intake_correction": _correction,
    "distance_to_plan": _distance("You are"),
    "fat_distance_to_plan": _distance("Your fat mass is"),
    "expenditure": _expenditure,
    "ok": _ok,
}
PRIORITY: tuple[ReasonCode, ...] = tuple(SENTENCES)
"""The order in which reasons are told: what holds the advice back first, what it rests on
last."""
_RANK = {code: i for i, code in enumerate(PRIORITY)}
_DEFAULT_UNITS = Units()


def sentence(reason: Reason, units: Units | None = None) -> str | None:
    """The sentence of one reason in ``units`` (default kg, kcal), or None when it has nothing
    worth telling (a bias within the noise of a log)."""
    return SENTENCES[reason.code](reason.figures, units or _DEFAULT_UNITS)


def explain(reasons: Sequence[Reason], units: Units | None = None) -> str:
    """One or two sentences from ``reasons``: those of the first in :data:`PRIORITY` order that
    have one. Empty for a record without reasons."""
    told: list[str] = []
    for reason in sorted(reasons, key=lambda r: _RANK[r.code]):
        text = sentence(reason, units)
        if text is not None:
            told.append(text)
        if len(told) == MAX_SENTENCES:
            break
    return " ".join(told)
