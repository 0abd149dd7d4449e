"""Reasons with every recommendation, over HTTP: stored with the record when it is issued,
returned wherever it is (day writes, the recommendation, the history), the same on every read,
and sentences made from them when read (issue 32, item 3)."""

from __future__ import annotations

import csv
import io
import uuid
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.core import explanation, reasons
from app.core.vocabulary import REASON_CODES
from app.db import models
from app.schemas.estimate import RecommendationRead
from tests.support import bearer, planned_subject


def _day(subject: dict[str, Any], k: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=k)).isoformat()


def _put(client: TestClient, token: str, subject: dict[str, Any], k: int, **log: Any) -> Any:
    url = f"/v1/subjects/{subject['id']}/days/{_day(subject, k)}"
    response = client.put(url, json=log, headers=bearer(token))
    assert response.status_code == 200, response.text
    return response.json()


def _logged(client: TestClient, token: str, days: int = 8) -> tuple[dict[str, Any], Any]:
    """A subject who logs ``days`` days under-reporting: the weight holds on 1900 kcal/day
    logged against a 2300 kcal/day maintenance."""
    subject = planned_subject(client, token)
    body = None
    for k in range(1, days + 1):
        body = _put(client, token, subject, k, weight_kg=100.0 - 0.02 * k,
                    energy_intake_kcal=1900.0, activity_delta=1.0)  # fmt: skip
    return subject, body


def _codes(rec: dict[str, Any]) -> list[str]:
    return [r["code"] for r in rec["reasons"]]


def _figures(rec: dict[str, Any], code: str) -> dict[str, float]:
    (found,) = [r["figures"] for r in rec["reasons"] if r["code"] == code]
    return found  # type: ignore[no-any-return]


def _stored(db_session: Session, rec_id: str) -> models.Recommendation:
    return db_session.scalars(
        select(models.Recommendation).where(models.Recommendation.id == uuid.UUID(rec_id))
    ).one()


def test_a_day_write_returns_reasons_stored_with_the_record_and_read_back_the_same(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    subject, body = _logged(client, clinician_token)
    rec = body["recommendation"]
    codes = _codes(rec)
    assert codes[0] == rec["status"]
    assert {"expenditure", "intake_correction", "distance_to_plan"} <= set(codes)
    # the figures are the record's own
    assert _figures(rec, "intake_correction")["intake_bias_kcal"] == rec["intake_bias_kcal"]
    assert _figures(rec, "intake_correction")["energy_intake_kcal"] == rec["energy_intake_kcal"]
    distance = _figures(rec, "distance_to_plan")
    assert distance["output_kg"] == rec["output_kg"]
    assert distance["reference_kg"] == rec["reference_kg"]
    assert distance["distance_kg"] == pytest.approx(rec["output_kg"] - rec["reference_kg"],
                                                    abs=2e-3)  # fmt: skip
    # the weight holds on 1900 logged: the body takes in more than is logged
    assert rec["intake_bias_kcal"] > explanation.BIAS_TOLD_KCAL
    assert _figures(rec, "expenditure")["expenditure_kcal"] > rec["energy_intake_kcal"]
    assert rec["explanation"].startswith("Your log seems to miss about")
    # the record as stored: its reasons, and the sentences made from them
    row = _stored(db_session, rec["id"])
    assert [r["code"] for r in row.reasons or []] == codes
    assert explanation.explain(reasons.from_json(row.reasons)) == rec["explanation"]
    base = f"/v1/subjects/{subject['id']}"
    again = client.get(f"{base}/recommendation", headers=bearer(clinician_token)).json()
    assert again["id"] == rec["id"]
    assert again["reasons"] == rec["reasons"]
    assert again["explanation"] == rec["explanation"]
    history = client.get(f"{base}/recommendations", headers=bearer(clinician_token)).json()
    (listed,) = [r for r in history["items"] if r["id"] == rec["id"]]
    assert listed == again


def test_a_batch_write_returns_the_reasons_of_its_recommendation(
    client: TestClient, clinician_token: str
) -> None:
    subject = planned_subject(client, clinician_token)
    days = [{"date": _day(subject, k), "weight_kg": 100.0 - 0.02 * k,
             "energy_intake_kcal": 1900.0, "activity_delta": 1.0} for k in range(1, 6)]  # fmt: skip
    response = client.post(
        f"/v1/subjects/{subject['id']}/days", json={"days": days}, headers=bearer(clinician_token)
    )
    assert response.status_code == 200, response.text
    rec = response.json()["recommendation"]
    assert _codes(rec)[0] == rec["status"]
    assert "expenditure" in _codes(rec)
    assert rec["explanation"]
    read = client.get(f"/v1/subjects/{subject['id']}/recommendation",
                      headers=bearer(clinician_token)).json()  # fmt: skip
    assert (read["id"], read["reasons"]) == (rec["id"], rec["reasons"])


def test_a_bound_that_held_is_a_reason_with_its_figure(
    client: TestClient, clinician_token: str
) -> None:
    # about a quarter of a loss is lean in the model, above a 10% goal: no loss, intake at the
    # plan's maximum, no activity
    subject = planned_subject(client, clinician_token, max_lean_fraction_of_loss=0.1)
    rec = _put(client, clinician_token, subject, 1, weight_kg=100.0,
               energy_intake_kcal=2300.0, activity_delta=0.0)["recommendation"]  # fmt: skip
    assert {"max_lean_fraction_of_loss", "ei_max", "delta_min"} <= set(rec["active_bounds"])
    assert _codes(rec)[1 : 1 + len(rec["active_bounds"])] == rec["active_bounds"]
    assert _figures(rec, "max_lean_fraction_of_loss") == {"max_lean_fraction_of_loss_fraction": 0.1}
    assert _figures(rec, "ei_max") == {"energy_intake_kcal": 2300.0}
    assert _figures(rec, "delta_min") == {"activity_delta": 0.0, "physical_activity_kcal": 0.0}
    assert rec["explanation"] == (
        "More loss now would cost too much lean tissue, so the advice holds your weight. "
        "Intake stays at the high end allowed today, 2,300 kcal a day."
    )


def test_stale_advice_says_how_long_nothing_was_logged(
    client: TestClient, clinician_token: str
) -> None:
    subject, _ = _logged(client, clinician_token, days=5)
    response = client.get(
        f"/v1/subjects/{subject['id']}/recommendation",
        params={"date": _day(subject, 15)},
        headers=bearer(clinician_token),
    )
    assert response.status_code == 200, response.text
    rec = response.json()
    assert rec["status"] == "stale"
    # day 15's advice, the latest log on day 5: days 6 to 14 unlogged
    assert rec["reasons"][0] == {"code": "stale", "figures": {"days_since_log": 9.0}}
    assert rec["explanation"].startswith("Nothing was logged for 9 days, so this repeats")


def test_days_without_logs_before_the_advice_are_a_reason(
    client: TestClient, clinician_token: str
) -> None:
    subject, _ = _logged(client, clinician_token, days=5)
    rec = client.get(
        f"/v1/subjects/{subject['id']}/recommendation",
        params={"date": _day(subject, 9)},
        headers=bearer(clinician_token),
    ).json()
    assert rec["status"] != "stale"
    assert _figures(rec, "days_unlogged") == {"days": 3.0}


def test_a_flagged_weigh_in_is_a_reason(client: TestClient, clinician_token: str) -> None:
    subject, _ = _logged(client, clinician_token)
    body = _put(client, clinician_token, subject, 9, weight_kg=102.5,
                energy_intake_kcal=1900.0, activity_delta=1.0)  # fmt: skip
    (flag,) = body["estimate"]["flags"]
    rec = body["recommendation"]
    assert _figures(rec, flag)["weight_score_sd"] == pytest.approx(
        body["estimate"]["weight_score_sd"], rel=1e-12
    )
    assert rec["explanation"].startswith("Your last weigh-in")


def test_a_device_token_reads_the_reasons_of_itsplanned_subject(
    client: TestClient, clinician_token: str, device_token: str, subject: dict[str, Any]
) -> None:
    _put(client, device_token, subject, 1, weight_kg=99.0, energy_intake_kcal=2000.0)
    url = f"/v1/subjects/{subject['id']}/recommendation"
    seen = client.get(url, headers=bearer(device_token))
    assert seen.status_code == 200, seen.text
    rec = seen.json()
    assert rec["reasons"]
    assert rec["explanation"]
    assert client.get(url, headers=bearer(clinician_token)).json() == rec


def test_a_record_issued_before_reasons_were_stored_reads_without_them(
    client: TestClient, clinician_token: str, db_session: Session, app: FastAPI
) -> None:
    subject, body = _logged(client, clinician_token, days=2)
    row = _stored(db_session, body["recommendation"]["id"])
    columns = {c.name: getattr(row, c.name) for c in models.Recommendation.__table__.columns}
    old = models.Recommendation(
        **{**columns, "id": uuid.uuid4(), "version": row.version + 1, "reasons": None}
    )
    db_session.add(old)
    db_session.commit()
    history = client.get(f"/v1/subjects/{subject['id']}/recommendations",
                         headers=bearer(clinician_token)).json()  # fmt: skip
    (listed,) = [r for r in history["items"] if r["id"] == str(old.id)]
    assert listed["reasons"] == []
    assert listed["explanation"] == ""


def test_the_csv_export_lists_the_reason_codes_and_the_explanation(
    client: TestClient, clinician_token: str
) -> None:
    subject, body = _logged(client, clinician_token, days=3)
    response = client.get(f"/v1/subjects/{subject['id']}/recommendations",
                          params={"format": "csv"}, headers=bearer(clinician_token))  # fmt: skip
    assert response.status_code == 200, response.text
    rows = list(csv.DictReader(io.StringIO(response.text)))
    last = rows[-1]
    assert last["reasons"] == ";".join(_codes(body["recommendation"]))
    assert last["explanation"] == body["recommendation"]["explanation"]


def test_the_schema_documents_the_reasons_and_its_example_is_generated() -> None:
    schema = RecommendationRead.model_json_schema()
    assert schema["properties"]["reasons"]["description"]
    assert schema["properties"]["explanation"]["description"]
    assert schema["$defs"]["Reason"]["properties"]["code"]["enum"] == list(REASON_CODES)
    (example,) = schema["examples"]
    stored = reasons.from_json(example["reasons"])
    assert explanation.explain(stored) == example["explanation"]


def test_the_explanation_is_made_in_the_units_asked(
    client: TestClient, clinician_token: str
) -> None:
    subject, body = _logged(client, clinician_token)
    rec = body["recommendation"]
    bias = _figures(rec, "intake_correction")["intake_bias_kcal"]
    url = f"/v1/subjects/{subject['id']}/recommendation"
    got = client.get(url, params={"units": "lb,kJ"}, headers=bearer(clinician_token)).json()
    assert [r["code"] for r in got["reasons"]] == _codes(rec)
    assert f"{round(bias * 4.184 / 50) * 50:,.0f} kJ" in got["explanation"]
    assert "kcal" not in got["explanation"]
    # the figures behind the sentences are named in the units asked too
    figures = next(r["figures"] for r in got["reasons"] if r["code"] == "intake_correction")
    assert "intake_bias_kj" in figures
    si = client.get(url, headers=bearer(clinician_token)).json()
    assert si["explanation"] == rec["explanation"]
