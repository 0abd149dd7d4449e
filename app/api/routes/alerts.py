"""Alerts a clinician can act on (issue 31 item 2): the inbox, acknowledging and resolving, and
a subject's rule overrides."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query

from app.api.listing import PageDep
from app.core.alerts import Rule
from app.deps import (
    ClinicianDep,
    OwnedSubjectDep,
    PrincipalDep,
    SessionDep,
    SettingsDep,
    get_principal,
)
from app.errors import Forbidden
from app.schemas.alert import AlertRead, AlertRulesPut, AlertRulesRead, AlertState
from app.schemas.common import Page
from app.schemas.problem import AUTH, BODY, problems
from app.services import alerts

router = APIRouter(prefix="/v1", tags=["alerts"], dependencies=[Depends(get_principal)])
AlertId = Annotated[uuid.UUID, Path(description="The alert's id")]


@router.get(
    "/alerts",
    summary="List alerts (a clinician's subjects; an admin: every subject)",
    response_model=Page[AlertRead],
    responses=problems(*AUTH, 404, 422),
)
def list_alerts(
    principal: PrincipalDep,
    session: SessionDep,
    page: PageDep,
    state: Annotated[
        list[AlertState] | None, Query(description="Only these states (repeatable)")
    ] = None,
    rule: Annotated[list[Rule] | None, Query(description="Only these rules (repeatable)")] = None,
    subject_id: Annotated[
        uuid.UUID | None, Query(description="Only this subject's (404 outside your reach)")
    ] = None,
) -> Page[AlertRead]:
    """Newest raised first. A clinician sees its own subjects' alerts, an admin every one's;
    devices none (403)."""
    if principal.role == "device":
        raise Forbidden("Devices do not read alerts.")
    return alerts.list_alerts(
        session, principal, state or [], rule or [], subject_id, page.limit, page.offset
    )


@router.post(
    "/alerts/{alert_id}/acknowledge",
    summary="Acknowledge an alert",
    response_model=AlertRead,
    responses=problems(*AUTH, 404, 409, 422),
)
def acknowledge_alert(alert_id: AlertId, clinician: ClinicianDep, session: SessionDep) -> AlertRead:
    """`open` -> `acknowledged`, with who and when; audited. Again: the same answer. A
    resolved alert: 409."""
    return alerts.acknowledge(session, clinician, alert_id)


@router.post(
    "/alerts/{alert_id}/resolve",
    summary="Resolve an alert by hand",
    response_model=AlertRead,
    responses=problems(*AUTH, 404, 422),
)
def resolve_alert(alert_id: AlertId, clinician: ClinicianDep, session: SessionDep) -> AlertRead:
    """`resolved` with `resolution: by_hand`, who and when; audited. The rules raise nothing
    more for the same episode. Again: the same answer."""
    return alerts.resolve(session, clinician, alert_id)


@router.get(
    "/subjects/{subject_id}/alert-rules",
    summary="A subject's alert rules",
    response_model=AlertRulesRead,
    responses=problems(*AUTH, 404, 422),
)
def get_alert_rules(
    subject: OwnedSubjectDep, session: SessionDep, settings: SettingsDep
) -> AlertRulesRead:
    """The deployment's defaults (`APP_ALERT_*`), the subject's overrides and the effective
    settings."""
    return alerts.get_rules(session, subject, settings)


@router.put(
    "/subjects/{subject_id}/alert-rules",
    summary="Replace a subject's alert-rule overrides",
    response_model=AlertRulesRead,
    responses=problems(*AUTH, 404, *BODY),
)
def put_alert_rules(
    payload: AlertRulesPut,
    subject: OwnedSubjectDep,
    clinician: ClinicianDep,
    session: SessionDep,
    settings: SettingsDep,
) -> AlertRulesRead:
    """What is sent replaces the stored overrides (`{}` clears them); the subject's alerts are
    re-evaluated under the new settings in the same transaction. Audited."""
    return alerts.put_rules(session, clinician, subject, payload, settings)
