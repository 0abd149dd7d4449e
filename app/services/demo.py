"""Use case: a demo clinician, its token and a subject with simulated days, for a first look."""

from __future__ import annotations

import uuid
from dataclasses import replace
from datetime import UTC, datetime, timedelta

import numpy as np
from sqlalchemy.orm import Session

from app.core.allocation import Allocator
from app.core.scenarios import configure
from app.core.simulation import run
from app.db import repository
from app.db.models import Principal, Subject
from app.schemas.day import DayPut
from app.schemas.measurement import MeasurementCreate
from app.schemas.subject import SubjectCreate
from app.services import auth, logs, subjects
from app.services.idempotency import Replay

DEMO_DAYS = 120
DEMO_DXA_DAYS = (0, 90)


def create_demo(
    session: Session,
    allocator: Allocator,
    days: int = DEMO_DAYS,
    token_lifetime: timedelta | None = None,
) -> tuple[str, str]:
    """Create the demo data and return ``(token, subject_id)``; the token lasts
    ``token_lifetime`` (None: never expires).

    The subject is the paper's 100 kg body on an allocation plan to 70 kg in 500 days; its
    ``days`` days of weigh-ins, intake and activity come from the closed-loop simulator with the
    paper's disturbances (seed 0), with DXA results on days 0 and 90, ending yesterday.
    """
    principal, token = auth.create_token(session, "clinician", "demo-clinician", token_lifetime)
    principal_id = principal.id
    today = datetime.now(UTC).date()
    base = today - timedelta(days=days)
    cfg = configure("allocation-fl", horizon_days=500)
    cfg = replace(cfg, duration_days=days + 1, x_hat0=cfg.x0)
    sim = run(cfg, np.random.default_rng(0))
    noise = np.random.default_rng(1)
    payload = SubjectCreate.model_validate(
        {
            "external_id": f"demo-{uuid.uuid4().hex[:8]}",
            "sex": "male",
            "birth_date": "1980-05-01",
            "height_cm": 180.0,
            "baseline": {
                "date": base.isoformat(),
                "weight_kg": 100.0,
                "fat_mass_kg": 30.0,
                "lean_mass_kg": 45.0,
                "ecf_kg": 25.0,
                "energy_intake_kcal": 3500.0,
                "activity_delta": 0.0,
            },
            "plan": {
                "output": "body_mass",
                "controller": "allocation_fl",
                "target_kg": 70.0,
                "target_date": (base + timedelta(days=500)).isoformat(),
            },
        }
    )
    owner = repository.get_principal(session, principal_id)
    assert owner is not None
    created = subjects.create_subject(session, owner, payload, None)
    assert not isinstance(created, Replay), "no Idempotency-Key, no replay"
    subject_id = created[0].id
    # Day by day, as the phone app posts them: each write issues the next day's
    # recommendation, so the demo has a daily record of them.
    for k in range(days):
        subject, owner = _load(session, subject_id, principal_id)
        log = DayPut(
            weight_kg=round(float(sim.x[k].sum() + 0.1 * noise.random()), 2),
            energy_intake_kcal=round(float(sim.energy_intake[k])),
            activity_delta=round(float(sim.delta[k]), 2),
        )
        logs.put_day(session, owner, subject, base + timedelta(days=k), log, allocator)
    for k in DEMO_DXA_DAYS:
        if k >= days:
            continue
        subject, owner = _load(session, subject_id, principal_id)
        dxa = MeasurementCreate(
            date=base + timedelta(days=k), method="dxa", fat_mass_kg=round(float(sim.x[k, 0]), 2)
        )
        logs.add_measurement(session, owner, subject, dxa, allocator, None)
    return token, str(subject_id)


def _load(
    session: Session, subject_id: uuid.UUID, principal_id: uuid.UUID
) -> tuple[Subject, Principal]:
    subject = repository.get_subject(session, subject_id)
    owner = repository.get_principal(session, principal_id)
    if subject is None or owner is None:
        raise LookupError("the demo subject vanished while it was being filled")
    return subject, owner
