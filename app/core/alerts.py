"""Alert rules: a subject's recent days in, the episodes each rule finds out (issue 31 item 2).

A rule holds or not on each calendar day of a window; an **episode** is a run of days on which
it holds (days the rule cannot judge, such as an unweighed morning for the fluid rule, neither
break nor extend a run). The service stores one alert per episode, so re-evaluating the same
days finds the same episodes again and raises nothing new.

=================  ====================================================================  =========
rule               holds on day t when                                                   settings
=================  ====================================================================  =========
no_weigh_in        no weigh-in on the ``days`` days up to t                               days
no_intake_log      no intake log on the ``days`` days up to t                             days
off_reference      the day's recommendation has the output more than ``kg`` off the       kg
                   reference (either side)
saturated          the day's recommendation is ``saturated``, ``days`` in a row           days
safety_limit       a safety limit (clinical floor, weekly-loss cap, lean share of the      days
                   loss) binds the day's recommendation, ``days`` in a row
held_measurement   a DXA result is held for a clinician's confirmation (one episode each)  --
fluid_shift        the one-sided CUSUM of the mornings' weigh-in scores (sd above the      sd
                   estimator's prediction, less a slack of ``CUSUM_SLACK_SD`` a morning)
                   over the last ``FLUID_WINDOW_DAYS`` days reaches ``sd`` (a gain that
                   keeps coming back, or one morning far out), or the estimated ECF     ecf_kg
                   rose ``ecf_kg`` above its lowest of those days
wrong_person       a morning's weigh-in score is ``sd`` or more from the prediction        sd
                   (either side): someone else on the scale, or a typo
low_adherence      the estimate's adherence is below ``level``, ``days`` in a row          level,
                                                                                         days
=================  ====================================================================  =========

Pure: dates and values in, frozen dataclasses out; the evaluation date is an argument.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from datetime import date, timedelta
from typing import Any, Literal, get_args

from app.core.errors import ParameterError
from app.core.vocabulary import SAFETY_LIMITS

Rule = Literal[
    "no_weigh_in",
    "no_intake_log",
    "off_reference",
    "saturated",
    "safety_limit",
    "held_measurement",
    "fluid_shift",
    "wrong_person",
    "low_adherence",
]
RULES: tuple[Rule, ...] = get_args(Rule)
CUSUM_SLACK_SD = 0.5
"""What the fluid CUSUM forgives a morning (sd): half a standard deviation, the usual choice
for a shift of about one sd a morning."""

MEMORY_RULES: frozenset[Rule] = frozenset(
    {"saturated", "safety_limit", "low_adherence", "fluid_shift"}
)
"""The rules whose verdict on a day depends on the days before it (a run, the fluid week):
judged from later in an episode, they may find it shorter, or not at all. The others judge a
day by that day alone (the gap rules from the latest log before it, which the history
carries)."""

FLUID_WINDOW_DAYS = 7
"""The fluid CUSUM's memory: the mornings of the last week."""

MAX_RULE_DAYS = 30
"""The longest run any rule may ask for: the days before a window the service reads."""

# each rule's parameters: (name, low, high, integer)
PARAMETERS: dict[Rule, tuple[tuple[str, float, float, bool], ...]] = {
    "no_weigh_in": (("days", 1, MAX_RULE_DAYS, True),),
    "no_intake_log": (("days", 1, MAX_RULE_DAYS, True),),
    "off_reference": (("kg", 0.1, 50.0, False),),
    "saturated": (("days", 1, MAX_RULE_DAYS, True),),
    "safety_limit": (("days", 1, MAX_RULE_DAYS, True),),
    "held_measurement": (),
    "fluid_shift": (("sd", 1.0, 50.0, False), ("ecf_kg", 0.2, 20.0, False)),
    "wrong_person": (("sd", 3.0, 50.0, False),),
    "low_adherence": (("level", 0.0, 1.0, False), ("days", 1, MAX_RULE_DAYS, True)),
}


@dataclass(frozen=True, slots=True)
class RuleSettings:
    """Every rule's settings; a field is ``<rule>_<parameter>`` (:data:`PARAMETERS`), and
    ``disabled`` names the rules that raise nothing. The defaults are the service's."""

    no_weigh_in_days: int = 4
    no_intake_log_days: int = 4
    off_reference_kg: float = 2.0
    saturated_days: int = 3
    safety_limit_days: int = 3
    fluid_shift_sd: float = 3.0
    fluid_shift_ecf_kg: float = 1.5
    wrong_person_sd: float = 8.0
    low_adherence_level: float = 0.6
    low_adherence_days: int = 7
    disabled: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        for rule, params in PARAMETERS.items():
            for name, low, high, integer in params:
                v = getattr(self, f"{rule}_{name}")
                if integer and (not isinstance(v, int) or isinstance(v, bool)):
                    raise ParameterError(f"{rule}_{name}", f"must be an integer, got {v!r}")
                if not (low <= v <= high):
                    raise ParameterError(f"{rule}_{name}", f"must be in [{low}, {high}], got {v!r}")
        unknown = set(self.disabled) - set(RULES)
        if unknown:
            raise ParameterError("disabled", f"unknown rules {sorted(unknown)}")

    def enabled(self, rule: Rule) -> bool:
        return rule not in self.disabled

    def memory_days(self) -> int:
        """The most days before a day its verdict may depend on (a run's length, the fluid
        week): an evaluation that reads this many days before the first it judges judges
        that one as it would with the whole history."""
        runs: list[int] = [
            getattr(self, f"{rule}_days")
            for rule in ("saturated", "safety_limit", "low_adherence")
            if self.enabled(rule)
        ]
        return max([FLUID_WINDOW_DAYS, *runs])

    def overlaid(self, overrides: Mapping[str, Mapping[str, Any]]) -> RuleSettings:
        """These settings with ``overrides`` laid over them: ``{rule: {parameter: value,
        "enabled": bool}}`` (the shape a subject's overrides are stored in)."""
        changes: dict[str, Any] = {}
        disabled = set(self.disabled)
        for rule, given in overrides.items():
            for name, value in given.items():
                if name == "enabled":
                    (disabled.discard if value else disabled.add)(rule)
                else:
                    changes[f"{rule}_{name}"] = value
        return replace(self, **changes, disabled=frozenset(disabled))

    def as_rules(self) -> dict[str, dict[str, Any]]:
        """``{rule: {"enabled": bool, parameter: value}}`` for every rule."""
        return {
            rule: {
                "enabled": self.enabled(rule),
                **{name: getattr(self, f"{rule}_{name}") for name, *_ in PARAMETERS[rule]},
            }
            for rule in RULES
        }


SETTING_FIELDS = tuple(f.name for f in fields(RuleSettings) if f.name != "disabled")


@dataclass(frozen=True, slots=True)
class Day:
    """What a subject's records say about one day. ``weighed`` / ``intake_logged``: the day's
    log holds a weight / an intake; ``weight_score_sd`` the morning's weigh-in against the
    estimator's prediction (None: not weighed); ``adherence`` the estimate's; the rest the
    latest recommendation issued for the day (None: none issued)."""

    day: date
    weighed: bool = False
    intake_logged: bool = False
    weight_score_sd: float | None = None
    ecf_kg: float | None = None
    adherence: float | None = None
    status: str | None = None
    output_kg: float | None = None
    reference_kg: float | None = None
    active_bounds: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Held:
    """A DXA result held for confirmation."""

    id: str
    day: date
    fat_mass_kg: float
    reason: str | None


@dataclass(frozen=True, slots=True)
class History:
    """A subject's days of ``first .. last`` (``last``: the evaluation date; days not in
    ``days`` hold nothing), the latest weigh-in and intake log before ``first`` (the baseline
    counts as a weigh-in and an intake) and the held measurements."""

    first: date
    last: date
    days: Mapping[date, Day]
    last_weighed_before: date | None = None
    last_logged_before: date | None = None
    held: Sequence[Held] = ()
    # the evaluation date: the rules of days without a log judge no later day (tomorrow's
    # advice is known, tomorrow's weigh-in is not due); None: ``last``
    today: date | None = None

    def __post_init__(self) -> None:
        if self.last < self.first:
            raise ParameterError("last", f"must not be before first {self.first}, got {self.last}")

    def dates(self) -> Iterator[date]:
        d = self.first
        while d <= self.last:
            yield d
            d += timedelta(days=1)


@dataclass(frozen=True, slots=True)
class Episode:
    """A run of days on which ``rule`` held: from ``started_on`` through ``last_on``;
    ``ongoing`` when it still held on the last day the rule could judge."""

    rule: Rule
    started_on: date
    last_on: date
    ongoing: bool
    evidence: dict[str, Any] = field(default_factory=dict)


# a day's verdict: True (holds, with its evidence), False, or None (cannot judge)
Verdict = tuple[bool | None, dict[str, Any]]


def _runs(
    rule: Rule, history: History, judge: Callable[[date], Verdict], min_run: int = 1
) -> list[Episode]:
    """The episodes of ``rule``: runs of days it holds on, each counted from its
    ``min_run``-th day (a run shorter raises nothing); evidence is the run's first day and the
    values of its latest day."""
    out: list[Episode] = []
    run: list[date] = []
    evidence: dict[str, Any] = {}
    last_known: bool | None = None

    def close(ongoing: bool) -> None:
        if len(run) >= min_run:
            out.append(
                Episode(
                    rule,
                    run[min_run - 1],
                    run[-1],
                    ongoing,
                    {"run_started_on": run[0].isoformat(), "run_days": len(run), **evidence},
                )
            )

    for d in history.dates():
        holds, values = judge(d)
        if holds is None:
            continue
        last_known = holds
        if holds:
            run.append(d)
            evidence = values
        elif run:
            close(False)
            run = []
    if run:
        close(bool(last_known))
    return out


def _since(
    history: History, before: date | None, has: Callable[[Day], bool], n: int, key: str
) -> Callable[[date], Verdict]:
    latest = [before]

    def judge(d: date) -> Verdict:
        row = history.days.get(d)
        if row is not None and has(row):
            latest[0] = d
        if latest[0] is None or (history.today is not None and d > history.today):
            return None, {}
        gap = (d - latest[0]).days
        return gap >= n, {key: latest[0].isoformat(), "days_without": gap}

    return judge


def _on_recommendation(
    history: History, test: Callable[[Day], bool], values: Callable[[Day], dict[str, Any]]
) -> Callable[[date], Verdict]:
    def judge(d: date) -> Verdict:
        row = history.days.get(d)
        if row is None or row.status is None:
            return None, {}
        return test(row), {"date": d.isoformat(), **values(row)}

    return judge


def _off(row: Day) -> float:
    if row.output_kg is None or row.reference_kg is None:
        return 0.0
    return row.output_kg - row.reference_kg


def _limits(row: Day) -> list[str]:
    return [b for b in row.active_bounds if b in SAFETY_LIMITS]


def _fluid(history: History, threshold: float, ecf_rise: float) -> Callable[[date], Verdict]:
    """Holds on a weighed morning when the CUSUM of (score - slack) over the mornings of the
    last ``FLUID_WINDOW_DAYS`` days (the largest sum over a run of them ending this morning)
    reaches ``threshold``, or the estimate's ECF has risen by ``ecf_rise`` kg or more above
    its lowest of those days (the estimator taking a lasting gain as fluid). Bounded memory,
    so the verdict on a morning is the same whatever day a window starts on."""

    def judge(d: date) -> Verdict:
        row = history.days.get(d)
        if row is None or row.weight_score_sd is None:
            return None, {}
        total = best = 0.0
        lowest: float | None = None
        for k in range(FLUID_WINDOW_DAYS):
            earlier = history.days.get(d - timedelta(days=k))
            if earlier is None:
                continue
            if earlier.weight_score_sd is not None:
                total += earlier.weight_score_sd - CUSUM_SLACK_SD
                best = max(best, total)
            if k > 0 and earlier.ecf_kg is not None:
                lowest = earlier.ecf_kg if lowest is None else min(lowest, earlier.ecf_kg)
        rise = 0.0 if row.ecf_kg is None or lowest is None else row.ecf_kg - lowest
        return best >= threshold or rise >= ecf_rise, {
            "date": d.isoformat(),
            "weight_score_sd": round(row.weight_score_sd, 2),
            "cusum_sd": round(best, 2),
            "ecf_rise_kg": round(rise, 3),
        }

    return judge


def _scored(history: History, threshold: float) -> Callable[[date], Verdict]:
    def judge(d: date) -> Verdict:
        row = history.days.get(d)
        if row is None or row.weight_score_sd is None:
            return None, {}
        score = row.weight_score_sd
        return abs(score) >= threshold, {"date": d.isoformat(), "weight_score_sd": round(score, 2)}

    return judge


def _adherence(history: History, level: float) -> Callable[[date], Verdict]:
    def judge(d: date) -> Verdict:
        row = history.days.get(d)
        if row is None or row.adherence is None:
            return None, {}
        return row.adherence < level, {"date": d.isoformat(), "adherence": round(row.adherence, 3)}

    return judge


def evaluate(history: History, settings: RuleSettings) -> list[Episode]:
    """The episodes every enabled rule finds in ``history``, rule by rule, oldest first."""
    s = settings
    judges: dict[Rule, tuple[Callable[[date], Verdict], int]] = {
        "no_weigh_in": (
            _since(
                history,
                history.last_weighed_before,
                lambda r: r.weighed,
                s.no_weigh_in_days,
                "last_weighed_on",
            ),
            1,
        ),
        "no_intake_log": (
            _since(
                history,
                history.last_logged_before,
                lambda r: r.intake_logged,
                s.no_intake_log_days,
                "last_logged_on",
            ),
            1,
        ),
        "off_reference": (
            _on_recommendation(
                history,
                lambda r: abs(_off(r)) > s.off_reference_kg,
                lambda r: {
                    "output_kg": r.output_kg,
                    "reference_kg": r.reference_kg,
                    "off_kg": round(_off(r), 2),
                },
            ),
            1,
        ),
        "saturated": (
            _on_recommendation(
                history, lambda r: r.status == "saturated", lambda r: {"status": r.status}
            ),
            s.saturated_days,
        ),
        "safety_limit": (
            _on_recommendation(
                history, lambda r: bool(_limits(r)), lambda r: {"limits": _limits(r)}
            ),
            s.safety_limit_days,
        ),
        "fluid_shift": (_fluid(history, s.fluid_shift_sd, s.fluid_shift_ecf_kg), 1),
        "wrong_person": (_scored(history, s.wrong_person_sd), 1),
        "low_adherence": (_adherence(history, s.low_adherence_level), s.low_adherence_days),
    }
    out: list[Episode] = []
    for rule in RULES:
        if not s.enabled(rule):
            continue
        if rule == "held_measurement":
            out.extend(
                Episode(
                    rule,
                    h.day,
                    h.day,
                    True,
                    {
                        "measurement_id": h.id,
                        "date": h.day.isoformat(),
                        "fat_mass_kg": h.fat_mass_kg,
                        "reason": h.reason,
                    },
                )
                for h in sorted(history.held, key=lambda h: h.day)
            )
            continue
        judge, min_run = judges[rule]
        out.extend(_runs(rule, history, judge, min_run))
    return out
