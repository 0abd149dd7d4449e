"""Principals and tokens: admins create clinicians and their tokens, clinicians mint device
tokens for their subjects, and anyone may revoke what is theirs."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Response, status
from fastapi.responses import JSONResponse

from app.deps import (
    AdminDep,
    ClinicianDep,
    IdempotencyKey,
    OwnedSubjectDep,
    PrincipalDep,
    SessionDep,
    SessionRoute,
    SettingsDep,
    get_principal,
    replay_response,
)
from app.errors import SecretAlreadyIssued
from app.schemas.problem import AUTH, BODY, problems
from app.schemas.token import (
    DeviceTokenCreate,
    PrincipalCreate,
    PrincipalRead,
    TokenCreate,
    TokenCreated,
)
from app.services import auth, idempotency

router = APIRouter(
    route_class=SessionRoute, prefix="/v1", tags=["auth"], dependencies=[Depends(get_principal)]
)


def _refuse_secret_replay(claim: idempotency.Claim | None) -> None:
    if claim is not None and claim.replay is not None:
        token_id = claim.replay.body.get("id") if isinstance(claim.replay.body, dict) else None
        raise SecretAlreadyIssued(
            "A token was already issued for this Idempotency-Key and its secret is shown only "
            "once; revoke it and create a new one.",
            token_id=token_id,
        )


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
    claim = idempotency.claim(session, admin.id, None, idempotency_key, "principals", payload)
    if claim is not None and claim.replay is not None:
        return replay_response(claim.replay)
    return auth.create_clinician(session, admin, payload, claim)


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
    claim = idempotency.claim(session, admin.id, None, idempotency_key, "tokens", payload)
    _refuse_secret_replay(claim)
    return auth.mint_token(session, admin, payload, settings.token_lifetime_days, claim)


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
    claim = idempotency.claim(
        session, clinician.id, subject.id, idempotency_key, "device-tokens", body
    )
    _refuse_secret_replay(claim)
    return auth.mint_device_token(
        session, clinician, subject, body, settings.token_lifetime_days, claim
    )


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
