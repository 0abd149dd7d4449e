"""Responses the routes build themselves: a model serialised once, an idempotent replay."""

from __future__ import annotations

from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel

from app.services.idempotency import Replay


def model_response(model: BaseModel, status_code: int = 200) -> Response:
    """``model`` as its JSON response, serialised once (the route keeps ``response_model`` for
    the docs; returning the model would have FastAPI validate it again)."""
    return Response(model.model_dump_json(), status_code=status_code, media_type="application/json")


def replay_response(replay: Replay) -> JSONResponse:
    """The stored response of an earlier request with the same Idempotency-Key: its status,
    body and headers (``Location``, ``ETag``)."""
    headers = {**replay.headers, "Idempotent-Replayed": "true"}
    return JSONResponse(replay.body, status_code=replay.status_code, headers=headers)
