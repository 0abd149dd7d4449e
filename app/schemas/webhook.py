"""Webhook endpoints and deliveries (decision 0041). A signing secret appears once, in
the registration's response."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Annotated, Any, Literal, get_args

from pydantic import AfterValidator, AnyHttpUrl, ConfigDict, Field, JsonValue, UrlConstraints

from app.schemas.common import InputModel, ReadModel

# The event types, in one place: a new one is one more name here (its producer calls
# app.services.webhooks.enqueue with it). recommendation.issued: a new recommendation
# version was stored; measurement.held: a DXA result was held for a clinician's confirmation.
EventType = Literal["recommendation.issued", "measurement.held", "alert.raised", "alert.resolved"]
EVENT_TYPES: tuple[str, ...] = get_args(EventType)
DeliveryState = Literal["pending", "delivered", "dead"]

MAX_URL_LENGTH = 2000


def _distinct(types: list[str]) -> list[str]:
    if len(set(types)) != len(types):
        raise ValueError("names an event type more than once")
    return types


def _stored_length(url: AnyHttpUrl) -> AnyHttpUrl:
    # the limit holds for the URL as stored: a host in Unicode or a path with spaces grows
    # when it is normalised (punycode, percent-encoding)
    length = len(str(url))
    if length > MAX_URL_LENGTH:
        raise ValueError(
            f"is {length} characters once normalised; at most {MAX_URL_LENGTH} are kept"
        )
    return url


EndpointUrl = Annotated[
    AnyHttpUrl,
    UrlConstraints(max_length=MAX_URL_LENGTH, allowed_schemes=["http", "https"]),
    AfterValidator(_stored_length),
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


_ENDPOINT_EXAMPLE: dict[str, JsonValue] = {
    "id": "5f0c5a43-6a55-4b0e-9d6e-0d3c8f8f1a21",
    "owner_id": "0b6f2f0e-8a1c-4c53-9a43-7c7b1d1f3a10",
    "url": "https://ehr.example/hooks/bodycomp",
    "event_types": ["measurement.held"],
    "created_at": "2026-12-30T09:00:00Z",
}
_DELIVERY_EXAMPLE: dict[str, JsonValue] = {
    "id": "8d2b8f37-0a42-4f7e-b2a8-3c9d3e0b7d11",
    "event_id": "msg_2f1d0c3b4a5e6f708192a3b4c5d6e7f8",
    "endpoint_id": "5f0c5a43-6a55-4b0e-9d6e-0d3c8f8f1a21",
    "subject_id": "3b7e1c9a-2d4f-4a6b-8c0e-1f2a3b4c5d6e",
    "event_type": "measurement.held",
    "payload": {
        "type": "measurement.held",
        "timestamp": "2026-12-30T09:00:00Z",
        "data": {"subject_id": "3b7e1c9a-2d4f-4a6b-8c0e-1f2a3b4c5d6e",
                 "measurement_id": "9c8b7a6d-5e4f-4a3b-2c1d-0e9f8a7b6c5d",
                 "date": "2026-12-30", "method": "dxa"},
    },
    "state": "dead",
    "attempts": 8,
    "next_attempt_at": "2026-12-31T02:00:00Z",
    "last_status_code": 500,
    "last_error": "answered 500",
    "created_at": "2026-12-30T09:00:00Z",
    "delivered_at": None,
}  # fmt: skip


class EndpointRead(ReadModel):
    """An endpoint; never its secret."""

    model_config = ConfigDict(json_schema_extra={"examples": [_ENDPOINT_EXAMPLE]})

    id: uuid.UUID = Field(description="The endpoint's id")
    owner_id: uuid.UUID = Field(
        description="The principal that registered it (an admin's hears every subject)"
    )
    url: str = Field(description="Where the events are POSTed")
    event_types: list[str] = Field(description="The event types it hears")
    created_at: datetime = Field(description="When it was registered")


class EndpointCreated(EndpointRead):
    """A new endpoint with its signing secret, shown this once."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{**_ENDPOINT_EXAMPLE, "secret": "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw"}]
        }
    )

    secret: str = Field(
        description="The Standard Webhooks signing secret (`whsec_` + base64): verify each "
        "delivery's `webhook-signature` with it. Shown only in this response."
    )


class DeliveryRead(ReadModel):
    """One event for one endpoint and how its delivery stands."""

    model_config = ConfigDict(json_schema_extra={"examples": [_DELIVERY_EXAMPLE]})

    id: uuid.UUID = Field(description="The delivery's id (replay it by this id)")
    event_id: str = Field(description="The event's id, sent as `webhook-id` (the same on retries)")
    endpoint_id: uuid.UUID = Field(description="The endpoint it is for")
    subject_id: uuid.UUID | None = Field(description="The subject the event is about")
    event_type: str = Field(description="The event's type")
    payload: dict[str, Any] = Field(description="The body sent: `type`, `timestamp`, `data`")
    state: DeliveryState = Field(
        description="pending: due (again) at `next_attempt_at`; delivered: a 2xx; dead: no "
        "2xx after the last try (replayable)"
    )
    attempts: int = Field(description="Tries so far (a replay counts afresh)")
    next_attempt_at: datetime = Field(description="When it is due (pending)")
    last_status_code: int | None = Field(description="The last try's HTTP status (None: none)")
    last_error: str | None = Field(description="What went wrong with the last try")
    created_at: datetime = Field(description="When the event was written")
    delivered_at: datetime | None = Field(description="When a 2xx answered")
