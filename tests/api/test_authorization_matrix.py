"""Object-level authorization, table-driven: every subject route x caller x object.

Objects are relative to the first clinician: its subject ("own"), the second clinician's
("other") and an id that does not exist ("unknown"). Another owner's subject is always 404,
never 403 and never data; a role's forbidden route is 403 whatever the object; no token or a
revoked one is 401. 21 routes x 7 callers x 3 objects = 441 cells per engine; the alert
routes, which name an alert rather than a subject, have their own table below.
"""

from __future__ import annotations

from datetime import date, timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.support import PROBLEM_JSON

UNKNOWN = "00000000-0000-4000-8000-000000000000"


def _day_body(baseline: str) -> dict[str, Any]:
    day = (date.fromisoformat(baseline) + timedelta(days=1)).isoformat()
    return {"days": [{"date": day, "weight_kg": 99.0}]}


def _dxa(baseline: str) -> dict[str, Any]:
    day = (date.fromisoformat(baseline) + timedelta(days=2)).isoformat()
    return {"date": day, "method": "dxa", "fat_mass_kg": 29.5}


def _fhir(baseline: str) -> dict[str, Any]:
    day = (date.fromisoformat(baseline) + timedelta(days=3)).isoformat()
    weight = {
        "resourceType": "Observation",
        "status": "final",
        "code": {"coding": [{"system": "http://loinc.org", "code": "29463-7"}]},
        "effectiveDateTime": day,
        "valueQuantity": {"value": 99.2, "system": "http://unitsofmeasure.org", "code": "kg"},
    }
    return {"resourceType": "Bundle", "type": "collection", "entry": [{"resource": weight}]}


# (name, method, path suffix, body factory(baseline date), success status, device may use)
ROUTES: list[tuple[str, str, str, Any, int, bool | None]] = [
    ("read", "GET", "", None, 200, False),
    ("patch", "PATCH", "", lambda b: {"height_cm": 175.0}, 200, False),
    ("delete", "DELETE", "", None, 204, False),
    ("put-day", "PUT", "/days/{baseline}", lambda b: {"weight_kg": 99.5}, 200, True),
    ("post-days", "POST", "/days", _day_body, 200, True),
    ("list-days", "GET", "/days", None, 200, False),
    ("post-dxa", "POST", "/measurements", _dxa, 201, True),
    ("list-dxa", "GET", "/measurements", None, 200, False),
    ("dxa-change", "GET", "/measurements/change", None, 200, False),
    ("device-token", "POST", "/device-tokens", lambda b: {"name": "p"}, 201, False),
    ("estimates", "GET", "/estimates", None, 200, True),
    ("estimate-change", "GET", "/estimates/change", None, 200, True),
    ("recommendation", "GET", "/recommendation", None, 200, True),
    ("recommendations", "GET", "/recommendations", None, 200, True),
    ("reference", "GET", "/reference", None, 200, True),
    ("forecast", "POST", "/forecast", lambda b: {"days": 5}, 200, False),
    ("fhir-export", "GET", "/fhir", None, 200, None),  # see READ_BY_FHIR_EXPORT
    ("fhir-import", "POST", "/fhir", _fhir, 200, True),
    ("audit", "GET", "/audit", None, 200, False),
    ("alert-rules", "GET", "/alert-rules", None, 200, False),
    ("put-alert-rules", "PUT", "/alert-rules", lambda b: {"no_weigh_in": {"days": 5}}, 200, False),
]
# The FHIR export carries the subject (birth date, external id), its days, its DXA results and
# its estimates: a role may export only if it may read each of those through its own route.
READ_BY_FHIR_EXPORT = ("read", "list-days", "list-dxa", "estimates")
_MAY_READ = {r[0]: r[5] for r in ROUTES}
ROUTES = [
    (*r[:5], all(_MAY_READ[name] for name in READ_BY_FHIR_EXPORT)) if r[0] == "fhir-export" else r
    for r in ROUTES
]
CALLERS = ["admin", "clinician", "other_clinician", "device", "other_device", "none", "revoked"]
OWNER = {"clinician": "own", "other_clinician": "other", "device": "own", "other_device": "other"}


def expected(caller: str, obj: str, route: tuple[str, str, str, Any, int, bool]) -> int:
    success, device_allowed = route[4], route[5]
    if caller in ("none", "revoked"):
        return 401
    if caller == "admin":
        return 403
    if caller.endswith("device") and not device_allowed:
        return 403
    return success if OWNER[caller] == obj else 404


@pytest.mark.parametrize("caller", CALLERS)
@pytest.mark.parametrize("route", ROUTES, ids=[r[0] for r in ROUTES])
def test_authorization_matrix(
    client: TestClient,
    callers: dict[str, dict[str, str]],
    subject: dict[str, Any],
    other_subject: dict[str, Any],
    caller: str,
    route: tuple[str, str, str, Any, int, bool],
) -> None:
    _, method, suffix, body, _, _ = route
    objects = {"unknown": UNKNOWN, "other": other_subject["id"], "own": subject["id"]}
    baseline = subject["baseline"]["date"]
    for obj, subject_id in objects.items():  # "own" last: a successful DELETE hides it
        url = f"/v1/subjects/{subject_id}{suffix.format(baseline=baseline)}"
        response = client.request(
            method, url, json=None if body is None else body(baseline), headers=callers[caller]
        )
        want = expected(caller, obj, route)
        assert response.status_code == want, (caller, obj, route[0], response.text)
        if want >= 400:
            assert response.headers["content-type"].startswith(PROBLEM_JSON)
            assert subject_id not in response.json()["detail"]


# The alert routes: (name, method, path of an alert id or a subject id, success status).
# Objects are the first clinician's subject's alert ("own"), the second's ("other") and an id
# that does not exist. The inbox is read by clinicians (their subjects') and admins (every
# subject's); acting on an alert is a clinician's, on its own subjects' alerts; devices have
# none of them.
ALERT_ROUTES = [
    ("list", "GET", "/v1/alerts?subject_id={subject}", 200),
    ("acknowledge", "POST", "/v1/alerts/{alert}/acknowledge", 200),
    ("resolve", "POST", "/v1/alerts/{alert}/resolve", 200),
]


def expected_for_alerts(caller: str, obj: str, route: tuple[str, str, str, int]) -> int:
    if caller in ("none", "revoked"):
        return 401
    if caller.endswith("device"):
        return 403
    if caller == "admin":
        if route[0] != "list":
            return 403
        return 404 if obj == "unknown" else route[3]
    return route[3] if OWNER[caller] == obj else 404


@pytest.mark.parametrize("caller", CALLERS)
@pytest.mark.parametrize("route", ALERT_ROUTES, ids=[r[0] for r in ALERT_ROUTES])
def test_alert_authorization_matrix(
    client: TestClient,
    callers: dict[str, dict[str, str]],
    subject: dict[str, Any],
    other_subject: dict[str, Any],
    caller: str,
    route: tuple[str, str, str, int],
) -> None:
    owners = {"own": (subject, "clinician"), "other": (other_subject, "other_clinician")}
    objects = {"unknown": (UNKNOWN, UNKNOWN)}
    for obj, (s, owner) in owners.items():
        base = s["baseline"]["date"]
        r = client.put(f"/v1/subjects/{s['id']}/days/{base}", json={"weight_kg": 100.0},
                       headers=callers[owner])  # fmt: skip
        assert r.status_code == 200, r.text
        listed = client.get("/v1/alerts", params={"subject_id": s["id"]}, headers=callers[owner])
        objects[obj] = (s["id"], listed.json()["items"][0]["id"])  # a no-weigh-in alert
    for obj, (subject_id, alert_id) in objects.items():
        url = route[2].format(subject=subject_id, alert=alert_id)
        response = client.request(route[1], url, headers=callers[caller])
        want = expected_for_alerts(caller, obj, route)
        assert response.status_code == want, (caller, obj, route[0], response.text)
        if want >= 400:
            assert response.headers["content-type"].startswith(PROBLEM_JSON)
            detail = response.json()["detail"]
            assert subject_id not in detail
            assert alert_id not in detail
        elif route[0] == "list":
            assert {a["subject_id"] for a in response.json()["items"]} == {subject_id}
