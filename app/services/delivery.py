"""The webhook delivery worker (decision 0041): ``bodycomp deliver``, or a thread of
``bodycomp serve`` with ``APP_WEBHOOK_WORKER=true``.

A round claims up to ``batch`` due deliveries in one short write transaction (a lease:
``next_attempt_at`` pushed ``lease_s`` ahead, a claim id set, the try counted), sends them at
once over HTTP holding no database connection, then records every outcome in a second short
transaction, for the rows it still holds. Several workers never send a row at once
(PostgreSQL's ``FOR UPDATE SKIP LOCKED``; SQLite's one writer), and a worker that dies leaves
its rows due again when the lease ends: delivery is at least once, each event under its one id.

Each try is signed by the Standard Webhooks library (``webhook-id``, ``webhook-timestamp``,
``webhook-signature``) and bounded by ``timeout_s`` for connecting, sending and each wait for
the answer; the answer's body is never read. A 2xx delivers; anything else (another status, a
timeout, a refused connection) is due again after ``backoff_s`` doubled per failed try (at most
``backoff_max_s``), and dead after ``max_attempts`` tries.
"""

from __future__ import annotations

import json
import logging
import threading
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import httpx
from cryptography.fernet import MultiFernet
from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session
from standardwebhooks import Webhook

from app.db.base import utcnow
from app.db.models import WebhookDelivery
from app.db.repository import webhooks as outbox
from app.db.session import DatabaseBusy, write_transaction
from app.services import webhooks
from app.settings import Settings

logger = logging.getLogger("bodycomp.webhooks")
USER_AGENT = "bodycomp-webhooks"


@dataclass(frozen=True, slots=True)
class Policy:
    """How deliveries are tried (the ``APP_WEBHOOK_*`` settings)."""

    timeout_s: float = 5.0
    lease_s: float = 60.0
    max_attempts: int = 8
    backoff_s: float = 30.0
    backoff_max_s: float = 6 * 3600.0
    batch: int = 10
    poll_s: float = 2.0

    @classmethod
    def of(cls, settings: Settings) -> Policy:
        return cls(
            timeout_s=settings.webhook_timeout_s,
            lease_s=settings.webhook_lease_s,
            max_attempts=settings.webhook_max_attempts,
            backoff_s=settings.webhook_backoff_s,
            backoff_max_s=settings.webhook_backoff_max_s,
            batch=settings.webhook_batch,
            poll_s=settings.webhook_poll_s,
        )

    def backoff(self, attempts: int) -> timedelta:
        """The wait after the ``attempts``-th failed try."""
        return timedelta(seconds=min(self.backoff_s * 2.0 ** (attempts - 1), self.backoff_max_s))


@dataclass(frozen=True, slots=True)
class Outcome:
    """One try: the answer's status (None: no answer) and what went wrong (None: a 2xx)."""

    status_code: int | None
    error: str | None


def send(client: httpx.Client, url: str, secret: str, event_id: str, payload: Any) -> Outcome:
    """POST the signed event to ``url`` once; the client's timeouts bound every wait."""
    body = json.dumps(payload, separators=(",", ":"), sort_keys=True)
    now = utcnow()
    headers = {
        "content-type": "application/json",
        "user-agent": USER_AGENT,
        "webhook-id": event_id,
        "webhook-timestamp": str(int(now.timestamp())),
        "webhook-signature": Webhook(secret).sign(event_id, now, body),
    }
    try:
        with client.stream("POST", url, content=body.encode("utf-8"), headers=headers) as answer:
            status = answer.status_code
    except httpx.TimeoutException as exc:
        return Outcome(None, f"timed out: {type(exc).__name__}")
    except httpx.HTTPError as exc:
        return Outcome(None, f"{type(exc).__name__}: {exc}"[:300])
    if 200 <= status < 300:
        return Outcome(status, None)
    return Outcome(status, f"answered {status}")


class Deliverer:
    """Claims, sends and records deliveries; ``run`` loops until ``stop`` is set."""

    def __init__(
        self,
        sessionmaker: Callable[[], Session],
        crypt: MultiFernet,
        policy: Policy,
        client: httpx.Client | None = None,
    ) -> None:
        self.sessionmaker = sessionmaker
        self.crypt = crypt
        self.policy = policy
        self.client = client or httpx.Client(
            timeout=httpx.Timeout(policy.timeout_s), follow_redirects=False
        )
        self.pool = ThreadPoolExecutor(policy.batch, thread_name_prefix="webhook-send")

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.client.close()

    def round(self) -> int:
        """Claim what is due, send it and record the outcomes; the number claimed."""
        claim = uuid.uuid4()
        with self.sessionmaker() as session, write_transaction(session):
            now = utcnow()
            lease_until = now + timedelta(seconds=self.policy.lease_s)
            claimed = outbox.claim_due(session, now, lease_until, claim, self.policy.batch)
            work = [(row.id, row.event_id, row.attempts, row.payload, url, stored)
                    for row, url, stored in claimed]  # fmt: skip
        if not work:
            return 0
        outcomes = list(self.pool.map(lambda item: self._try(*item[1:]), work))
        with self.sessionmaker() as session, write_transaction(session):
            for (delivery_id, event_id, attempts, *_), outcome in zip(work, outcomes, strict=True):
                values = self._after(attempts, outcome)
                if not outbox.finish_attempt(session, delivery_id, claim, values):
                    logger.warning(
                        "webhook %s: claimed again (its lease ran out) or deleted before its "
                        "outcome was recorded",
                        event_id,
                    )
        return len(work)

    def _try(self, event_id: str, _attempts: int, payload: Any, url: str, stored: str) -> Outcome:
        secret = webhooks.reveal(self.crypt, stored)
        if secret is None:
            return Outcome(None, "no key of APP_WEBHOOK_KEY decrypts the endpoint's secret")
        try:
            return send(self.client, url, secret, event_id, payload)
        except Exception as exc:  # a bad URL, say: a failed try, never a dead worker
            logger.warning("webhook %s: the try failed", event_id, exc_info=True)
            return Outcome(None, f"{type(exc).__name__}: {exc}"[:300])

    def _after(self, attempts: int, outcome: Outcome) -> dict[str, Any]:
        now = utcnow()
        values: dict[str, Any] = {
            "claim": None, "last_status_code": outcome.status_code, "last_error": outcome.error,
        }  # fmt: skip
        if outcome.error is None:
            return {**values, "state": "delivered", "delivered_at": now}
        if attempts >= self.policy.max_attempts:
            return {**values, "state": "dead"}
        return {**values, "next_attempt_at": now + self.policy.backoff(attempts)}

    def run(self, stop: threading.Event) -> None:
        """Rounds until ``stop`` is set, waiting ``poll_s`` whenever nothing was due; a
        database that fails a round is logged and tried again at the next poll."""
        while not stop.is_set():
            try:
                claimed = self.round()
            except (SQLAlchemyError, DatabaseBusy):
                logger.warning("webhook delivery round failed; retrying", exc_info=True)
                claimed = 0
            except Exception:  # the worker outlives any one round (its rows' leases end)
                logger.exception("webhook delivery round failed unexpectedly; retrying")
                claimed = 0
            if claimed == 0:
                stop.wait(self.policy.poll_s)


def pending_states(session: Session) -> dict[str, int]:
    """How many deliveries are in each state (for the command's summary)."""
    from sqlalchemy import func, select

    query = select(WebhookDelivery.state, func.count()).group_by(WebhookDelivery.state)
    return {state: int(n) for state, n in session.execute(query)}
