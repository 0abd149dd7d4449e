"""Resuming a replay (issue 21, item 6): resuming the observer from the stored estimate of any
morning gives the mornings a full replay from the baseline gives, on generated histories (gaps
in every input, assumed inputs, DXA with and without lean mass, histories long enough for the
compiled day loop and short enough for the pure-Python one, either side of the resume).

The core level (``observer.replay(start=...)``) here; the service level (the write path's
resume from stored estimates and controller memory) is checked in test_day_writes.py.
"""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from app.core.model import ControlModel
from app.core.observer import DayInput, Measurement, StateEstimate, replay
from app.core.parameters import Baseline, ModelParameters, ObserverGains

BASE = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3500.0)
MODEL = ControlModel.fitted(ModelParameters(), BASE, 10.0, 35.0)
GAINS = ObserverGains()
KG = 1e-10  # the compiled and the pure-Python loops agree to rounding (to the bit on x86-64)

maybe = st.none() | st.just(float("nan"))  # both read as "not logged"


@st.composite
def histories(
    draw: st.DrawFn,
) -> tuple[list[DayInput], list[Measurement], dict[int, tuple[float, float]], int]:
    last_day = draw(st.integers(1, 90))
    logs = []
    weight = 100.0
    for day in range(last_day + 1):
        if draw(st.integers(0, 9)) == 0:
            continue  # nothing logged that day
        weight += draw(st.floats(-0.6, 0.6))
        logs.append(
            DayInput(
                day,
                weight=draw(maybe | st.just(weight)),
                EI=draw(maybe | st.floats(1500.0, 4500.0)),
                delta=draw(maybe | st.floats(0.0, 20.0)),
                ci_ratio=draw(st.none() | st.floats(0.3, 1.5)),
            )
        )
    dxa_days = draw(st.sets(st.integers(0, last_day), max_size=3))
    measurements = [
        Measurement(
            day,
            F=draw(st.floats(20.0, 40.0)),
            L=draw(st.none() | st.floats(35.0, 55.0)),
            ECF=draw(st.none() | st.floats(20.0, 30.0)),
        )
        for day in sorted(dxa_days)
    ]
    assumed_days = draw(st.sets(st.integers(0, last_day), max_size=10))
    assumed = {
        day: (draw(st.floats(2000.0, 4000.0)), draw(st.floats(0.0, 15.0)))
        for day in sorted(assumed_days)
    }
    return logs, measurements, assumed, last_day


def _same(got: list[StateEstimate], ref: list[StateEstimate]) -> None:
    assert len(got) == len(ref)
    for g, r in zip(got, ref, strict=True):
        assert (g.day, g.measured_weight, g.days_since_measurement, g.inputs_assumed) == (
            r.day,
            r.measured_weight,
            r.days_since_measurement,
            r.inputs_assumed,
        )
        assert max(abs(a - b) for a, b in zip(g.x, r.x, strict=True)) <= KG, (g, r)
        assert abs(g.q - r.q) <= 1e-14 * max(1.0, abs(r.q))
        if r.weight_residual is None:
            assert g.weight_residual is None
        else:
            assert abs(g.weight_residual - r.weight_residual) <= KG


@given(histories(), st.data())
def test_resuming_from_any_morning_equals_the_full_replay(
    history: tuple[list[DayInput], list[Measurement], dict[int, tuple[float, float]], int],
    data: st.DataObject,
) -> None:
    logs, measurements, assumed, last_day = history
    full = replay(MODEL, GAINS, logs, measurements, last_day, assumed)
    assert [e.day for e in full] == list(range(last_day + 1))
    day = data.draw(st.integers(0, last_day), label="resume from")
    resumed = replay(MODEL, GAINS, logs, measurements, last_day, assumed, start=full[day])
    _same(resumed, full[day:])


@given(histories(), st.data())
def test_resuming_twice_equals_resuming_once(
    history: tuple[list[DayInput], list[Measurement], dict[int, tuple[float, float]], int],
    data: st.DataObject,
) -> None:
    # a write resumes from what an earlier resumed write stored
    logs, measurements, assumed, last_day = history
    first = data.draw(st.integers(0, last_day), label="first resume")
    second = data.draw(st.integers(first, last_day), label="second resume")
    full = replay(MODEL, GAINS, logs, measurements, last_day, assumed)
    once = replay(MODEL, GAINS, logs, measurements, last_day, assumed, start=full[first])
    twice = replay(MODEL, GAINS, logs, measurements, last_day, assumed, start=once[second - first])
    _same(twice, full[second:])
