"""The RFC 9457 problem document, and the ``responses=`` entries routes list in OpenAPI."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field


class ProblemError(BaseModel):
    loc: list[str | int]
    msg: str


class Problem(BaseModel):
    """An error response (``application/problem+json``)."""

    type: str = Field(examples=["/problems/validation-error"])
    title: str = Field(examples=["Request validation failed"])
    status: int = Field(examples=[422])
    detail: str = Field(examples=["body.weight_kg: Input should be less than or equal to 400"])
    instance: str = Field(examples=["/v1/subjects/3f1c.../days/2026-01-05"])
    request_id: str | None = Field(default=None, examples=["5b0c0b6f0e1e4e7c9a4e3c2d1b0a9f8e"])
    errors: list[ProblemError] | None = None
    field: str | None = None


_DESCRIPTIONS = {
    401: "Missing, invalid, expired or revoked bearer token",
    403: "The caller's role may not use this route",
    404: "No such resource for this caller",
    409: "Conflict (already exists, or a request with this Idempotency-Key is in flight)",
    412: "If-Match does not match the current ETag",
    413: "Request body too large",
    415: "The body is not JSON (send application/json)",
    422: "Invalid request (fields named in `errors`)",
    428: "A plan change without If-Match (send the ETag from a GET)",
    500: "Unexpected error (quote the request id)",
    503: "Not ready",
}

PROBLEM_REF = {"$ref": "#/components/schemas/Problem"}


def problems(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries for the given problem statuses (always with 500)."""
    return {
        status: {
            "description": _DESCRIPTIONS[status],
            "content": {"application/problem+json": {"schema": PROBLEM_REF}},
        }
        for status in sorted({*statuses, 500})
    }


AUTH = (401, 403)
BODY = (413, 415, 422)
