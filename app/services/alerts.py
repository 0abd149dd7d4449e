"""Use cases of alerts (issue 31 item 2): evaluate a subject's rules inside a write, sweep every
subject for the rules that time alone sets off, list, acknowledge, resolve, and a subject's
rule overrides.

:func:`evaluate` runs inside the caller's write transaction, holding the subject's lock, after
the write's re-estimation is stored: it reads the subject's recent days, lets
``app.core.alerts.evaluate`` find the episodes and reconciles them with the stored alerts
(one row per episode, matched by its first day or by overlapping days), so a write that changes
nothing raises nothing, a batch of 30 days raises each episode once, and an alert whose
condition no longer holds is resolved. Alerts the rules raise or resolve are audited without a
principal (the service did it); acknowledging and resolving by hand carry the clinician's.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from datetime import date, timedelta
from typing import Any

from sqlalchemy.orm import Session

from app import limits
from app.core import alerts as rules
from app.db import repository
from app.db.base import utcnow
from app.db.models import Alert, AlertRuleOverride, Principal, Subject
from app.db.repository import alerts as alert_rows
from app.db.session import SubjectGone, write_transaction
from app.errors import Conflict, NotFound
from app.schemas.alert import AlertRead, AlertRulesPut, AlertRulesRead
from app.schemas.common import Page
from app.services import webhooks
from app.settings import Settings, get_settings

LOOKBACK_DAYS = 180
"""An evaluation looks back at most this far: older episodes are history, not alerts."""


def defaults(settings: Settings | None = None) -> rules.RuleSettings:
    """The deployment's rule settings (``APP_ALERT_*``)."""
    s = settings or get_settings()
    values = {name: getattr(s, f"alert_{name}") for name in rules.SETTING_FIELDS}
    return rules.RuleSettings(**values, disabled=frozenset(s.alert_disabled_rules))


def _overrides(session: Session, subject_id: uuid.UUID) -> dict[str, dict[str, Any]]:
    return dict(alert_rows.override_rules(session, subject_id) or {})


def settings_for(
    session: Session, subject: Subject, settings: Settings | None = None
) -> rules.RuleSettings:
    """The settings a subject's rules run with: the deployment's defaults, then (once
    organisations exist, between the two) the subject's overrides."""
    return defaults(settings).overlaid(_overrides(session, subject.id))


@dataclass(slots=True)
class Outcome:
    """What an evaluation changed."""

    raised: int = 0
    resolved: int = 0
    updated: int = 0

    def __iadd__(self, other: Outcome) -> Outcome:
        self.raised += other.raised
        self.resolved += other.resolved
        self.updated += other.updated
        return self


def _history(session: Session, subject: Subject, first: date, today: date) -> rules.History:
    last_read = today + timedelta(days=limits.MAX_FUTURE_DAYS + 1)
    logs, estimates, recommendations = alert_rows.day_facts_rows(
        session, subject.id, first, last_read
    )
    facts: dict[date, dict[str, Any]] = {}
    for d, weighed, logged in logs:
        facts.setdefault(d, {}).update(weighed=bool(weighed), intake_logged=bool(logged))
    for d, score, ecf, adherence in estimates:
        facts.setdefault(d, {}).update(weight_score_sd=score, ecf_kg=ecf, adherence=adherence)
    for d, _, status, output, reference, bounds in recommendations:  # latest version wins
        facts.setdefault(d, {}).update(
            status=status,
            output_kg=output,
            reference_kg=reference,
            active_bounds=tuple(bounds or ()),
        )
    last = max([today, *facts]) if facts else today
    base = subject.baseline_date
    weighed_before, logged_before = (
        alert_rows.logged_before(session, subject.id, first) if first > base else (None, None)
    )
    held = [
        rules.Held(str(i), d, fat, why)
        for i, d, fat, why in alert_rows.held_rows(session, subject.id)
    ]
    return rules.History(
        first,
        last,
        {d: rules.Day(d, **v) for d, v in facts.items()},
        # the baseline is a weigh-in and an intake
        weighed_before or (base if first > base else None),
        logged_before or (base if first > base else None),
        held,
        today,
    )


def _baseline_as_logged(history: rules.History, subject: Subject) -> rules.History:
    """The baseline day counts as weighed and logged (its weight and intake are known)."""
    base = subject.baseline_date
    if not (history.first <= base <= history.last):
        return history
    day = history.days.get(base, rules.Day(base))
    days = {**history.days, base: replace(day, weighed=True, intake_logged=True)}
    return replace(history, days=days)


def _overlaps(alert: Alert, episode: rules.Episode) -> bool:
    return alert.started_on <= episode.last_on and episode.started_on <= alert.last_seen_on


def _audit(
    session: Session, principal_id: uuid.UUID | None, action: str, alert: Alert, **extra: Any
) -> None:
    detail = {
        "id": str(alert.id),
        "rule": alert.rule,
        "started_on": alert.started_on.isoformat(),
        **extra,
    }
    repository.add_audit(session, principal_id, action, alert.subject_id, detail)
    event = _EVENTS.get(action)
    subject = session.get(Subject, alert.subject_id)
    if event is not None and subject is not None:
        # the clinic's systems hear it from the outbox, in this transaction (decision 0041)
        data = {("alert_id" if k == "id" else k): v for k, v in detail.items()}
        webhooks.enqueue(session, subject, event, data)


_EVENTS = {"alert.raise": "alert.raised", "alert.resolve": "alert.resolved"}


def _resolve(session: Session, alert: Alert, by: uuid.UUID | None, resolution: str) -> None:
    now = utcnow()
    alert.state, alert.resolution, alert.resolved_at, alert.resolved_by = (
        "resolved",
        resolution,
        now,
        by,
    )
    alert.updated_at = now
    session.flush()
    _audit(session, by, "alert.resolve", alert, resolution=resolution)


def lookback_start(subject: Subject, today: date | None = None) -> date:
    """The first day an evaluation may look at: ``LOOKBACK_DAYS`` ago, not before the
    baseline (an evaluation from it judges every day alerts are raised for)."""
    today = today or limits.today_utc()
    return max(subject.baseline_date, today - timedelta(days=LOOKBACK_DAYS))


def evaluate(
    session: Session,
    subject: Subject,
    from_date: date | None = None,
    settings: Settings | None = None,
    today: date | None = None,
) -> Outcome:
    """Evaluate ``subject``'s rules over its days from ``from_date`` (the write's earliest
    changed day; None: today) through today and store what changed. The caller holds the
    subject's write lock and commits."""
    today = today or limits.today_utc()
    effective = settings_for(session, subject, settings)
    changed = min(from_date or today, today)
    floor = lookback_start(subject, today)
    if changed < floor:  # nothing the rules look at changed: the current state only
        changed = today
    pad = timedelta(days=effective.memory_days() + 1)  # the longest memory a rule has
    # every alert an episode found from ``floor`` on could be (one read)
    known = alert_rows.alerts_to_reconcile(session, subject.id, floor)
    # an unresolved alert is found again, to be matched by overlapping days: a rule with
    # memory judges its whole episode (from its first day), another from its latest day
    back = [
        a.started_on if a.rule in rules.MEMORY_RULES else a.last_seen_on
        for a in known
        if a.state != "resolved"
    ]
    first = max(floor, min([changed, *back]) - pad)
    # from here on every day is judged with its whole memory (before it, a rule with memory
    # may find an episode shorter: never longer), so an episode's first day is followed only
    # from here
    settled = first if first == subject.baseline_date else first + pad
    stored = [
        a
        for a in known
        if a.state != "resolved" or a.last_seen_on >= first or a.rule == "held_measurement"
    ]
    history = _baseline_as_logged(_history(session, subject, first, today), subject)
    found = rules.evaluate(history, effective)
    return _reconcile(session, subject, stored, found, settled)


def _reconcile(
    session: Session,
    subject: Subject,
    stored: Sequence[Alert],
    found: Sequence[rules.Episode],
    settled: date,
) -> Outcome:
    outcome = Outcome()
    unmatched = list(stored)
    for episode in found:
        if episode.rule in rules.MEMORY_RULES and episode.started_on < settled:
            # judged without its whole memory: a piece of an episode, never more than it is.
            # It extends the stored alert it overlaps (any, even one matched already) and
            # changes nothing else; the days from ``settled`` on decide the rest
            piece = next((a for a in stored if a.rule == episode.rule and _overlaps(a, episode)),
                         None)  # fmt: skip
            if piece is not None:
                # an open one stays to be resolved unless a piece goes on to the end
                if piece in unmatched and (episode.ongoing or piece.state == "resolved"):
                    unmatched.remove(piece)
                if episode.last_on > piece.last_seen_on:
                    piece.last_seen_on, piece.evidence = episode.last_on, episode.evidence
                    piece.updated_at = utcnow()
                    outcome.updated += 1
                continue
        same = [a for a in unmatched if a.rule == episode.rule]
        match = next((a for a in same if a.started_on == episode.started_on), None)
        if match is None and episode.rule != "held_measurement":
            match = next((a for a in same if _overlaps(a, episode)), None)
        if match is None:
            alert = Alert(
                subject_id=subject.id,
                rule=episode.rule,
                started_on=episode.started_on,
                last_seen_on=episode.last_on,
                state="open",
                evidence=episode.evidence,
            )
            session.add(alert)
            session.flush()
            _audit(session, None, "alert.raise", alert)
            outcome.raised += 1
            if not episode.ongoing:
                _resolve(session, alert, None, "cleared")
                outcome.resolved += 1
            continue
        unmatched.remove(match)
        # a late log may move the episode's first day (a gap found shorter): follow it where
        # the window judged it with its whole memory, unless another stored episode of the
        # rule holds that day (the unique key)
        start = episode.started_on
        taken = any(
            a.started_on == start for a in stored if a is not match and a.rule == match.rule
        )
        if taken or min(start, match.started_on) < settled:
            start = match.started_on
        last_seen = max(episode.last_on, start)
        now = (match.started_on, match.last_seen_on, match.evidence)
        if now != (start, last_seen, episode.evidence):
            match.started_on, match.last_seen_on, match.evidence = (
                start,
                last_seen,
                episode.evidence,
            )
            match.updated_at = utcnow()
            outcome.updated += 1
        if not episode.ongoing and match.state != "resolved":
            _resolve(session, match, None, "cleared")
            outcome.resolved += 1
    for alert in unmatched:
        if alert.state != "resolved":
            _resolve(session, alert, None, "cleared")
            outcome.resolved += 1
    session.flush()
    return outcome


# the sweep


SWEEP_PAGE = 200


def sweep(
    session: Session,
    settings: Settings | None = None,
    today: date | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> dict[str, int]:
    """Evaluate every live subject's rules, each in its own write transaction under its lock
    (a day write waits for it, or it for the write), for what time alone changes (no weigh-in
    for N days). Idempotent: a second run, or another replica's at the same time, finds the
    episodes stored and raises nothing (the subject's lock orders them; the unique key of an
    episode is the last line)."""
    totals = Outcome()
    subjects = 0
    after: uuid.UUID | None = None
    while True:
        ids = alert_rows.live_subject_ids(session, after, SWEEP_PAGE)
        session.rollback()  # end the read: each subject's write begins its own
        if not ids:
            break
        for sid in ids:
            subject = repository.get_subject(session, sid)
            if subject is not None:
                try:
                    with write_transaction(session, subject):
                        totals += evaluate(session, subject, None, settings, today)
                except SubjectGone:
                    pass
                subjects += 1
            if progress is not None:
                progress(subjects, subjects)
        after = ids[-1]
    return {
        "subjects": subjects,
        "raised": totals.raised,
        "resolved": totals.resolved,
        "updated": totals.updated,
    }


# reading and acting on alerts


def _reach(principal: Principal) -> uuid.UUID | None:
    """Whose subjects' alerts ``principal`` sees: a clinician its own, an admin every one."""
    return None if principal.role == "admin" else principal.id


def list_alerts(
    session: Session,
    principal: Principal,
    states: Sequence[str],
    rule_names: Sequence[str],
    subject_id: uuid.UUID | None,
    limit: int,
    offset: int,
) -> Page[AlertRead]:
    """One page of the alerts within the caller's reach, newest first; a ``subject_id``
    outside it is 404, as a subject route's."""
    owner = _reach(principal)
    if subject_id is not None:
        subject = repository.get_subject(session, subject_id)
        if subject is None or (owner is not None and subject.owner_id != owner):
            raise NotFound("No such subject.")
    rows, total = alert_rows.page_alerts(
        session, owner, states, rule_names, subject_id, limit, offset
    )
    return Page[AlertRead](
        items=[AlertRead.model_validate(r) for r in rows], total=total, limit=limit, offset=offset
    )


def _owned_alert(session: Session, clinician: Principal, alert_id: uuid.UUID) -> Subject:
    found = alert_rows.get_alert(session, alert_id)
    if found is None or found[1].owner_id != clinician.id:
        raise NotFound("No such alert.")
    return found[1]


def acknowledge(session: Session, clinician: Principal, alert_id: uuid.UUID) -> AlertRead:
    """The clinician has seen the alert: ``open`` -> ``acknowledged`` (by whom, when),
    audited. Idempotent; 409 for a resolved one."""
    subject = _owned_alert(session, clinician, alert_id)
    with write_transaction(session, subject):
        alert = session.get(Alert, alert_id, populate_existing=True)
        assert alert is not None
        if alert.state == "resolved":
            raise Conflict("The alert is resolved; only an open one can be acknowledged.")
        if alert.state == "open":
            now = utcnow()
            alert.state, alert.acknowledged_at, alert.acknowledged_by = (
                "acknowledged",
                now,
                clinician.id,
            )
            alert.updated_at = now
            session.flush()
            _audit(session, clinician.id, "alert.acknowledge", alert)
        return AlertRead.model_validate(alert)


def resolve(session: Session, clinician: Principal, alert_id: uuid.UUID) -> AlertRead:
    """The clinician closes the episode by hand (``resolution: by_hand``), audited; the rules
    raise no new alert for the same episode. Idempotent."""
    subject = _owned_alert(session, clinician, alert_id)
    with write_transaction(session, subject):
        alert = session.get(Alert, alert_id, populate_existing=True)
        assert alert is not None
        if alert.state != "resolved":
            _resolve(session, alert, clinician.id, "by_hand")
        return AlertRead.model_validate(alert)


# a subject's rule settings


def _rules_read(session: Session, subject: Subject, settings: Settings | None) -> AlertRulesRead:
    base = defaults(settings)
    given = _overrides(session, subject.id)
    return AlertRulesRead(
        defaults=base.as_rules(), overrides=given, effective=base.overlaid(given).as_rules()
    )


def get_rules(
    session: Session, subject: Subject, settings: Settings | None = None
) -> AlertRulesRead:
    return _rules_read(session, subject, settings)


def put_rules(
    session: Session,
    principal: Principal,
    subject: Subject,
    payload: AlertRulesPut,
    settings: Settings | None = None,
) -> AlertRulesRead:
    """Replace the subject's overrides, audited (the rules changed, not their values), and
    re-evaluate its alerts under the new settings in the same transaction."""
    given = payload.overrides()
    with write_transaction(session, subject):
        row = session.get(AlertRuleOverride, subject.id, populate_existing=True)
        if row is None:
            row = AlertRuleOverride(subject_id=subject.id, rules=given)
            session.add(row)
        row.rules, row.updated_at, row.updated_by = given, utcnow(), principal.id
        session.flush()
        repository.add_audit(
            session, principal.id, "alert_rules.put", subject.id, {"rules": sorted(given)}
        )
        evaluate(session, subject, lookback_start(subject), settings)  # every day may change
        return _rules_read(session, subject, settings)
