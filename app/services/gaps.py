"""Use case: a plan restarted from the first day back after a gap in the logs (decision 0033).

While nothing is logged the plan's reference keeps moving and the controllers' memory sums
the distance to it, so on the first day back the advice would catch up on the weeks missed. A
gap of more than ``SafetyRails.replan_gap_days`` therefore starts a new plan version on the
first day back: the same goal and bounds, its reference from the output of that morning with
a flat start, its memory from zero, and its target date moved out only as far as the safe
rate needs.
"""

from __future__ import annotations

import math
from datetime import date, timedelta

from sqlalchemy.orm import Session

from app import limits
from app.db import repository
from app.db.models import Plan, Principal, Subject
from app.services import estimation

PEAK_SHARE_OF_WEEKLY_CAP = 0.75
"""The re-planned reference asks at its steepest for this share of the weekly loss cap, so the
cap on the advice keeps room to act (a flat start and end: the cubic's peak slope is 1.5 times
its mean)."""


def replan_after_gap(
    session: Session,
    principal: Principal,
    subject: Subject,
    plan: Plan | None,
    first: date,
    weight_kg: float | None,
) -> Plan | None:
    """The plan the write of days from ``first`` on advises under: a new version starting on
    ``first`` when ``first`` comes after every stored day log with more than the gap limit of
    days between (audited as ``plan.replan``), else ``plan``. ``weight_kg``: the weight logged
    on ``first``, if any (the new reference's start for a body-mass plan). Call before the
    write's days are stored."""
    if plan is None:
        return None
    previous = repository.last_day_log_date(session, subject.id)
    rails = estimation.safety_rails()
    if previous is None or (first - previous).days - 1 <= rails.replan_gap_days:
        return plan
    gap = (first - previous).days - 1
    y0, weight = _start_output(session, subject, plan, previous, weight_kg)
    earliest = _earliest_target(first, y0, weight, plan, rails.max_weekly_loss)
    target = max(plan.target_date, earliest)
    target = min(target, limits.last_history_date(subject.baseline_date))
    new = Plan(
        subject_id=subject.id, version=plan.version + 1, output=plan.output,
        controller=plan.controller, target_kg=plan.target_kg, target_date=target,
        initial_slope_kg_per_day=0.0, ei_min=plan.ei_min, ei_max=plan.ei_max,
        delta_min=plan.delta_min, delta_max=plan.delta_max,
        ei_change_weight=plan.ei_change_weight, delta_change_weight=plan.delta_change_weight,
        max_lean_fraction_of_loss=plan.max_lean_fraction_of_loss, starts_on=first,
    )  # fmt: skip
    session.add(new)
    session.flush()
    repository.add_audit(
        session, principal.id, "plan.replan", subject.id,
        {"plan_version": new.version, "gap_days": gap, "starts_on": first.isoformat(),
         "target_date": target.isoformat()},
    )  # fmt: skip
    return new


def _start_output(
    session: Session, subject: Subject, plan: Plan, previous: date, weight_kg: float | None
) -> tuple[float, float]:
    """The output the new reference will start near and the body mass then: the weight logged
    on the first day back, else the latest stored estimate's (before the gap)."""
    rows = repository.list_estimates(session, subject.id, to_date=previous + timedelta(days=1))
    weight = float(rows[-1].weight_kg) if rows else subject.baseline_weight_kg
    fat = float(rows[-1].fat_mass_kg) if rows else subject.baseline_fat_mass_kg
    if weight_kg is not None:
        fat, weight = fat + weight_kg - weight, weight_kg
    return (weight if plan.output == "body_mass" else fat), weight


def _earliest_target(start: date, y0: float, weight: float, plan: Plan, weekly_cap: float) -> date:
    """The earliest target date at which the re-planned cubic (flat at both ends: its steepest
    slope is 1.5 times the mean) asks for no more than :data:`PEAK_SHARE_OF_WEEKLY_CAP` of the
    weekly cap, taken against the lower of the body mass at the start and at the target."""
    change = abs(plan.target_kg - y0)
    if change == 0:
        return start + timedelta(days=1)
    mass = min(weight, weight + plan.target_kg - y0)
    per_day = PEAK_SHARE_OF_WEEKLY_CAP * weekly_cap * max(mass, 1.0) / 7.0
    return start + timedelta(days=max(1, math.ceil(1.5 * change / per_day)))
