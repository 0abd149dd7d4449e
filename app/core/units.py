"""Units of mass and energy a client may read and write; the service computes and stores SI.

The service's own units are kg, kcal (energy intake and expenditure are kcal/day) and kg/day
for slopes. A client may use pounds (avoirdupois, 1 lb = 0.45359237 kg exactly, by the 1959
international agreement) and kilojoules (1 kcal = 4.184 kJ exactly, the thermochemical
calorie food labels use). Outside the core a name carries its unit as a suffix
(``weight_kg``, ``energy_intake_kcal``, ``residual_slope_kg_per_day``): the same field in
other units is the same name with the other suffix (``weight_lb``, ``energy_intake_kj``,
``residual_slope_lb_per_day``), so what a number means never depends on anything but its name.

Each unit keeps its own decimals (``DECIMALS``): a figure in another unit is the SI figure,
rounded to its SI decimals, converted, then rounded to the other unit's, so every path that
shows it (a response, a replay, a CSV cell) shows the same digits, and a figure a client sent in
pounds or kilojoules, with at most those decimals, reads back as it was sent.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

KG_PER_LB = 0.45359237  # exact by definition
KJ_PER_KCAL = 4.184  # exact by definition (thermochemical calorie)

MassUnit = Literal["kg", "lb"]
EnergyUnit = Literal["kcal", "kJ"]
# what a figure is: a mass (kg), a mass per day (kg/day) or an energy (kcal, or kcal/day)
Kind = Literal["mass", "mass_rate", "energy"]

MASS_UNITS: tuple[MassUnit, ...] = ("kg", "lb")
ENERGY_UNITS: tuple[EnergyUnit, ...] = ("kcal", "kJ")


@dataclass(frozen=True, slots=True)
class Units:
    """The units a figure is read or written in: ``mass`` for masses and mass rates,
    ``energy`` for energies and energies per day."""

    mass: MassUnit = "kg"
    energy: EnergyUnit = "kcal"

    def __post_init__(self) -> None:
        if self.mass not in MASS_UNITS:
            raise ValueError(f"mass unit must be one of {', '.join(MASS_UNITS)}: {self.mass!r}")
        if self.energy not in ENERGY_UNITS:
            raise ValueError(
                f"energy unit must be one of {', '.join(ENERGY_UNITS)}: {self.energy!r}"
            )

    @property
    def is_si(self) -> bool:
        return self.mass == "kg" and self.energy == "kcal"

    def unit(self, kind: Kind) -> str:
        """The unit of a figure of ``kind``: kg, lb, kg/day, lb/day, kcal or kJ."""
        if kind == "energy":
            return self.energy
        return self.mass if kind == "mass" else f"{self.mass}/day"


SI = Units()

# the field-name suffix of each kind in each unit, longest first (``_kg_per_day`` before ``_kg``)
_SUFFIXES: tuple[tuple[Kind, str, str], ...] = (
    ("mass_rate", "kg", "_kg_per_day"),
    ("mass_rate", "lb", "_lb_per_day"),
    ("mass", "kg", "_kg"),
    ("mass", "lb", "_lb"),
    ("energy", "kcal", "_kcal"),
    ("energy", "kJ", "_kj"),
)
_SI_UNIT: dict[Kind, str] = {"mass": "kg", "mass_rate": "kg", "energy": "kcal"}

# Decimals a figure keeps, per unit: 1 g or 0.01 lb (4.5 g) for masses, 0.1 kcal or 1 kJ for
# energies, 0.1 g/day or 0.001 lb/day for slopes; finer than any scale, food log or DXA scan.
# The other units' are chosen so a figure sent with them reads back unchanged through the
# stored figure shown in SI: half an SI step (0.0005 kg = 0.0011 lb; 0.05 kcal = 0.21 kJ;
# 0.00005 kg/day = 0.00011 lb/day) is under half of theirs.
DECIMALS: dict[str, int] = {
    "kg": 3,
    "lb": 2,
    "kg/day": 4,
    "lb/day": 3,
    "kcal": 1,
    "kJ": 0,
}


def _label(kind: Kind, unit: str) -> str:
    return f"{unit}/day" if kind == "mass_rate" else unit


def suffix_decimals() -> tuple[tuple[str, int], ...]:
    """(field-name suffix, decimals) for every kind in every unit, longest suffix first."""
    return tuple((suffix, DECIMALS[_label(kind, unit)]) for kind, unit, suffix in _SUFFIXES)


@functools.cache
def parse_name(name: str) -> tuple[str, Kind, str] | None:
    """(stem, kind, unit) of a name with a unit suffix (``weight_lb`` -> weight, mass, lb);
    None for a name without one."""
    for kind, unit, suffix in _SUFFIXES:
        if name.endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)], kind, unit
    return None


def _suffix(kind: Kind, unit: str) -> str:
    return next(s for k, u, s in _SUFFIXES if k == kind and u == unit)


def _base_unit(kind: Kind, units: Units) -> str:
    return units.energy if kind == "energy" else units.mass


def renamed(stem: str, kind: Kind, units: Units) -> str:
    """The name of the figure ``stem`` of ``kind`` in ``units`` (weight, mass, lb -> weight_lb)."""
    return stem + _suffix(kind, _base_unit(kind, units))


@functools.cache
def si_name(name: str) -> tuple[str, Kind, Units] | None:
    """For a name in another unit than SI (``weight_lb``): its SI name, its kind and the units
    it was given in; None for an SI name or one without a unit."""
    parsed = parse_name(name)
    if parsed is None:
        return None
    stem, kind, unit = parsed
    if unit == _SI_UNIT[kind]:
        return None
    return renamed(stem, kind, SI), kind, _units_of(kind, unit)


def _units_of(kind: Kind, unit: str) -> Units:
    """SI but for ``kind``'s dimension, which is in ``unit``."""
    if kind == "energy":
        return Units(energy="kJ") if unit == "kJ" else SI
    return Units(mass="lb") if unit == "lb" else SI


@functools.cache
def si_kind(name: str) -> Kind | None:
    """The kind of a name in SI units (``weight_kg``: mass); None for any other name."""
    parsed = parse_name(name)
    return parsed[1] if parsed is not None and parsed[2] == _SI_UNIT[parsed[1]] else None


@functools.cache
def name_in(si: str, units: Units) -> str:
    """The SI name ``si`` (``weight_kg``) in ``units`` (``weight_lb``)."""
    parsed = parse_name(si)
    if parsed is None or parsed[2] != _SI_UNIT[parsed[1]]:
        raise ValueError(f"not a name in SI units: {si!r}")
    return renamed(parsed[0], parsed[1], units)


def other_names(si: str) -> dict[str, Units]:
    """The names the SI field ``si`` has in the other units (``weight_kg`` -> weight_lb)."""
    parsed = parse_name(si)
    if parsed is None or parsed[2] != _SI_UNIT[parsed[1]]:
        return {}
    stem, kind, _ = parsed
    other = _units_of(kind, "kJ" if kind == "energy" else "lb")
    return {renamed(stem, kind, other): other}


def factor(kind: Kind, units: Units) -> float:
    """One SI unit of ``kind`` in ``units`` (1 kg = 2.2046... lb, 1 kcal = 4.184 kJ)."""
    if kind == "energy":
        return KJ_PER_KCAL if units.energy == "kJ" else 1.0
    return 1.0 / KG_PER_LB if units.mass == "lb" else 1.0


def from_si(value: float, kind: Kind, units: Units) -> float:
    """``value`` (kg, kg/day or kcal) in ``units``."""
    if kind == "energy":
        return value * KJ_PER_KCAL if units.energy == "kJ" else value
    return value / KG_PER_LB if units.mass == "lb" else value


def to_si(value: float, kind: Kind, units: Units) -> float:
    """``value`` given in ``units`` as kg, kg/day or kcal."""
    if kind == "energy":
        return value / KJ_PER_KCAL if units.energy == "kJ" else value
    return value * KG_PER_LB if units.mass == "lb" else value


def shown(value: float, kind: Kind, units: Units) -> float:
    """An SI figure as it is shown in ``units``: rounded to the SI decimals, converted, then
    rounded to the decimals of ``units`` (never -0.0)."""
    si_places, per, places = _showing(kind, units)
    return round(round(value, si_places) * per, places) + 0.0


@functools.cache
def _showing(kind: Kind, units: Units) -> tuple[int, float, int]:
    """(SI decimals, one SI unit in ``units``, decimals in ``units``) of ``kind``."""
    return DECIMALS[SI.unit(kind)], factor(kind, units), DECIMALS[units.unit(kind)]


def limit_in(value: float, kind: Kind, units: Units, *, upper: bool) -> float:
    """A range limit (SI) in ``units``, rounded inwards to the unit's decimals, so a value at the
    limit as shown is inside the SI limit (400 kg is at most 881.84 lb, 20 kg at least
    44.1 lb)."""
    scale = 10.0 ** DECIMALS[units.unit(kind)]
    converted = from_si(value, kind, units) * scale
    nearest = round(converted)
    if math.isclose(converted, nearest, rel_tol=0, abs_tol=1e-6):
        return nearest / scale  # an exact limit (15000 kcal = 62760 kJ) stays exact
    return (math.floor(converted) if upper else math.ceil(converted)) / scale
