"""Principals and bearer tokens. A token's secret appears once, in the creation response."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Annotated, Literal

from pydantic import ConfigDict, Field, Strict

from app.schemas.common import InputModel, LineText, ReadModel, WholeNumber

Name = Annotated[LineText, Field(min_length=1, max_length=200)]
LifetimeDays = Annotated[
    int,
    Strict(),
    Field(ge=1, le=3650, description="Days until the token expires (whole number)"),
    WholeNumber,
]


class PrincipalCreate(InputModel):
    """A new clinician."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"name": "Dr. Ada Example"}]})

    name: Name


class PrincipalRead(ReadModel):
    id: uuid.UUID
    name: str
    role: Literal["admin", "clinician", "device"]
    created_at: datetime


class TokenCreate(InputModel):
    """A token for an admin or clinician principal."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"principal_id": "0b6f2f0e-8a1c-4c53-9a43-7c7b1d1f3a10", "expires_in_days": 90}
            ]
        }
    )

    principal_id: uuid.UUID
    expires_in_days: LifetimeDays | None = None


class DeviceTokenCreate(InputModel):
    """A token for the subject's device (phone app); it may only log and read its subject."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"name": "phone", "expires_in_days": 365}]}
    )

    name: Name = "device"
    expires_in_days: LifetimeDays | None = None


class TokenCreated(ReadModel):
    """The new token; ``token`` is the secret, shown only here."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "8e1d2c3b-4a59-4f6e-8d7c-6b5a49382716",
                    "principal_id": "0b6f2f0e-8a1c-4c53-9a43-7c7b1d1f3a10",
                    "role": "device",
                    "token": "bct_3q2...",
                    "created_at": "2026-01-01T08:00:00Z",
                    "expires_at": "2027-01-01T08:00:00Z",
                }
            ]
        }
    )

    id: uuid.UUID
    principal_id: uuid.UUID
    role: Literal["admin", "clinician", "device"]
    token: str
    created_at: datetime
    expires_at: datetime | None
