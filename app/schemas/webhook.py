"""Webhook endpoints and deliveries (decision on webhooks). A signing secret appears once, in
the registration's response."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Annotated, Any, Literal, get_args

from pydantic import AfterValidator, AnyHttpUrl, ConfigDict, Field, UrlConstraints

from app.schemas.common import InputModel, ReadModel

# The event types, in one place: a new one is one more name here (its producer calls
# app.services.webhooks.enqueue with it). recommendation.issued: a new recommendation
# version was stored; measurement.held: a DXA result was held for a clinician's confirmation.
EventType = Literal["recommendation.issued", "measurement.held"]
EVENT_TYPES: tuple[str, ...] = get_args(EventType)
DeliveryState = Literal["pending", "delivered", "dead"]

MAX_URL_LENGTH = 2000


def _distinct(types: list[str]) -> list[str]:
    if len(set(types)) != len(types):
        raise ValueError("names an event type more than once")
    return types


EndpointUrl = Annotated[
    AnyHttpUrl,
    UrlConstraints(max_length=MAX_URL_LENGTH, allowed_schemes=["http", "https"]),
    Field(description="Where the events are POSTed (http or https)"),
]


class EndpointCreate(InputModel):
    """A URL to hear events of the given types."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"url": "https://ehr.example/hooks/bodycomp", "event_types": ["measurement.held"]}
            ]
        }
    )

    url: EndpointUrl
    event_types: Annotated[
        list[EventType],
        Field(min_length=1, description="The event types the endpoint hears"),
        AfterValidator(_distinct),
    ]


class EndpointRead(ReadModel):
    """An endpoint; never its secret."""

    id: uuid.UUID
    owner_id: uuid.UUID
    url: str
    event_types: list[str]
    created_at: datetime


class EndpointCreated(EndpointRead):
    """A new endpoint with its signing secret, shown this once."""

    secret: str = Field(
        description="The Standard Webhooks signing secret (`whsec_` + base64): verify each "
        "delivery's `webhook-signature` with it. Shown only in this response."
    )


class DeliveryRead(ReadModel):
    """One event for one endpoint and how its delivery stands."""

    id: uuid.UUID
    event_id: str = Field(description="The event's id, sent as `webhook-id` (the same on retries)")
    endpoint_id: uuid.UUID
    subject_id: uuid.UUID | None
    event_type: str
    payload: dict[str, Any]
    state: DeliveryState
    attempts: int
    next_attempt_at: datetime
    last_status_code: int | None
    last_error: str | None
    created_at: datetime
    delivered_at: datetime | None
