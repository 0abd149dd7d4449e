"""Webhook endpoints and their deliveries (decision 0041): an admin's endpoint hears
every subject's events, a clinician's those of its own subjects."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Depends, Path, Query, Response, status

from app.api.listing import PageDep
from app.deps import SessionDep, SettingsDep, StaffDep, get_principal
from app.schemas.common import Page
from app.schemas.problem import AUTH, BODY, problems
from app.schemas.webhook import (
    DeliveryRead,
    DeliveryState,
    EndpointCreate,
    EndpointCreated,
    EndpointRead,
)
from app.services import webhooks

router = APIRouter(prefix="/v1/webhooks", tags=["webhooks"], dependencies=[Depends(get_principal)])

EndpointId = Annotated[uuid.UUID, Path(description="The endpoint's id")]
DeliveryId = Annotated[uuid.UUID, Path(description="The delivery's id")]


@router.post(
    "/endpoints",
    summary="Register a webhook endpoint",
    status_code=status.HTTP_201_CREATED,
    response_model=EndpointCreated,
    responses=problems(*AUTH, *BODY, 503),
)
def create_webhook_endpoint(
    payload: EndpointCreate, principal: StaffDep, session: SessionDep, settings: SettingsDep
) -> EndpointCreated:
    """The signing secret is in this response only; it is stored encrypted."""
    return webhooks.register(session, principal, payload, settings.webhook_key)


@router.get(
    "/endpoints",
    summary="List webhook endpoints",
    response_model=Page[EndpointRead],
    responses=problems(*AUTH, 422),
)
def list_webhook_endpoints(
    principal: StaffDep, session: SessionDep, page: PageDep
) -> Page[EndpointRead]:
    """An admin's list holds every endpoint, a clinician's its own; never a secret."""
    return webhooks.list_endpoints(session, principal, page.limit, page.offset)


@router.delete(
    "/endpoints/{endpoint_id}",
    summary="Delete a webhook endpoint",
    status_code=status.HTTP_204_NO_CONTENT,
    responses=problems(*AUTH, 404, 422),
)
def delete_webhook_endpoint(
    endpoint_id: EndpointId, principal: StaffDep, session: SessionDep
) -> Response:
    """With its deliveries, sent or not."""
    webhooks.delete_endpoint(session, principal, endpoint_id)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get(
    "/deliveries",
    summary="List webhook deliveries",
    response_model=Page[DeliveryRead],
    responses=problems(*AUTH, 422),
)
def list_webhook_deliveries(
    principal: StaffDep,
    session: SessionDep,
    page: PageDep,
    state: Annotated[
        DeliveryState | None, Query(description="Only deliveries in this state")
    ] = None,
) -> Page[DeliveryRead]:
    """Newest first: an admin's list holds every endpoint's, a clinician's its endpoints'."""
    return webhooks.list_deliveries(session, principal, state, page.limit, page.offset)


@router.post(
    "/deliveries/{delivery_id}/replay",
    summary="Replay a dead webhook delivery",
    response_model=DeliveryRead,
    responses=problems(*AUTH, 404, 409, 422),
)
def replay_webhook_delivery(
    delivery_id: DeliveryId, principal: StaffDep, session: SessionDep
) -> DeliveryRead:
    """Due again now with its tries counted afresh, under the same event id (`webhook-id`)."""
    return webhooks.replay(session, principal, delivery_id)
