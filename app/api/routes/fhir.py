"""HL7 FHIR R4: a subject's data as a Bundle of Observations, and an import of one."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Body, Depends, Query, Request
from fastapi.responses import Response

from app.api import fhir
from app.api.listing import DateWindowDep
from app.api.units import UnitsDep, units_replay, units_response
from app.deps import (
    AllocatorDep,
    ClinicianDep,
    IdempotencyKey,
    OwnedSubjectDep,
    PrincipalDep,
    RailsDep,
    SessionDep,
    SubjectDep,
    get_principal,
)
from app.errors import ValidationProblem
from app.schemas.fhir import ObservationImportResponse
from app.schemas.problem import AUTH, BODY, problems
from app.services import exports, logs
from app.services.idempotency import Replay

router = APIRouter(
    prefix="/v1/subjects/{subject_id}/fhir",
    tags=["fhir"],
    dependencies=[Depends(get_principal)],
)

_BUNDLE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "description": "A FHIR R4 Bundle (resourceType Bundle) or one Observation",
    "required": ["resourceType"],
    "properties": {"resourceType": {"type": "string", "enum": ["Bundle", "Observation"]}},
}
_IMPORT_EXAMPLE: dict[str, Any] = {
    "resourceType": "Bundle",
    "type": "collection",
    "entry": [
        {
            "resource": {
                "resourceType": "Observation",
                "status": "final",
                "code": {"coding": [{"system": fhir.LOINC, "code": "29463-7"}]},
                "effectiveDateTime": "2026-01-02",
                "valueQuantity": {"value": 99.4, "unit": "kg", "system": fhir.UCUM, "code": "kg"},
            }
        },
        {
            "resource": {
                "resourceType": "Observation",
                "status": "final",
                "code": {"coding": [{"system": fhir.LOINC, "code": "73708-0"}]},
                "effectiveDateTime": "2026-01-02",
                "valueQuantity": {"value": 29.1, "unit": "kg", "system": fhir.UCUM, "code": "kg"},
            }
        },
    ],
}


# Dates of history per exported page. The fullest date holds 9 entries (weight, intake and
# activity; DXA fat, lean and percentage; the estimate's fat, lean and ECF), about 6.5 KB: 100
# such dates are about 0.65 MB, under the 1 MiB import limit, so every page imports back.
FHIR_PAGE_DEFAULT = 100
FHIR_PAGE_MAX = 100
PageDates = Annotated[
    int,
    Query(
        alias="_count",
        ge=1,
        le=FHIR_PAGE_MAX,
        description=f"Dates of history per page (at most {FHIR_PAGE_MAX}): each date brings its "
        "day, DXA result and estimate",
    ),
]


@router.get(
    "",
    summary="Export the subject as FHIR R4 Bundles of Observations, a page of dates at a time",
    response_class=Response,
    responses={
        200: {
            "description": "A FHIR R4 `collection` Bundle: one page, with `link` `self` and, "
            "unless it is the last, `next` (also as a `Link` header)",
            "headers": {"Link": {"description": 'The next page: `<url>; rel="next"`',
                                 "schema": {"type": "string"}}},
            "content": {fhir.FHIR_JSON: {"schema": _BUNDLE_SCHEMA}},
        },
        **problems(*AUTH, 404, 422),
    },
)  # fmt: skip
def export_fhir(
    request: Request,
    subject: OwnedSubjectDep,
    clinician: ClinicianDep,
    session: SessionDep,
    window: DateWindowDep,
    units: UnitsDep,
    dates: PageDates = FHIR_PAGE_DEFAULT,
) -> Response:
    """The Patient, the logged weights (LOINC 29463-7), intakes (9052-2) and activity, the DXA
    results (body fat mass 73708-0, lean mass, body fat percentage 41982-0) and the observer's
    daily estimates of fat, lean and ECF, marked derived (``method`` observer-estimate,
    ``derivedFrom`` the day's weight); UCUM units, within [from, to] when given.

    One page holds the first ``_count`` dates of the window that have any of them (each
    page carries the Patient and imports back on its own); its ``next`` link asks for the rest
    (``from`` the next such date). Masses in kg or [lb_av] and intakes in kcal/d or kJ/d:
    ``units``, else the subject's preferred units. The subject's clinician only: a device may
    not read the subject, its days or its DXA results elsewhere either.
    Each page read is audited."""
    page = exports.history_page(
        session, clinician, subject, window.from_date, window.to_date, dates
    )
    # the page is read and its audit entry committed: no connection is held from here on
    links = [("self", str(request.url))]
    headers: dict[str, str] = {}
    if page.next_from is not None:
        following = request.url.include_query_params(
            **{"from": page.next_from.isoformat(), "_count": dates}
        )
        links.append(("next", str(following)))
        headers["Link"] = f'<{following}>; rel="next"'
    bundle = fhir.export_bundle(subject, page.days, page.measurements, page.estimates,
                                links=links, units=units.for_subject(subject))  # fmt: skip
    body = json.dumps(bundle, separators=(",", ":"))
    return Response(body, media_type=fhir.FHIR_JSON, headers=headers)


@router.post(
    "",
    summary="Import body weights and body-fat masses from a FHIR R4 Bundle or Observation",
    response_model=ObservationImportResponse,
    responses=problems(*AUTH, 404, 409, *BODY),
)
def import_fhir(
    body: Annotated[
        dict[str, Any],
        Body(
            media_type=fhir.FHIR_JSON,
            description="A Bundle (collection, batch or transaction) or one Observation",
            examples=[_IMPORT_EXAMPLE],
        ),
    ],
    subject: SubjectDep,
    principal: PrincipalDep,
    session: SessionDep,
    allocator: AllocatorDep,
    rails: RailsDep,
    units: UnitsDep,
    idempotency_key: IdempotencyKey = None,
) -> Response:
    """Body weights (LOINC 29463-7 or 3141-9) and intakes (9052-2) become days, merged like a
    PUT of the day; body fat masses (73708-0, with a lean mass of the same date) become DXA
    results. Units in UCUM (kg, g, [lb_av]; kcal/d, kJ/d). All or nothing, one re-estimate;
    errors point into the Bundle (``body.entry.N.resource...``). The Patient of this subject
    and the derived Observations of an export are skipped."""
    parsed = fhir.parse_import(body, subject.id, subject.external_id)
    try:
        answer = logs.import_observations(
            session, principal, subject, parsed.payload, allocator, idempotency_key, rails
        )
    except ValidationProblem as exc:
        errors = exc.extensions.get("errors", [])
        raise ValidationProblem([(parsed.locate(e["loc"]), e["msg"]) for e in errors]) from exc
    if isinstance(answer, Replay):
        return units_replay(answer, units.for_subject(subject), ObservationImportResponse)
    return units_response(answer, units.for_subject(subject))
