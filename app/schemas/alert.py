"""Alerts and a subject's alert-rule settings (issue 31 item 2; app.core.alerts)."""

from __future__ import annotations

import uuid
from datetime import date, datetime
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, Strict

from app.core.alerts import MAX_RULE_DAYS, Rule
from app.schemas.common import InputModel, ReadModel, WholeNumber

AlertState = Literal["open", "acknowledged", "resolved"]

Days = Annotated[
    int, Strict(), Field(ge=1, le=MAX_RULE_DAYS, description="Days (1-30)"), WholeNumber
]
Enabled = Annotated[bool, Field(description="false: the rule raises nothing for this subject")]


class AlertRead(ReadModel):
    """One episode of a rule: raised once, ``open`` until acknowledged, ``resolved``
    automatically when the condition clears (``resolution: cleared``) or by hand
    (``by_hand``). ``evidence`` holds the values and dates behind it; ``started_on`` is the
    first day the condition held, ``last_seen_on`` the latest."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "id": "6f1c2b9e-3a7d-4e21-9b0c-1d2e3f4a5b6c",
                    "subject_id": "0b6f2f0e-8a1c-4c53-9a43-7c7b1d1f3a10",
                    "rule": "no_weigh_in",
                    "state": "open",
                    "started_on": "2026-03-06",
                    "last_seen_on": "2026-03-08",
                    "evidence": {"last_weighed_on": "2026-03-02", "days_without": 6},
                    "raised_at": "2026-03-06T07:00:00Z",
                    "acknowledged_at": None,
                    "acknowledged_by": None,
                    "resolved_at": None,
                    "resolved_by": None,
                    "resolution": None,
                }
            ]
        }
    )

    id: uuid.UUID
    subject_id: uuid.UUID
    rule: Rule
    state: AlertState
    started_on: date
    last_seen_on: date
    evidence: dict[str, Any]
    raised_at: datetime
    acknowledged_at: datetime | None
    acknowledged_by: uuid.UUID | None = Field(description="Who acknowledged it")
    resolved_at: datetime | None
    resolved_by: uuid.UUID | None = Field(description="Who resolved it (null: the rules did)")
    resolution: Literal["cleared", "by_hand"] | None


class DaysRule(InputModel):
    enabled: Enabled | None = None
    days: Days | None = None


class OffReferenceRule(InputModel):
    enabled: Enabled | None = None
    kg: (
        Annotated[float, Strict(), Field(ge=0.1, le=50, description="kg off the reference")] | None
    ) = None


class FlagRule(InputModel):
    enabled: Enabled | None = None


class FluidShiftRule(InputModel):
    enabled: Enabled | None = None
    sd: (
        Annotated[
            float,
            Strict(),
            Field(ge=1, le=50, description="CUSUM of the weigh-in scores (sd) that raises it"),
        ]
        | None
    ) = None


class WrongPersonRule(InputModel):
    enabled: Enabled | None = None
    sd: (
        Annotated[
            float, Strict(), Field(ge=3, le=50, description="A morning's score (sd) that raises it")
        ]
        | None
    ) = None


class AdherenceRule(InputModel):
    enabled: Enabled | None = None
    level: (
        Annotated[float, Strict(), Field(ge=0, le=1, description="Adherence below this raises it")]
        | None
    ) = None
    days: Days | None = None


class AlertRulesPut(InputModel):
    """A subject's overrides, replacing the ones stored: a rule or setting left out follows
    the deployment's default (``APP_ALERT_*``)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "no_weigh_in": {"days": 2},
                    "fluid_shift": {"sd": 2.5},
                    "low_adherence": {"enabled": False},
                }
            ]
        }
    )

    no_weigh_in: DaysRule | None = None
    no_intake_log: DaysRule | None = None
    off_reference: OffReferenceRule | None = None
    saturated: DaysRule | None = None
    safety_limit: DaysRule | None = None
    held_measurement: FlagRule | None = None
    fluid_shift: FluidShiftRule | None = None
    wrong_person: WrongPersonRule | None = None
    low_adherence: AdherenceRule | None = None

    def overrides(self) -> dict[str, dict[str, Any]]:
        """The given settings only: ``{rule: {setting: value}}``."""
        out: dict[str, dict[str, Any]] = {}
        for name in type(self).model_fields:
            rule = getattr(self, name)
            if rule is None:
                continue
            given = {k: v for k, v in rule.model_dump().items() if v is not None}
            if given:
                out[name] = given
        return out


class AlertRulesRead(ReadModel):
    """A subject's alert rules: the deployment's ``defaults``, the subject's ``overrides``
    and the ``effective`` settings the rules run with (overrides laid over defaults)."""

    defaults: dict[str, dict[str, Any]]
    overrides: dict[str, dict[str, Any]]
    effective: dict[str, dict[str, Any]]
