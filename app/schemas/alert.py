"""Alerts and a subject's alert-rule settings (issue 31 item 2; app.core.alerts)."""

from __future__ import annotations

import uuid
from datetime import date, datetime
from typing import Annotated, Any, Literal

from pydantic import ConfigDict, Field, Strict

from app.core.alerts import MAX_RULE_DAYS, Rule
from app.schemas.common import InputModel, ReadModel, WholeNumber

AlertState = Literal["open", "acknowledged", "resolved"]

Days = Annotated[int, Strict(), Field(ge=1, le=MAX_RULE_DAYS), WholeNumber]
Kg = Annotated[float, Strict(), Field(ge=0.1, le=50)]
Level = Annotated[float, Strict(), Field(ge=0, le=1)]
Switch = Annotated[bool, Strict()]  # true or false, not 0, 1 or "yes"


def _rule(description: str) -> Any:
    """An optional setting (null or left out: the default)."""
    return Field(default=None, description=description)


def _enabled() -> Any:
    return _rule("false: the rule raises nothing for this subject")


def _days(what: str) -> Any:
    return Field(default=None, description=f"{what} (days, 1-{MAX_RULE_DAYS})")


class AlertRead(ReadModel):
    """One episode of a rule: raised once, ``open`` until acknowledged, ``resolved``
    automatically when the condition clears (``resolution: cleared``) or by hand
    (``by_hand``). ``evidence`` holds the values and dates behind it; ``started_on`` is the
    first day the condition held, ``last_seen_on`` the latest."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{
                "id": "6f1c2b9e-3a7d-4e21-9b0c-1d2e3f4a5b6c",
                "subject_id": "0b6f2f0e-8a1c-4c53-9a43-7c7b1d1f3a10",
                "rule": "no_weigh_in", "state": "open",
                "started_on": "2026-03-06", "last_seen_on": "2026-03-08",
                "evidence": {"last_weighed_on": "2026-03-02", "days_without": 6},
                "raised_at": "2026-03-06T07:00:00Z", "acknowledged_at": None,
                "acknowledged_by": None, "resolved_at": None, "resolved_by": None,
                "resolution": None,
            }]
        }
    )  # fmt: skip

    id: uuid.UUID = Field(description="The alert's id")
    subject_id: uuid.UUID = Field(description="The subject's id")
    rule: Rule = Field(description="The rule that raised it (app.core.alerts)")
    state: AlertState = Field(description="open, acknowledged or resolved")
    started_on: date = Field(description="The first day the condition held")
    last_seen_on: date = Field(description="The latest day the condition was seen holding")
    evidence: dict[str, Any] = Field(description="The values and dates behind it, by rule")
    raised_at: datetime = Field(description="When it was raised")
    acknowledged_at: datetime | None = Field(description="When it was acknowledged")
    acknowledged_by: uuid.UUID | None = Field(description="Who acknowledged it")
    resolved_at: datetime | None = Field(description="When it was resolved")
    resolved_by: uuid.UUID | None = Field(description="Who resolved it (null: the rules did)")
    resolution: Literal["cleared", "by_hand"] | None = Field(
        description="cleared: the condition no longer holds; by_hand: a clinician resolved it"
    )


def _example(**values: Any) -> ConfigDict:
    return ConfigDict(json_schema_extra={"examples": [values]})


class DaysRule(InputModel):
    """A rule set off by a number of days."""

    model_config = _example(days=4)
    enabled: Switch | None = _enabled()
    days: Days | None = _days("How many days set it off")


class OffReferenceRule(InputModel):
    """More than ``kg`` off the plan's reference."""

    model_config = _example(kg=2.0)
    enabled: Switch | None = _enabled()
    kg: Kg | None = _rule("kg off the reference (0.1-50)")


class FlagRule(InputModel):
    """A rule without a setting."""

    model_config = _example(enabled=False)
    enabled: Switch | None = _enabled()


class FluidShiftRule(InputModel):
    """A weight gain beyond the estimator's prediction that keeps coming back."""

    model_config = _example(sd=3.0)
    enabled: Switch | None = _enabled()
    sd: Annotated[float, Strict(), Field(ge=1, le=50)] | None = Field(
        default=None, description="The CUSUM of the weigh-in scores that raises it (sd, 1-50)"
    )
    ecf_kg: Annotated[float, Strict(), Field(ge=0.2, le=20)] | None = Field(
        default=None,
        description="A rise of the estimated ECF within a week that raises it (kg, 0.2-20)",
    )


class WrongPersonRule(InputModel):
    """A morning's weigh-in far from the estimator's prediction."""

    model_config = _example(sd=8.0)
    enabled: Switch | None = _enabled()
    sd: Annotated[float, Strict(), Field(ge=3, le=50)] | None = Field(
        default=None, description="A morning's score that raises it (sd, 3-50)"
    )


class AdherenceRule(InputModel):
    """Adherence below ``level`` for ``days`` in a row."""

    model_config = _example(level=0.6, days=7)
    enabled: Switch | None = _enabled()
    level: Level | None = _rule("Adherence below this (0-1)")
    days: Days | None = _days("How many days in a row")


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

    no_weigh_in: DaysRule | None = _rule("No weigh-in for N days")
    no_intake_log: DaysRule | None = _rule("No intake log for N days")
    off_reference: OffReferenceRule | None = Field(
        default=None, description="More than X kg off the reference"
    )
    saturated: DaysRule | None = _rule("Saturated N days in a row")
    safety_limit: DaysRule | None = Field(
        default=None, description="A safety limit binding N days in a row"
    )
    held_measurement: FlagRule | None = Field(
        default=None, description="A DXA result awaiting confirmation"
    )
    fluid_shift: FluidShiftRule | None = _rule("A suspected fluid shift")
    wrong_person: WrongPersonRule | None = Field(
        default=None, description="A suspected wrong-person weigh-in"
    )
    low_adherence: AdherenceRule | None = _rule("Adherence below a level")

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

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{
                "defaults": {"no_weigh_in": {"enabled": True, "days": 4}},
                "overrides": {"no_weigh_in": {"days": 2}},
                "effective": {"no_weigh_in": {"enabled": True, "days": 2}},
            }]
        }
    )  # fmt: skip

    defaults: dict[str, dict[str, Any]] = Field(
        description="The deployment's settings (APP_ALERT_*), by rule"
    )
    overrides: dict[str, dict[str, Any]] = Field(description="This subject's, by rule")
    effective: dict[str, dict[str, Any]] = Field(
        description="What the rules run with: the overrides laid over the defaults"
    )
