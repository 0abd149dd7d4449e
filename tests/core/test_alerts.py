"""The alert rules as pure functions: days in, episodes out (app.core.alerts)."""

from __future__ import annotations

from dataclasses import replace
from datetime import date, timedelta

import pytest

from app.core import alerts
from app.core.errors import ParameterError

D0 = date(2026, 3, 2)


def _d(k: int) -> date:
    return D0 + timedelta(days=k)


def _history(days: dict[int, alerts.Day], last: int, **kw: object) -> alerts.History:
    return alerts.History(_d(0), _d(last), {_d(k): v for k, v in days.items()}, **kw)  # type: ignore[arg-type]


def _only(rule: str, **settings: object) -> alerts.RuleSettings:
    return alerts.RuleSettings(**settings, disabled=frozenset(set(alerts.RULES) - {rule}))  # type: ignore[arg-type]


def test_no_weigh_in_starts_on_the_nth_day_and_clears_with_the_next_weigh_in() -> None:
    days = {k: alerts.Day(_d(k), weighed=True) for k in (0, 1, 9)}
    found = alerts.evaluate(_history(days, 12), _only("no_weigh_in", no_weigh_in_days=4))
    assert [(e.started_on, e.last_on, e.ongoing) for e in found] == [(_d(5), _d(8), False)]
    assert found[0].evidence["last_weighed_on"] == _d(1).isoformat()
    assert found[0].evidence["days_without"] == 7
    # nothing since day 9: ongoing on day 13
    ongoing = alerts.evaluate(_history(days, 13), _only("no_weigh_in", no_weigh_in_days=4))
    assert [(e.started_on, e.ongoing) for e in ongoing] == [(_d(5), False), (_d(13), True)]


def test_the_weigh_in_before_the_window_counts() -> None:
    found = alerts.evaluate(
        _history({}, 2, last_weighed_before=_d(-3)), _only("no_weigh_in", no_weigh_in_days=4)
    )
    assert [(e.started_on, e.ongoing) for e in found] == [(_d(1), True)]


def test_saturation_counts_a_run_from_its_nth_day() -> None:
    status = ["ok", "saturated", "saturated", "ok", "saturated", "saturated", "saturated"]
    days = {k: alerts.Day(_d(k), status=s) for k, s in enumerate(status)}
    found = alerts.evaluate(_history(days, 6), _only("saturated", saturated_days=3))
    assert [(e.started_on, e.last_on, e.ongoing) for e in found] == [(_d(6), _d(6), True)]
    assert found[0].evidence["run_started_on"] == _d(4).isoformat()


def test_only_the_safety_limits_count_as_binding() -> None:
    bounds = [
        ("energy_intake_min",),
        ("clinical_floor",),
        ("max_weekly_loss", "x"),
        ("max_lean_fraction_of_loss",),
    ]
    days = {k: alerts.Day(_d(k), status="ok", active_bounds=b) for k, b in enumerate(bounds)}
    found = alerts.evaluate(_history(days, 3), _only("safety_limit", safety_limit_days=3))
    assert [(e.started_on, e.ongoing) for e in found] == [(_d(3), True)]
    assert found[0].evidence["limits"] == ["max_lean_fraction_of_loss"]


def test_off_reference_either_side() -> None:
    days = {
        0: alerts.Day(_d(0), status="ok", output_kg=100.0, reference_kg=97.5),
        1: alerts.Day(_d(1), status="ok", output_kg=98.0, reference_kg=97.4),
        2: alerts.Day(_d(2), status="ok", output_kg=95.0, reference_kg=97.3),
    }
    found = alerts.evaluate(_history(days, 2), _only("off_reference", off_reference_kg=2.0))
    assert [(e.started_on, e.evidence["off_kg"]) for e in found] == [(_d(0), 2.5), (_d(2), -2.3)]


def test_the_fluid_cusum_catches_a_gain_no_single_morning_shows() -> None:
    scores = [0.2, -0.4, 1.5, 1.6, 1.8, 0.1, -1.0, -0.5, -0.5]
    days = {k: alerts.Day(_d(k), weight_score_sd=s) for k, s in enumerate(scores)}
    found = alerts.evaluate(_history(days, 8), _only("fluid_shift", fluid_shift_sd=3.0))
    # 1.0 + 1.1 + 1.3 = 3.4 on day 4; 3.0 on day 5; then below
    assert [(e.started_on, e.last_on, e.ongoing) for e in found] == [(_d(4), _d(5), False)]
    assert found[0].evidence["cusum_sd"] == pytest.approx(3.0)
    # a single morning at 3.5 sd raises it on its own; the same scores drifting down never do
    one = {0: alerts.Day(_d(0), weight_score_sd=3.5)}
    assert len(alerts.evaluate(_history(one, 0), _only("fluid_shift", fluid_shift_sd=3.0))) == 1
    down = {k: alerts.Day(_d(k), weight_score_sd=-s) for k, s in enumerate(scores)}
    assert alerts.evaluate(_history(down, 8), _only("fluid_shift", fluid_shift_sd=3.0)) == []


def test_unweighed_mornings_neither_break_nor_extend_an_episode() -> None:
    days = {
        0: alerts.Day(_d(0), weight_score_sd=9.0),
        2: alerts.Day(_d(2), weight_score_sd=-9.5),
        3: alerts.Day(_d(3), weight_score_sd=0.1),
    }
    found = alerts.evaluate(_history(days, 5), _only("wrong_person"))
    assert [(e.started_on, e.last_on, e.ongoing) for e in found] == [(_d(0), _d(2), False)]
    ongoing = alerts.evaluate(_history({0: days[0]}, 5), _only("wrong_person"))
    assert [e.ongoing for e in ongoing] == [True]  # nothing since: not known to be over


def test_low_adherence_needs_its_days_in_a_row() -> None:
    values = [0.5, 0.5, 0.9, 0.5, 0.5, 0.5]
    days = {k: alerts.Day(_d(k), adherence=a) for k, a in enumerate(values)}
    rule = _only("low_adherence", low_adherence_level=0.6, low_adherence_days=3)
    found = alerts.evaluate(_history(days, 5), rule)
    assert [(e.started_on, e.ongoing) for e in found] == [(_d(5), True)]


def test_each_held_measurement_is_its_own_episode() -> None:
    held = [alerts.Held("b", _d(9), 31.0, "far"), alerts.Held("a", _d(3), 30.0, None)]
    found = alerts.evaluate(_history({}, 10, held=held), _only("held_measurement"))
    assert [(e.started_on, e.evidence["measurement_id"]) for e in found] == [
        (_d(3), "a"),
        (_d(9), "b"),
    ]


def test_overrides_lay_over_defaults_and_disabled_rules_raise_nothing() -> None:
    base = alerts.RuleSettings()
    mine = base.overlaid({"no_weigh_in": {"days": 2}, "fluid_shift": {"enabled": False}})
    assert mine.no_weigh_in_days == 2
    assert not mine.enabled("fluid_shift")
    assert mine.overlaid({"fluid_shift": {"enabled": True}}).enabled("fluid_shift")
    assert mine.as_rules()["no_weigh_in"] == {"enabled": True, "days": 2}
    days = {0: alerts.Day(_d(0), weight_score_sd=9.0)}
    assert [e.rule for e in alerts.evaluate(_history(days, 0), mine)] == ["wrong_person"]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("no_weigh_in_days", 0),
        ("saturated_days", 2.5),
        ("low_adherence_level", 1.5),
        ("wrong_person_sd", 2),
    ],
)
def test_settings_out_of_range_name_the_field(field: str, value: object) -> None:
    with pytest.raises(ParameterError) as info:
        alerts.RuleSettings(**{field: value})  # type: ignore[arg-type]
    assert field in str(info.value)


def test_a_fluid_verdict_does_not_depend_on_where_the_window_starts() -> None:
    scores = [2.5, 2.0, -0.3, 0.4, 1.9, 2.2, 0.3, -0.2, 1.4, 1.6, 1.1, -1.0, 0.2, 2.8, 0.6]
    days = {_d(k): alerts.Day(_d(k), weight_score_sd=s) for k, s in enumerate(scores)}
    rule = _only("fluid_shift", fluid_shift_sd=2.5)
    whole = alerts.evaluate(alerts.History(_d(0), _d(14), days), rule)
    late = alerts.evaluate(alerts.History(_d(3), _d(14), days), rule)
    after = alerts.FLUID_WINDOW_DAYS + 3
    assert whole  # something to compare
    assert [(e.started_on, e.last_on) for e in whole if e.started_on >= _d(after)] == [
        (e.started_on, e.last_on) for e in late if e.started_on >= _d(after)
    ]


def test_a_lasting_ecf_rise_raises_the_fluid_alert_without_surprising_weigh_ins() -> None:
    ecf = [20.0, 20.1, 20.0, 20.4, 20.9, 21.3, 21.4, 21.4]
    days = {k: alerts.Day(_d(k), weight_score_sd=0.3, ecf_kg=e) for k, e in enumerate(ecf)}
    rule = _only("fluid_shift", fluid_shift_sd=3.0, fluid_shift_ecf_kg=1.2)
    found = alerts.evaluate(_history(days, 7), rule)
    # 21.3 - 20.0 = 1.3 kg on day 5, within the week through day 7
    assert [(e.started_on, e.ongoing) for e in found] == [(_d(5), True)]
    assert found[0].evidence["ecf_rise_kg"] == pytest.approx(1.4)
    higher = alerts.evaluate(_history(days, 7), replace(rule, fluid_shift_ecf_kg=1.5))
    assert higher == []


def test_time_alone_raises_nothing_for_a_day_not_yet_come() -> None:
    days = {0: alerts.Day(_d(0), weighed=True), 4: alerts.Day(_d(4), status="saturated")}
    rule = _only("no_weigh_in", no_weigh_in_days=4)
    assert alerts.evaluate(_history(days, 4, today=_d(3)), rule) == []
    assert [e.started_on for e in alerts.evaluate(_history(days, 4, today=_d(4)), rule)] == [_d(4)]
