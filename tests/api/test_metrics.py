"""GET /metrics: Prometheus text, requests counted and timed by route template, not raw path."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from tests.support import bearer


def _samples(client: TestClient) -> dict[str, list[Any]]:
    response = client.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    return {f.name: f.samples for f in text_string_to_metric_families(response.text)}


def _count(samples: dict[str, list[Any]], **labels: str) -> float:
    return sum(
        s.value
        for s in samples["bodycomp_http_requests"]
        if s.name.endswith("_total") and all(s.labels.get(k) == v for k, v in labels.items())
    )


def test_requests_are_counted_by_route_template(
    client: TestClient,
    subject: dict[str, Any],
    other_subject: dict[str, Any],
    clinician_token: str,
    other_clinician_token: str,
) -> None:
    template = "/v1/subjects/{subject_id}/days"
    before = _samples(client)
    client.get(f"/v1/subjects/{subject['id']}/days", headers=bearer(clinician_token))
    client.get(f"/v1/subjects/{other_subject['id']}/days", headers=bearer(other_clinician_token))
    client.get(f"/v1/subjects/{subject['id']}/days", headers=bearer(other_clinician_token))
    client.get("/no/such/path/42")
    after = _samples(client)
    ok = {"method": "GET", "route": template, "status": "2xx"}
    assert _count(after, **ok) - _count(before, **ok) == 2
    missing = {"method": "GET", "route": template, "status": "4xx"}
    assert _count(after, **missing) - _count(before, **missing) == 1
    assert _count(after, route="unmatched") - _count(before, route="unmatched") == 1
    routes = {s.labels.get("route") for s in after["bodycomp_http_requests"]}
    assert not any(subject["id"] in (r or "") for r in routes)  # no raw path, no ids

    latency = after["bodycomp_http_request_duration_seconds"]
    counted = [
        s for s in latency
        if s.name.endswith("_count") and s.labels == {"method": "GET", "route": template}
    ]  # fmt: skip
    assert counted
    assert counted[0].value >= 3
