"""Change in fat and lean a clinician can trust: between two DXA results, since baseline, and
between two estimates, with the least significant change (decision on change and LSC).

The subject's baseline is 30.0 kg fat, 45.0 kg lean (both measured). By hand with the default
precision (fat 0.45, lean 0.55 kg): fat LSC 2.77 x 0.45 = 1.2465 kg, 90% half-width 1.64485 x
sqrt(2) x 0.45 = 1.0468 kg; lean LSC 1.5235 kg, half-width 1.2794 kg. Responses round kg to
0.001, hence abs=1e-3.
"""

from __future__ import annotations

import math
from datetime import date, timedelta
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import update
from sqlalchemy.orm import Session

from app.db.models import Estimate
from app.settings import Settings
from tests.support import assert_problem, bearer, error_locs, subject_payload

KG = 1e-3  # the responses' rounding


def _day(subject: dict[str, Any], offset: int) -> str:
    return (date.fromisoformat(subject["baseline"]["date"]) + timedelta(days=offset)).isoformat()


def _dxa(client: TestClient, token: str, subject: dict[str, Any], offset: int, fat: float,
         lean: float | None) -> dict[str, Any]:  # fmt: skip
    body = {"date": _day(subject, offset), "method": "dxa", "fat_mass_kg": fat,
            "lean_mass_kg": lean}  # fmt: skip
    response = client.post(
        f"/v1/subjects/{subject['id']}/measurements", json=body, headers=bearer(token)
    )
    assert response.status_code == 201, response.text
    assert response.json()["status"] == "accepted", response.json()
    return dict(response.json())


def _change(client: TestClient, token: str, subject: dict[str, Any], **query: Any) -> Any:
    return client.get(
        f"/v1/subjects/{subject['id']}/measurements/change", params=query, headers=bearer(token)
    )


@pytest.fixture
def two_scans(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> list[dict[str, Any]]:
    return [
        _dxa(client, clinician_token, subject, 10, 29.0, 45.5),
        _dxa(client, clinician_token, subject, 20, 27.5, 45.8),
    ]


def test_a_fat_loss_beyond_the_lsc_is_a_loss_and_a_small_lean_gain_is_not_yet_detectable(
    client: TestClient, subject: dict[str, Any], clinician_token: str,
    two_scans: list[dict[str, Any]],
) -> None:  # fmt: skip
    response = _change(client, clinician_token, subject)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["precision"] == {"fat_mass_kg": 0.45, "lean_mass_kg": 0.55, "source": "deployment"}
    between = body["between"]
    assert [between["start"]["measurement_id"], between["end"]["measurement_id"]] == [
        two_scans[0]["id"], two_scans[1]["id"],
    ]  # fmt: skip
    fat, lean = between["fat_mass"], between["lean_mass"]
    # fat 29.0 -> 27.5: -1.5 kg, |-1.5| >= 1.2465
    assert fat["change_kg"] == pytest.approx(-1.5, abs=KG)
    assert fat["low_kg"] == pytest.approx(-1.5 - 1.0468, abs=KG)
    assert fat["high_kg"] == pytest.approx(-1.5 + 1.0468, abs=KG)
    assert fat["least_significant_change_kg"] == pytest.approx(1.2465, abs=KG)
    assert fat["verdict"] == "loss"
    # lean 45.5 -> 45.8: +0.3 kg < 1.5235
    assert lean["change_kg"] == pytest.approx(0.3, abs=KG)
    assert lean["low_kg"] == pytest.approx(0.3 - 1.2794, abs=KG)
    assert lean["least_significant_change_kg"] == pytest.approx(1.5235, abs=KG)
    assert lean["verdict"] == "not_yet_detectable"


def test_since_baseline_runs_from_the_baseline_figures_to_the_later_scan(
    client: TestClient, subject: dict[str, Any], clinician_token: str,
    two_scans: list[dict[str, Any]],
) -> None:  # fmt: skip
    since = _change(client, clinician_token, subject).json()["since_baseline"]
    assert since["start"] == {
        "date": subject["baseline"]["date"], "source": "baseline", "measurement_id": None,
        "fat_mass_kg": 30.0, "lean_mass_kg": 45.0,
    }  # fmt: skip
    assert since["end"]["measurement_id"] == two_scans[1]["id"]
    # fat 30.0 -> 27.5: -2.5 kg; lean 45.0 -> 45.8: +0.8 kg < 1.5235
    assert since["fat_mass"]["change_kg"] == pytest.approx(-2.5, abs=KG)
    assert since["fat_mass"]["verdict"] == "loss"
    assert since["lean_mass"]["change_kg"] == pytest.approx(0.8, abs=KG)
    assert since["lean_mass"]["verdict"] == "not_yet_detectable"


def test_a_lean_gain_beyond_the_lsc_is_a_gain(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    _dxa(client, clinician_token, subject, 10, 29.5, 44.8)
    _dxa(client, clinician_token, subject, 20, 29.0, 46.5)
    lean = _change(client, clinician_token, subject).json()["between"]["lean_mass"]
    # 44.8 -> 46.5: +1.7 kg >= 1.5235
    assert lean["change_kg"] == pytest.approx(1.7, abs=KG)
    assert lean["low_kg"] == pytest.approx(1.7 - 1.2794, abs=KG)
    assert lean["verdict"] == "gain"


def test_a_request_may_name_its_site_precision(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    _dxa(client, clinician_token, subject, 10, 29.0, 45.5)
    _dxa(client, clinician_token, subject, 20, 28.2, 45.5)
    default = _change(client, clinician_token, subject).json()
    assert default["between"]["fat_mass"]["verdict"] == "not_yet_detectable"  # 0.8 < 1.2465
    precise = _change(client, clinician_token, subject, fat_precision_kg=0.2).json()
    # LSC 2.77 x 0.2 = 0.554 kg: the same 0.8 kg is a loss; lean keeps the deployment's
    assert precise["precision"] == {"fat_mass_kg": 0.2, "lean_mass_kg": 0.55, "source": "request"}
    assert precise["between"]["fat_mass"]["least_significant_change_kg"] == pytest.approx(
        0.554, abs=KG
    )
    assert precise["between"]["fat_mass"]["verdict"] == "loss"


def test_the_deployment_precision_is_a_setting(
    client: TestClient, app: FastAPI, subject: dict[str, Any], clinician_token: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.setenv("APP_DXA_FAT_PRECISION_KG", "0.3")
    monkeypatch.setenv("APP_DXA_LEAN_PRECISION_KG", "0.7")
    site = Settings(database_url="sqlite://")
    assert (site.dxa_fat_precision_kg, site.dxa_lean_precision_kg) == (0.3, 0.7)
    deployed = app.state.settings
    app.state.settings = deployed.model_copy(
        update={"dxa_fat_precision_kg": 0.3, "dxa_lean_precision_kg": 0.7}
    )
    try:
        _dxa(client, clinician_token, subject, 10, 29.0, 45.5)
        _dxa(client, clinician_token, subject, 20, 28.1, 45.5)
        body = _change(client, clinician_token, subject).json()
    finally:
        app.state.settings = deployed
    assert body["precision"] == {"fat_mass_kg": 0.3, "lean_mass_kg": 0.7, "source": "deployment"}
    # LSC 2.77 x 0.3 = 0.831 kg: a 0.9 kg loss is detectable on this site (not at 0.45)
    assert body["between"]["fat_mass"]["least_significant_change_kg"] == pytest.approx(
        0.831, abs=KG
    )
    assert body["between"]["fat_mass"]["verdict"] == "loss"


def test_from_and_to_pick_the_nearest_scans_and_a_fat_only_scan_has_no_lean_change(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    first = _dxa(client, clinician_token, subject, 5, 29.6, 45.1)
    second = _dxa(client, clinician_token, subject, 12, 29.0, None)
    _dxa(client, clinician_token, subject, 25, 27.0, 45.0)
    body = _change(
        client, clinician_token, subject, **{"from": _day(subject, 4), "to": _day(subject, 15)}
    ).json()
    ids = [body["between"]["start"]["measurement_id"], body["between"]["end"]["measurement_id"]]
    assert ids == [first["id"], second["id"]]
    assert body["between"]["fat_mass"]["change_kg"] == pytest.approx(-0.6, abs=KG)
    assert body["between"]["lean_mass"] is None
    assert body["since_baseline"]["end"]["measurement_id"] == second["id"]


def test_one_scan_has_no_between_but_a_change_since_baseline(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    _dxa(client, clinician_token, subject, 10, 28.5, 45.2)
    body = _change(client, clinician_token, subject).json()
    assert body["between"] is None
    assert body["since_baseline"]["fat_mass"]["change_kg"] == pytest.approx(-1.5, abs=KG)
    assert body["since_baseline"]["fat_mass"]["verdict"] == "loss"


def test_an_estimated_baseline_fat_has_no_change_since_baseline(
    client: TestClient, make_subject: Any, clinician_token: str
) -> None:
    baseline = subject_payload()["baseline"]
    del baseline["fat_mass_kg"], baseline["lean_mass_kg"], baseline["ecf_kg"]
    del baseline["energy_intake_kcal"]
    subject = make_subject(clinician_token, baseline=baseline)
    assert subject["baseline"]["sources"]["fat_mass_kg"]["source"] == "estimated"
    _dxa(client, clinician_token, subject, 10, subject["baseline"]["fat_mass_kg"] - 1.0, None)
    since = _change(client, clinician_token, subject).json()["since_baseline"]
    assert since["start"]["fat_mass_kg"] is None
    assert since["fat_mass"] is None


def test_bad_queries_are_problems_field_by_field(
    client: TestClient, subject: dict[str, Any], clinician_token: str
) -> None:
    alone = _change(client, clinician_token, subject, **{"from": _day(subject, 3)})
    body = assert_problem(alone, 422, "/problems/validation-error")
    assert error_locs(body) == [["query", "from"]]
    assert "the subject has 0" in body["errors"][0]["msg"]
    _dxa(client, clinician_token, subject, 10, 29.0, 45.5)
    _dxa(client, clinician_token, subject, 20, 27.5, 45.8)
    late = {"from": _day(subject, 20), "to": _day(subject, 10)}
    body = assert_problem(
        _change(client, clinician_token, subject, **late), 422, "/problems/validation-error"
    )
    assert error_locs(body) == [["query", "from"]]
    same = {"from": _day(subject, 18), "to": _day(subject, 19)}
    body = assert_problem(
        _change(client, clinician_token, subject, **same), 422, "/problems/validation-error"
    )
    assert error_locs(body) == [["query", "to"]]
    for bad in ("0", "-0.3", "6", "abc", "nan"):
        body = assert_problem(
            _change(client, clinician_token, subject, fat_precision_kg=bad, lean_precision_kg=bad),
            422, "/problems/validation-error",
        )  # fmt: skip
        assert error_locs(body) == [["query", "fat_precision_kg"], ["query", "lean_precision_kg"]]


def test_the_measurement_change_is_the_clinicians_as_the_list_of_scans_is(
    client: TestClient, subject: dict[str, Any], other_clinician_token: str, device_token: str
) -> None:
    assert_problem(_change(client, other_clinician_token, subject), 404, "/problems/not-found")
    assert _change(client, device_token, subject).status_code == 403
    assert client.get(f"/v1/subjects/{subject['id']}/measurements/change").status_code == 401


# estimates


def _weigh(client: TestClient, token: str, subject: dict[str, Any], days: int) -> None:
    rows = [{"date": _day(subject, d), "weight_kg": 100.0 - 0.1 * d, "energy_intake_kcal": 3000.0}
            for d in range(1, days + 1)]  # fmt: skip
    response = client.post(
        f"/v1/subjects/{subject['id']}/days", json={"days": rows}, headers=bearer(token)
    )
    assert response.status_code == 200, response.text


def _estimate_change(client: TestClient, token: str, subject: dict[str, Any], **query: Any) -> Any:
    return client.get(
        f"/v1/subjects/{subject['id']}/estimates/change", params=query, headers=bearer(token)
    )


def test_the_estimated_change_is_the_difference_of_two_served_estimates(
    client: TestClient, subject: dict[str, Any], clinician_token: str, device_token: str
) -> None:
    _weigh(client, clinician_token, subject, 20)
    served = client.get(
        f"/v1/subjects/{subject['id']}/estimates", headers=bearer(clinician_token)
    ).json()["items"]
    by_date = {e["date"]: e for e in served}
    response = _estimate_change(
        client, device_token, subject, **{"from": _day(subject, 5), "to": _day(subject, 20)}
    )
    assert response.status_code == 200, response.text
    body = response.json()
    a, b = by_date[_day(subject, 5)], by_date[_day(subject, 20)]
    for name in ("fat_mass", "lean_mass"):
        got = body["between"][name]
        # independent errors: sd = hypot of the sds behind each morning's 90% interval
        sd_a = (a[f"{name}_high_kg"] - a[f"{name}_low_kg"]) / (2 * 1.6448536)
        sd_b = (b[f"{name}_high_kg"] - b[f"{name}_low_kg"]) / (2 * 1.6448536)
        sd = math.hypot(sd_a, sd_b)
        want = b[f"{name}_kg"] - a[f"{name}_kg"]
        assert got["change_kg"] == pytest.approx(want, abs=2 * KG)
        assert got["high_kg"] - got["low_kg"] == pytest.approx(2 * 1.6448536 * sd, abs=4 * KG)
        assert got["least_significant_change_kg"] == pytest.approx(1.959964 * sd, abs=4 * KG)
        detectable = abs(got["change_kg"]) >= got["least_significant_change_kg"]
        assert got["verdict"] == (
            ("loss" if want < 0 else "gain") if detectable else "not_yet_detectable"
        )
    since = body["since_baseline"]
    assert since["start"]["date"] == subject["baseline"]["date"]
    assert since["end"]["date"] == _day(subject, 20)
    # 2 kg of weight lost over 20 days at 500 kcal/day below the baseline: a fat loss
    assert since["fat_mass"]["change_kg"] < 0
    default = _estimate_change(client, clinician_token, subject).json()
    assert default["between"]["start"]["date"] == subject["baseline"]["date"]
    assert default["between"]["end"]["date"] == served[-1]["date"]


def test_an_estimate_stored_before_intervals_is_a_conflict(
    client: TestClient, subject: dict[str, Any], clinician_token: str, db_session: Session
) -> None:
    _weigh(client, clinician_token, subject, 3)
    db_session.execute(update(Estimate).values(fat_mass_low_kg=None, fat_mass_high_kg=None))
    assert_problem(_estimate_change(client, clinician_token, subject), 409, "/problems/conflict")


def test_bad_estimate_dates_are_problems_field_by_field(
    client: TestClient, subject: dict[str, Any], clinician_token: str, other_clinician_token: str
) -> None:
    _weigh(client, clinician_token, subject, 5)
    outside = {"from": _day(subject, -3), "to": _day(subject, 40)}
    body = assert_problem(
        _estimate_change(client, clinician_token, subject, **outside),
        422, "/problems/validation-error",
    )  # fmt: skip
    assert error_locs(body) == [["query", "from"], ["query", "to"]]
    late = {"from": _day(subject, 4), "to": _day(subject, 2)}
    body = assert_problem(
        _estimate_change(client, clinician_token, subject, **late),
        422, "/problems/validation-error",
    )  # fmt: skip
    assert error_locs(body) == [["query", "from"]]
    same = {"from": _day(subject, 3), "to": _day(subject, 3)}
    body = assert_problem(
        _estimate_change(client, clinician_token, subject, **same),
        422, "/problems/validation-error",
    )  # fmt: skip
    assert error_locs(body) == [["query", "to"]]
    assert_problem(
        _estimate_change(client, other_clinician_token, subject), 404, "/problems/not-found"
    )
