"""Baseline figures from what a clinic knows: sex, age, height, weight and an activity level.

The published equations the Hall-model planners start from (the open R package ``bw``; Hall et
al., Lancet 2011, 378:826-37, web appendix), used when a subject comes without DXA or without a
known habitual intake:

=================  ================================================================  ========
name               equation                                                          unit
=================  ================================================================  ========
body fat           BF% = 0.14 age + 37.31 ln(BMI) - 103.94 (men),                    % of BW
                   0.14 age + 39.96 ln(BMI) - 102.01 (women); Jackson et al., Int J
                   Obes 2002, 26:789-96
resting rate       RMR = 9.99 BW + 625 h - 4.92 age + 5 (men), - 161 (women);        kcal/day
                   Mifflin et al., Am J Clin Nutr 1990, 51:241-7 (h in m)
steady intake      EI = PAL * RMR (total expenditure at balance)                     kcal/day
ECF                Silva et al. (as the Hall model's planners use), for the Hall     kg
                   plant's own state
=================  ================================================================  ========

Ages are in years, heights in m, weights in kg; BMI = BW / h^2 (kg/m^2).
"""

from __future__ import annotations

import math
from typing import Final, Literal

from app.core.errors import ParameterError

Sex = Literal["male", "female"]

FAT_EQUATION: Final = "jackson-2002-bmi-age"
"""Name of the body-fat equation (:func:`body_fat_percent`)."""
INTAKE_EQUATION: Final = "mifflin-st-jeor-1990-x-pal"
"""Name of the steady-state intake equation (:func:`steady_state_intake`)."""
PAL_RANGE: Final[tuple[float, float]] = (1.2, 2.5)
"""Physical-activity levels accepted: bed rest (about 1.2) to very active (about 2.5)."""
DEFAULT_PAL: Final = 1.6
"""Physical-activity level when none is given (a sedentary to moderately active adult)."""


def _check(sex: str, **values: float) -> None:
    if sex not in ("male", "female"):
        raise ParameterError("sex", f"must be 'male' or 'female', got {sex!r}")
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0):
            raise ParameterError(name, f"must be finite and > 0, got {value!r}")


def rmr_mifflin(sex: Sex, age: float, height_m: float, weight_kg: float) -> float:
    """Resting metabolic rate (kcal/day), Mifflin-St Jeor (Am J Clin Nutr 1990)."""
    base = 9.99 * weight_kg + 625.0 * height_m - 4.92 * age
    return base + 5.0 if sex == "male" else base - 161.0


def body_fat_percent(sex: Sex, age: float, height_m: float, weight_kg: float) -> float:
    """Body fat (% of weight) from age and BMI (Jackson et al., Int J Obes 2002)."""
    log_bmi = math.log(weight_kg / height_m**2)
    if sex == "male":
        return 0.14 * age + 37.31 * log_bmi - 103.94
    return 0.14 * age + 39.96 * log_bmi - 102.01


def ecf_silva(sex: Sex, age: float, height_m: float, weight_kg: float) -> float:
    """Extracellular fluid (kg) at baseline (Silva et al.), as the Hall model's planners use."""
    if sex == "male":
        return 0.025 * age + 9.57 * height_m + 0.191 * weight_kg - 12.4
    return -4.0 + 5.98 * height_m + 0.167 * weight_kg


def fat_mass(sex: Sex, age: float, height_m: float, weight_kg: float) -> float:
    """Fat mass (kg) by :func:`body_fat_percent`; raises when it is not in (0, weight).

    Raises
    ------
    ParameterError
        If an argument is not positive and finite, or the equation leaves (0, weight) (very low
        BMI: the equation is not meant for it); ``field`` is ``"fat_mass_kg"`` then.
    """
    _check(sex, age=age, height_m=height_m, weight_kg=weight_kg)
    F = weight_kg * body_fat_percent(sex, age, height_m, weight_kg) / 100.0
    if not 0.0 < F < weight_kg:
        raise ParameterError(
            "fat_mass_kg",
            f"the body-fat equation gives {F:.1f} kg at BMI {weight_kg / height_m**2:.1f}: "
            "measure it (DXA) instead",
        )
    return F


def steady_state_intake(
    sex: Sex, age: float, height_m: float, weight_kg: float, pal: float = DEFAULT_PAL
) -> float:
    """Habitual intake at energy balance (kcal/day): ``PAL * RMR`` (Mifflin-St Jeor).

    Raises
    ------
    ParameterError
        If an argument is not positive and finite or ``pal`` is outside :data:`PAL_RANGE`.
    """
    _check(sex, age=age, height_m=height_m, weight_kg=weight_kg, pal=pal)
    low, high = PAL_RANGE
    if not low <= pal <= high:
        raise ParameterError("physical_activity_level", f"must be in [{low}, {high}], got {pal}")
    return pal * rmr_mifflin(sex, age, height_m, weight_kg)
