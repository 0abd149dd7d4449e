"""Webhooks (issue 31 item 3): endpoints registered by a principal, events written to the outbox
in the write's own transaction, delivered signed by the worker, retried, dead and replayable.

The deliveries go to a receiver in the test (a threaded HTTP server on 127.0.0.1) through the
worker the command and ``serve`` run (``app.services.delivery.Deliverer``) on the app's own
sessionmaker; the events come from the API's day and measurement writes."""

from __future__ import annotations

import base64
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from datetime import timedelta
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import pytest
from cryptography.fernet import Fernet
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import SecretStr
from sqlalchemy import select
from sqlalchemy.orm import Session
from standardwebhooks import Webhook

from app.db.models import WebhookDelivery, WebhookEndpoint
from app.services import webhooks
from app.services.delivery import Deliverer, Policy
from tests.support import assert_problem, bearer, clinic_subject, error_locs, today

KEY = Fernet.generate_key().decode()
FAST = Policy(timeout_s=1.0, lease_s=3.5, max_attempts=6, backoff_s=0.05, backoff_max_s=0.2)
ROOT = Path(__file__).resolve().parents[2]


class Receiver:
    """An HTTP server that answers ``fail_first`` requests 500, then 200; with ``hang`` set
    it holds every request until ``release`` is set. ``seen``: (headers, body, status) of
    every request, status None for one it held."""

    def __init__(self, fail_first: int = 0) -> None:
        self.fail_first = fail_first
        self.hang = threading.Event()
        self.release = threading.Event()
        self.arrived = threading.Event()
        self.seen: list[tuple[dict[str, str], bytes, int | None]] = []
        self._lock = threading.Lock()
        receiver = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers.get("content-length", "0")))
                headers = {k.lower(): v for k, v in self.headers.items()}
                if receiver.hang.is_set():
                    receiver.seen.append((headers, body, None))
                    receiver.arrived.set()
                    receiver.release.wait(30)
                    return
                with receiver._lock:
                    answered = sum(1 for *_, s in receiver.seen if s is not None)
                    status = 500 if answered < receiver.fail_first else 200
                    receiver.seen.append((headers, body, status))
                receiver.arrived.set()
                self.send_response(status)
                self.send_header("content-length", "0")
                self.end_headers()

            def log_message(self, *_: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        threading.Thread(target=self.server.serve_forever, daemon=True).start()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.server_address[1]}/hook"

    def ok_ids(self) -> list[str]:
        return [h["webhook-id"] for h, _, s in self.seen if s is not None and 200 <= s < 300]

    def close(self) -> None:
        self.release.set()
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver()
    yield r
    r.close()


@pytest.fixture
def keyed(app: FastAPI) -> Iterator[None]:
    """The app with APP_WEBHOOK_KEY set (the session's app has none)."""
    settings = app.state.settings
    app.state.settings = settings.model_copy(update={"webhook_key": SecretStr(KEY)})
    try:
        yield
    finally:
        app.state.settings = settings


def _deliverer(app: FastAPI, policy: Policy = FAST) -> Deliverer:
    crypt = webhooks.cipher(SecretStr(KEY))
    assert crypt is not None
    return Deliverer(app.state.sessionmaker, crypt, policy)


def _register(client: TestClient, token: str, url: str, types: list[str] | None = None) -> Any:
    body = {"url": url, "event_types": types or ["recommendation.issued", "measurement.held"]}
    response = client.post("/v1/webhooks/endpoints", json=body, headers=bearer(token))
    assert response.status_code == 201, response.text
    return response.json()


def _put_day(client: TestClient, token: str, subject: dict[str, Any], offset: int) -> Any:
    day = (today() - timedelta(days=offset)).isoformat()
    body = {"weight_kg": round(99.0 - 0.02 * (30 - offset), 2), "energy_intake_kcal": 2100.0}
    response = client.put(
        f"/v1/subjects/{subject['id']}/days/{day}", json=body, headers=bearer(token)
    )
    assert response.status_code == 200, response.text
    return response


def _deliveries(session: Session) -> list[WebhookDelivery]:
    session.commit()  # ends the session's read (its snapshot), so it reads what is stored now
    session.expire_all()  # and forgets what it loaded (the app's sessions keep it on commit)
    return list(session.scalars(select(WebhookDelivery).order_by(WebhookDelivery.created_at)))


def _drain(deliverer: Deliverer, session: Session, seconds: float = 15.0) -> None:
    """Rounds until no delivery is pending (or ``seconds`` pass)."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        deliverer.round()
        if all(d.state != "pending" for d in _deliveries(session)):
            return
        time.sleep(0.05)
    rows = [(d.state, d.attempts, d.last_error, d.next_attempt_at) for d in _deliveries(session)]
    raise AssertionError(f"deliveries still pending: {rows}")


# registration


@pytest.mark.usefixtures("keyed")
def test_the_secret_is_shown_once_and_stored_encrypted(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    created = _register(client, clinician_token, "https://ehr.example/hook")
    secret = created["secret"]
    assert secret.startswith("whsec_")
    assert len(base64.b64decode(secret.removeprefix("whsec_"))) == 32
    listed = client.get("/v1/webhooks/endpoints", headers=bearer(clinician_token)).json()
    assert listed["total"] == 1
    assert listed["items"][0]["id"] == created["id"]
    assert "secret" not in listed["items"][0]
    stored = db_session.scalars(select(WebhookEndpoint)).one()
    assert secret not in stored.secret_encrypted
    assert Fernet(KEY.encode()).decrypt(stored.secret_encrypted.encode()).decode() == secret


def test_without_a_key_registering_is_a_problem_and_stores_nothing(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    body = {"url": "https://ehr.example/hook", "event_types": ["recommendation.issued"]}
    response = client.post("/v1/webhooks/endpoints", json=body, headers=bearer(clinician_token))
    problem = assert_problem(response, 503, "/problems/webhooks-not-configured")
    assert "APP_WEBHOOK_KEY" in problem["detail"]
    assert db_session.scalars(select(WebhookEndpoint)).first() is None


@pytest.mark.usefixtures("keyed")
def test_a_bad_url_and_an_unknown_event_type_are_named_field_by_field(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    body = {"url": "ftp://ehr.example/hook", "event_types": ["recommendation.issued", "nope"]}
    response = client.post("/v1/webhooks/endpoints", json=body, headers=bearer(clinician_token))
    assert_problem(response, 422, "/problems/validation-error")
    assert sorted(error_locs(response.json())) == [["body", "event_types", 1], ["body", "url"]]
    twice = {"url": "https://ehr.example/hook", "event_types": ["measurement.held"] * 2}
    response = client.post("/v1/webhooks/endpoints", json=twice, headers=bearer(clinician_token))
    assert error_locs(response.json()) == [["body", "event_types"]]
    # under the limit as sent, over it once normalised (each é is stored as %C3%A9)
    grows = {"url": "https://ehr.example/" + "é" * 500, "event_types": ["measurement.held"]}
    response = client.post("/v1/webhooks/endpoints", json=grows, headers=bearer(clinician_token))
    assert_problem(response, 422, "/problems/validation-error")
    assert error_locs(response.json()) == [["body", "url"]]
    assert db_session.scalars(select(WebhookEndpoint)).first() is None


@pytest.mark.usefixtures("keyed")
def test_a_device_may_not_register_and_a_clinician_deletes_only_its_own(
    client: TestClient, clinician_token: str, other_clinician_token: str, device_token: str
) -> None:
    body = {"url": "https://ehr.example/hook", "event_types": ["measurement.held"]}
    response = client.post("/v1/webhooks/endpoints", json=body, headers=bearer(device_token))
    assert_problem(response, 403, "/problems/forbidden")
    mine = _register(client, clinician_token, "https://ehr.example/hook")
    url = f"/v1/webhooks/endpoints/{mine['id']}"
    assert_problem(client.delete(url, headers=bearer(other_clinician_token)), 404,
                   "/problems/not-found")  # fmt: skip
    assert client.delete(url, headers=bearer(clinician_token)).status_code == 204
    listed = client.get("/v1/webhooks/endpoints", headers=bearer(clinician_token)).json()
    assert listed["total"] == 0


# the outbox


@pytest.mark.usefixtures("keyed")
def test_an_admin_hears_every_subject_and_a_clinician_its_own(
    client: TestClient,
    admin_token: str,
    clinician_token: str,
    other_clinician_token: str,
    db_session: Session,
) -> None:
    admins = _register(client, admin_token, "https://admin.example/hook")
    mine = _register(client, clinician_token, "https://one.example/hook")
    _register(client, other_clinician_token, "https://two.example/hook")
    _register(client, clinician_token, "https://held.example/hook", ["measurement.held"])
    subject = clinic_subject(client, clinician_token)
    assert _deliveries(db_session) == []  # a subject's creation is no event
    _put_day(client, clinician_token, subject, 1)
    rows = _deliveries(db_session)
    assert sorted(str(r.endpoint_id) for r in rows) == sorted([admins["id"], mine["id"]])
    assert len({r.event_id for r in rows}) == 1  # one event, one id for every endpoint
    payload = rows[0].payload
    assert payload["type"] == "recommendation.issued"
    assert payload["data"]["subject_id"] == subject["id"]
    assert {"recommendation_id", "date", "version", "status"} <= set(payload["data"])
    assert all(r.state == "pending" and r.attempts == 0 for r in rows)


@pytest.mark.usefixtures("keyed")
def test_a_held_measurement_is_an_event(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    _register(client, clinician_token, "https://held.example/hook", ["measurement.held"])
    subject = clinic_subject(client, clinician_token)
    for offset in range(20, 0, -1):
        _put_day(client, clinician_token, subject, offset)
    assert _deliveries(db_session) == []  # recommendations: not heard by this endpoint
    day = (today() - timedelta(days=1)).isoformat()
    body = {"date": day, "method": "dxa", "fat_mass_kg": 12.0}  # far below the ~37 kg expected
    response = client.post(f"/v1/subjects/{subject['id']}/measurements", json=body,
                           headers=bearer(clinician_token))  # fmt: skip
    assert response.status_code == 201, response.text
    assert response.json()["status"] == "held"
    (row,) = _deliveries(db_session)
    assert row.event_type == "measurement.held"
    assert row.payload["data"] == {
        "subject_id": subject["id"], "measurement_id": response.json()["id"], "date": day,
        "method": "dxa",
    }  # fmt: skip


@pytest.mark.usefixtures("keyed")
def test_an_alert_raised_and_resolved_are_events(
    client: TestClient, clinician_token: str, db_session: Session
) -> None:
    _register(client, clinician_token, "https://inbox.example/hook",
              ["alert.raised", "alert.resolved"])  # fmt: skip
    subject = clinic_subject(client, clinician_token)
    for offset in range(20, 0, -1):
        _put_day(client, clinician_token, subject, offset)
    before = {r.event_id for r in _deliveries(db_session)}
    day = (today() - timedelta(days=1)).isoformat()
    body = {"date": day, "method": "dxa", "fat_mass_kg": 12.0}  # held: awaiting confirmation
    url = f"/v1/subjects/{subject['id']}/measurements"
    created = client.post(url, json=body, headers=bearer(clinician_token))
    assert created.status_code == 201, created.text
    raised = [r for r in _deliveries(db_session) if r.event_id not in before]
    held = [r for r in raised if r.payload["data"]["rule"] == "held_measurement"]
    assert [r.event_type for r in held] == ["alert.raised"]
    alert_id = held[0].payload["data"]["alert_id"]
    assert set(held[0].payload["data"]) >= {"subject_id", "alert_id", "rule", "started_on"}
    confirmed = client.post(f"{url}/{created.json()['id']}/confirm", json={},
                            headers=bearer(clinician_token))  # fmt: skip
    assert confirmed.status_code == 200, confirmed.text
    resolved = [r for r in _deliveries(db_session) if r.event_type == "alert.resolved"
                and r.payload["data"]["alert_id"] == alert_id]  # fmt: skip
    assert len(resolved) == 1
    assert resolved[0].event_id != held[0].event_id


# delivery


@pytest.mark.usefixtures("keyed")
def test_a_delivery_is_signed_as_the_library_verifies(
    app: FastAPI,
    client: TestClient,
    clinician_token: str,
    db_session: Session,
    receiver: Receiver,
) -> None:
    secret = _register(client, clinician_token, receiver.url)["secret"]
    subject = clinic_subject(client, clinician_token)
    _put_day(client, clinician_token, subject, 1)
    deliverer = _deliverer(app)
    try:
        assert deliverer.round() == 1
    finally:
        deliverer.close()
    ((headers, body, status),) = receiver.seen
    assert status == 200
    verified = Webhook(secret).verify(body, headers)
    (row,) = _deliveries(db_session)
    assert verified == row.payload
    assert headers["webhook-id"] == row.event_id
    assert (row.state, row.attempts, row.last_status_code) == ("delivered", 1, 200)
    tampered = body.replace(b"recommendation.issued", b"recommendation.issueD")
    with pytest.raises(Exception, match="signature"):
        Webhook(secret).verify(tampered, headers)
    other = Webhook("whsec_" + base64.b64encode(os.urandom(32)).decode())
    with pytest.raises(Exception, match="signature"):
        other.verify(body, headers)


@pytest.mark.usefixtures("keyed")
def test_a_receiver_failing_three_times_gets_every_event_once_after_retries(
    app: FastAPI, client: TestClient, clinician_token: str, db_session: Session
) -> None:
    receiver = Receiver(fail_first=3)
    deliverer = _deliverer(app)
    try:
        _register(client, clinician_token, receiver.url)
        subject = clinic_subject(client, clinician_token)
        for offset in (3, 2, 1):
            _put_day(client, clinician_token, subject, offset)
        events = {r.event_id for r in _deliveries(db_session)}
        assert len(events) == 3
        _drain(deliverer, db_session)
    finally:
        deliverer.close()
        receiver.close()
    statuses = [s for *_, s in receiver.seen]
    assert statuses[:3] == [500, 500, 500]
    assert sorted(receiver.ok_ids()) == sorted(events)  # every event once as a 2xx
    rows = _deliveries(db_session)
    assert all(r.state == "delivered" for r in rows)
    assert sum(r.attempts for r in rows) == len(receiver.seen) == 6


@pytest.mark.usefixtures("keyed")
def test_a_delivery_is_dead_after_its_last_try_and_replays_under_its_id(
    app: FastAPI,
    client: TestClient,
    clinician_token: str,
    other_clinician_token: str,
    admin_token: str,
    db_session: Session,
) -> None:
    receiver = Receiver(fail_first=2)
    deliverer = _deliverer(app, Policy(timeout_s=1.0, lease_s=3.5, max_attempts=2,
                                       backoff_s=0.05))  # fmt: skip
    try:
        _register(client, clinician_token, receiver.url)
        subject = clinic_subject(client, clinician_token)
        _put_day(client, clinician_token, subject, 1)
        _drain(deliverer, db_session)
        dead = client.get("/v1/webhooks/deliveries", params={"state": "dead"},
                          headers=bearer(clinician_token)).json()  # fmt: skip
        assert dead["total"] == 1
        (item,) = dead["items"]
        assert (item["attempts"], item["last_status_code"]) == (2, 500)
        others = client.get("/v1/webhooks/deliveries", headers=bearer(other_clinician_token))
        assert others.json()["total"] == 0
        replay = f"/v1/webhooks/deliveries/{item['id']}/replay"
        assert_problem(client.post(replay, headers=bearer(other_clinician_token)), 404,
                       "/problems/not-found")  # fmt: skip
        again = client.post(replay, headers=bearer(admin_token))
        assert again.status_code == 200, again.text
        assert (again.json()["state"], again.json()["attempts"]) == ("pending", 0)
        assert_problem(client.post(replay, headers=bearer(clinician_token)), 409,
                       "/problems/conflict")  # fmt: skip
        _drain(deliverer, db_session)
    finally:
        deliverer.close()
        receiver.close()
    assert receiver.ok_ids() == [item["event_id"]]
    assert [h["webhook-id"] for h, *_ in receiver.seen] == [item["event_id"]] * 3
    (row,) = _deliveries(db_session)
    assert (row.state, row.attempts) == ("delivered", 1)


@pytest.mark.usefixtures("keyed")
def test_a_hanging_receiver_delays_no_write_and_frees_the_worker_at_its_timeout(
    app: FastAPI,
    client: TestClient,
    clinician_token: str,
    db_session: Session,
    receiver: Receiver,
) -> None:
    policy = Policy(timeout_s=2.0, lease_s=7.0, max_attempts=3, backoff_s=60.0)
    _register(client, clinician_token, receiver.url)
    subject = clinic_subject(client, clinician_token)
    _put_day(client, clinician_token, subject, 2)
    receiver.hang.set()
    deliverer = _deliverer(app, policy)
    worker = threading.Thread(target=deliverer.round)
    try:
        started = time.monotonic()
        worker.start()
        assert receiver.arrived.wait(5)
        put_started = time.monotonic()
        _put_day(client, clinician_token, subject, 1)  # while the worker waits on the receiver
        put_s = time.monotonic() - put_started
        assert worker.is_alive()
        assert put_s < 1.5, put_s
        worker.join(10)
        assert not worker.is_alive()
        held_s = time.monotonic() - started
    finally:
        deliverer.close()
    assert policy.timeout_s <= held_s < policy.timeout_s + 2.0, held_s
    first, second = _deliveries(db_session)
    assert (first.state, first.attempts, first.last_status_code) == ("pending", 1, None)
    assert first.last_error is not None
    assert first.last_error.startswith("timed out")
    assert (second.state, second.attempts) == ("pending", 0)  # the write's event, unclaimed


# a delivering replica killed mid-send


def _deliver_process(database_url: str) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "DATABASE_URL": database_url,
        "APP_WEBHOOK_KEY": KEY,
        "APP_WEBHOOK_TIMEOUT_S": "1",
        "APP_WEBHOOK_LEASE_S": str(FAST.lease_s),
        "APP_WEBHOOK_POLL_S": "0.1",
        "APP_LOG_LEVEL": "WARNING",
    }
    command = [sys.executable, "-m", "app.cli", "deliver", "--no-migrate"]
    return subprocess.Popen(command, env=env, cwd=ROOT, stderr=subprocess.PIPE)


@pytest.mark.usefixtures("keyed")
def test_a_deliverer_killed_mid_send_loses_no_event(
    app: FastAPI,
    client: TestClient,
    clinician_token: str,
    db_session: Session,
    database_url: str,
    receiver: Receiver,
) -> None:
    _register(client, clinician_token, receiver.url)
    subject = clinic_subject(client, clinician_token)
    _put_day(client, clinician_token, subject, 1)
    (event,) = {r.event_id for r in _deliveries(db_session)}
    receiver.hang.set()
    process = _deliver_process(database_url)
    try:
        assert receiver.arrived.wait(60), process.stderr.read() if process.stderr else ""
        process.send_signal(signal.SIGKILL)
        process.wait(10)
    finally:
        if process.poll() is None:
            process.kill()
    (row,) = _deliveries(db_session)
    assert (row.state, row.attempts) == ("pending", 1)  # claimed, never finished
    receiver.hang.clear()
    deliverer = _deliverer(app)
    try:
        assert deliverer.round() == 0  # the dead replica's lease still holds the row
        _wait_until(lambda: row.next_attempt_at.timestamp() <= time.time(), FAST.lease_s + 1)
        _drain(deliverer, db_session)
    finally:
        deliverer.close()
    assert [h["webhook-id"] for h, *_ in receiver.seen] == [event, event]
    assert receiver.ok_ids() == [event]
    (row,) = _deliveries(db_session)
    assert (row.state, row.attempts) == ("delivered", 2)


def _wait_until(condition: Callable[[], bool], seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_the_event_vocabulary_is_checked(db_session: Session) -> None:
    with pytest.raises(ValueError, match="unknown event type"):
        webhooks.enqueue(db_session, None, "alert.opened", {})  # type: ignore[arg-type]
    assert list(webhooks.EVENT_TYPES) == [
        "recommendation.issued", "measurement.held", "alert.raised", "alert.resolved"
    ]  # fmt: skip


# who may do what: (name, method, path, {caller: status}); every other caller succeeds
OUT = {"none": 401, "revoked": 401, "expired": 401, "device": 403, "other_device": 403}
WEBHOOK_ROUTES: list[tuple[str, str, str, dict[str, int]]] = [
    ("register", "POST", "/v1/webhooks/endpoints", OUT),
    ("list-endpoints", "GET", "/v1/webhooks/endpoints", OUT),
    ("delete-endpoint", "DELETE", "/v1/webhooks/endpoints/{endpoint_id}",
     {**OUT, "other_clinician": 404}),
    ("list-deliveries", "GET", "/v1/webhooks/deliveries", OUT),
    ("replay", "POST", "/v1/webhooks/deliveries/{delivery_id}/replay",
     {**OUT, "other_clinician": 404}),
]  # fmt: skip
SUCCESS = {"register": 201, "list-endpoints": 200, "delete-endpoint": 204,
           "list-deliveries": 200, "replay": 200}  # fmt: skip
CALLERS = ["admin", "clinician", "other_clinician", "device", "other_device", "none", "revoked",
           "expired"]  # fmt: skip


@pytest.mark.usefixtures("keyed")
@pytest.mark.parametrize("caller", CALLERS)
@pytest.mark.parametrize("route", WEBHOOK_ROUTES, ids=[r[0] for r in WEBHOOK_ROUTES])
def test_webhook_routes_authorization(
    client: TestClient,
    callers: dict[str, dict[str, str]],
    clinician_token: str,
    db_session: Session,
    caller: str,
    route: tuple[str, str, str, dict[str, int]],
) -> None:
    name, method, template, refused = route
    endpoint = _register(client, clinician_token, "https://one.example/hook")
    dead = WebhookDelivery(
        event_id="msg_" + "0" * 32, endpoint_id=uuid.UUID(endpoint["id"]),
        event_type="measurement.held",
        payload={"type": "measurement.held"}, state="dead", attempts=8,
    )  # fmt: skip
    db_session.add(dead)
    db_session.commit()
    path = template.format(endpoint_id=endpoint["id"], delivery_id=dead.id)
    body = {"url": "https://x.example/h", "event_types": ["measurement.held"]}
    response = client.request(
        method, path, json=body if name == "register" else None, headers=callers[caller]
    )
    want = refused.get(caller, SUCCESS[name])
    assert response.status_code == want, (caller, name, response.text)
    if want >= 400:
        assert response.headers["content-type"].startswith("application/problem+json")
    listed = client.get("/v1/webhooks/endpoints", headers=bearer(clinician_token)).json()
    kept = 0 if name == "delete-endpoint" and want == 204 else 1
    assert listed["total"] == kept + (1 if name == "register" and caller == "clinician" else 0)


@pytest.mark.usefixtures("keyed")
def test_two_workers_at_once_never_send_one_delivery_twice(
    app: FastAPI,
    client: TestClient,
    admin_token: str,
    clinician_token: str,
    db_session: Session,
    receiver: Receiver,
) -> None:
    for _ in range(4):  # four endpoints hear every event: four rows per event
        _register(client, admin_token, receiver.url)
    subject = clinic_subject(client, clinician_token)
    for offset in (4, 3, 2, 1):
        _put_day(client, clinician_token, subject, offset)
    rows = _deliveries(db_session)
    assert len(rows) == 16
    small = Policy(timeout_s=1.0, lease_s=30.0, batch=3)
    workers = [_deliverer(app, small), _deliverer(app, small)]
    stop = threading.Event()
    threads = [threading.Thread(target=w.run, args=(stop,)) for w in workers]
    try:
        for thread in threads:
            thread.start()
        _wait_until(lambda: len(receiver.seen) >= 16, 20)
        time.sleep(0.3)  # a second send of any row would arrive by now
    finally:
        stop.set()
        for thread in threads:
            thread.join(5)
        for worker in workers:
            worker.close()
    sent = [(h["webhook-id"], h["webhook-signature"]) for h, *_ in receiver.seen]
    assert len(sent) == 16  # each row once: its lease keeps the other worker off it
    assert all(r.state == "delivered" and r.attempts == 1 for r in _deliveries(db_session))


def test_the_serve_worker_delivers_in_the_background(
    app: FastAPI, client: TestClient, clinician_token: str, db_session: Session, receiver: Receiver
) -> None:
    from app.main import start_delivery_worker

    settings = app.state.settings.model_copy(
        update={"webhook_key": SecretStr(KEY), "webhook_worker": True, "webhook_poll_s": 0.05}
    )
    app.state.settings, unkeyed = settings, app.state.settings
    try:
        _register(client, clinician_token, receiver.url)
        subject = clinic_subject(client, clinician_token)
        stop = start_delivery_worker(settings, app.state.sessionmaker)
        try:
            _put_day(client, clinician_token, subject, 1)
            _wait_until(lambda: bool(receiver.ok_ids()), 10)
        finally:
            stop()
    finally:
        app.state.settings = unkeyed
    (row,) = _deliveries(db_session)
    assert receiver.ok_ids() == [row.event_id]
    off = start_delivery_worker(unkeyed, app.state.sessionmaker)  # APP_WEBHOOK_WORKER unset
    off()


def _command(database_url: str, *args: str, key: str | None = KEY) -> Any:
    env = {k: v for k, v in os.environ.items() if not k.startswith("APP_WEBHOOK")}
    env["DATABASE_URL"] = database_url
    if key is not None:
        env["APP_WEBHOOK_KEY"] = key
    command = [sys.executable, "-m", "app.cli", "deliver", "--no-migrate", *args]
    return subprocess.run(command, env=env, cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_the_deliver_command_needs_a_valid_key(database_url: str, db_session: Session) -> None:
    unset = _command(database_url, "--once", key=None)
    assert unset.returncode == 2
    assert "APP_WEBHOOK_KEY is unset" in unset.stderr
    bad = _command(database_url, "--once", key="not-a-key")
    assert bad.returncode == 2
    assert "webhook_key" in bad.stderr
    assert "Fernet key" in bad.stderr


@pytest.mark.usefixtures("keyed")
def test_deliver_once_sends_what_is_due_and_exits(
    client: TestClient,
    clinician_token: str,
    db_session: Session,
    database_url: str,
    receiver: Receiver,
) -> None:
    _register(client, clinician_token, receiver.url)
    subject = clinic_subject(client, clinician_token)
    _put_day(client, clinician_token, subject, 1)
    done = _command(database_url, "--once")
    assert done.returncode == 0, done.stderr
    assert "webhooks: 1 tried" in done.stderr
    (row,) = _deliveries(db_session)
    assert receiver.ok_ids() == [row.event_id]
