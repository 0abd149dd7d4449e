"""Responses the routes build themselves: an idempotent replay (those with figures in units:
app.api.units)."""

from __future__ import annotations

from fastapi.responses import JSONResponse

from app.services.idempotency import Replay


def replay_response(replay: Replay) -> JSONResponse:
    """The stored response of an earlier request with the same Idempotency-Key: its status,
    body and headers (``Location``, ``ETag``)."""
    headers = {**replay.headers, "Idempotent-Replayed": "true"}
    return JSONResponse(replay.body, status_code=replay.status_code, headers=headers)
