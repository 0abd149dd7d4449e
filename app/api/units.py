"""The units of a response: the request's ``units`` query parameter, else the subject's
preferred units, else SI (kg, kcal). A route takes ``UnitsDep`` and answers through
:func:`units_response`; services and the core never see anything but SI."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Annotated, Any, cast

from fastapi import Depends, Query
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel

from app.core import units as core_units
from app.db.models import Subject
from app.errors import ValidationProblem
from app.schemas.common import in_units, units_context
from app.services.idempotency import Replay

UNITS_PATTERN = r"^\s*[A-Za-z]{2,4}\s*(,\s*[A-Za-z]{2,4}\s*)?$"
UNITS_DESCRIPTION = (
    "The units of this response's figures: `lb` or `kg` for masses (and mass slopes, per "
    "day), `kJ` or `kcal` for energies (per day), one or both, comma-separated "
    "(`units=lb,kJ`). Default: the subject's `preferred_units`, else kg and kcal. A figure in "
    "other units is named with its unit (`weight_lb` for `weight_kg`, `energy_intake_kj` for "
    "`energy_intake_kcal`, `residual_slope_lb_per_day`); the other members are unchanged. "
    "Request bodies may send any figure either way, whatever this says."
)
_TOKENS: dict[str, tuple[str, str]] = {
    "kg": ("mass", "kg"),
    "lb": ("mass", "lb"),
    "kcal": ("energy", "kcal"),
    "kj": ("energy", "kJ"),
}


@dataclass(frozen=True, slots=True)
class RequestedUnits:
    """The units a request names (None: not named) and how to settle the rest."""

    mass: core_units.MassUnit | None = None
    energy: core_units.EnergyUnit | None = None

    def resolve(self, mass: str = "kg", energy: str = "kcal") -> core_units.Units:
        """The request's units, else the given preference (default SI), per dimension."""
        return core_units.Units(
            mass=self.mass or cast(core_units.MassUnit, mass),
            energy=self.energy or cast(core_units.EnergyUnit, energy),
        )

    def for_subject(self, subject: Subject) -> core_units.Units:
        """The request's units, else the subject's preference."""
        return self.resolve(subject.mass_unit, subject.energy_unit)


def requested_units(
    units: Annotated[
        str | None,
        Query(max_length=20, pattern=UNITS_PATTERN, description=UNITS_DESCRIPTION,
              examples=["lb,kJ"]),
    ] = None,
) -> RequestedUnits:  # fmt: skip
    """The ``units`` query parameter."""
    if units is None:
        return RequestedUnits()
    named: dict[str, Any] = {}
    for token in units.split(","):
        found = _TOKENS.get(token.strip().lower())
        if found is None:
            raise ValidationProblem.single(
                ["query", "units"], f"unknown unit {token.strip()!r}: use kg or lb, kcal or kJ"
            )
        dimension, unit = found
        if dimension in named:
            raise ValidationProblem.single(
                ["query", "units"], f"name one {dimension} unit, not {named[dimension]} and {unit}"
            )
        named[dimension] = unit
    return RequestedUnits(mass=named.get("mass"), energy=named.get("energy"))


UnitsDep = Annotated[RequestedUnits, Depends(requested_units)]


def units_response(
    model: BaseModel,
    units: core_units.Units,
    status_code: int = 200,
    headers: Mapping[str, str] | None = None,
) -> Response:
    """``model`` as its JSON response in ``units``, serialised once (the route keeps
    ``response_model`` for the docs; returning the model would have FastAPI validate it again,
    in SI)."""
    body = model.model_dump_json(context=units_context(units))
    return Response(
        body, status_code=status_code, media_type="application/json", headers=dict(headers or {})
    )


def units_replay(
    replay: Replay, units: core_units.Units, model: type[BaseModel] | None = None
) -> Response:
    """The stored (SI) response of an earlier request with the same Idempotency-Key, in
    ``units``: its status, body and headers (``Location``, ``ETag``). ``model``: the success
    body's schema, when it holds text made in the response's units (a recommendation's
    explanation): the stored body is read back into it and shown as a new answer would be."""
    headers = {**replay.headers, "Idempotent-Replayed": "true"}
    body: Any = replay.body
    if units.is_si or not isinstance(body, dict):
        return JSONResponse(body, status_code=replay.status_code, headers=headers)
    if model is not None and 200 <= replay.status_code < 300:
        return units_response(model.model_validate(body), units, replay.status_code, headers)
    return JSONResponse(in_units(body, units), status_code=replay.status_code, headers=headers)
