"""Principals and tokens: admins create clinicians and their tokens, clinicians mint device
tokens for their subjects, and anyone may revoke what is theirs."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Response, status
from fastapi.responses import JSONResponse

from app.api.listing import PageDep
from app.api.responses import replay_response
from app.deps import (
    AdminDep,
    ClinicianDep,
    IdempotencyKey,
    OwnedSubjectDep,
    PrincipalDep,
    SessionDep,
    SettingsDep,
    get_principal,
)
from app.schemas.common import Page
from app.schemas.problem import AUTH, BODY, problems
from app.schemas.token import (
    DeviceTokenCreate,
    PrincipalCreate,
    PrincipalRead,
    TokenCreate,
    TokenCreated,
    TokenRead,
)
from app.services import auth
from app.services.idempotency import Replay

router = APIRouter(prefix="/v1", tags=["auth"], dependencies=[Depends(get_principal)])


@router.post(
    "/principals",
    summary="Create a clinician (admin)",
    status_code=status.HTTP_201_CREATED,
    response_model=PrincipalRead,
    responses=problems(*AUTH, 409, *BODY),
)
def create_principal(
    payload: PrincipalCreate,
    admin: AdminDep,
    session: SessionDep,
    idempotency_key: IdempotencyKey = None,
) -> PrincipalRead | JSONResponse:
    """Then give it a token with POST /v1/tokens."""
    answer = auth.create_clinician(session, admin, payload, idempotency_key)
    if isinstance(answer, Replay):
        return replay_response(answer)
    return answer


@router.get(
    "/principals",
    summary="List every principal (admin)",
    response_model=Page[PrincipalRead],
    responses=problems(*AUTH, 422),
)
def list_principals(admin: AdminDep, session: SessionDep, page: PageDep) -> Page[PrincipalRead]:
    """Admins, clinicians and devices, oldest first; one page."""
    return auth.list_principals(session, page.limit, page.offset)


@router.get(
    "/tokens",
    summary="List tokens (admin)",
    response_model=Page[TokenRead],
    responses=problems(*AUTH, 422),
)
def list_tokens(
    admin: AdminDep,
    session: SessionDep,
    page: PageDep,
    principal_id: Annotated[
        uuid.UUID | None, Query(description="Only this principal's tokens")
    ] = None,
) -> Page[TokenRead]:
    """Oldest first, revoked and expired ones too; never a secret or its hash."""
    return auth.list_tokens(session, principal_id, page.limit, page.offset)


@router.post(
    "/tokens",
    summary="Issue a token to an admin or clinician (admin)",
    status_code=status.HTTP_201_CREATED,
    response_model=TokenCreated,
    responses=problems(*AUTH, 409, *BODY),
)
def create_token(
    payload: TokenCreate,
    admin: AdminDep,
    session: SessionDep,
    settings: SettingsDep,
    idempotency_key: IdempotencyKey = None,
) -> TokenCreated:
    """The secret is in this response only; it is stored hashed."""
    days = settings.token_lifetime_days
    return auth.mint_token(session, admin, payload, days, idempotency_key)


@router.post(
    "/subjects/{subject_id}/device-tokens",
    summary="Issue a device token for one subject (its clinician)",
    status_code=status.HTTP_201_CREATED,
    response_model=TokenCreated,
    responses=problems(*AUTH, 404, 409, *BODY),
)
def create_device_token(
    subject: OwnedSubjectDep,
    clinician: ClinicianDep,
    session: SessionDep,
    settings: SettingsDep,
    payload: DeviceTokenCreate | None = None,
    idempotency_key: IdempotencyKey = None,
) -> TokenCreated:
    """The device may log days and DXA for this subject and read its estimates and
    recommendations, nothing else. The secret is in this response only."""
    body = payload or DeviceTokenCreate()
    days = settings.token_lifetime_days
    return auth.mint_device_token(session, clinician, subject, body, days, idempotency_key)


@router.delete(
    "/tokens/{token_id}",
    summary="Revoke a token",
    status_code=status.HTTP_204_NO_CONTENT,
    responses=problems(401, 404, 422),
)
def revoke_token(
    token_id: Annotated[uuid.UUID, Path(description="The token's id")],
    principal: PrincipalDep,
    session: SessionDep,
) -> Response:
    """Admins revoke any token, clinicians their own and their devices', anyone its own."""
    auth.revoke_token(session, principal, token_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)
