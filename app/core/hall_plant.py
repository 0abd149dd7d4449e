"""Hall's adult model as the simulated person of a closed-loop scenario.

The scenarios are written in the paper's compartments x = [F, L, ECF] with BM = F + L + ECF.
Hall's model adds glycogen G (with 2.7 kg of water per kg) and adaptive thermogenesis; the
observer, the controllers and the metrics see it through :meth:`HallPlant.compartments`,
(F, L + 3.7 G, ECF): lean mass in the paper's sense holds glycogen and its water, so the
weight is the same number in both views and a fat-mass DXA reads F.

The person matches the scenario's baseline: weight sum(x0) and fat x0[0], at balance on the
scenario's intake EI_bar (PAL = EI_bar / RMR), with the sex, age and height of
:class:`HallSubject` (by default a 40-year-old man of 1.80 m, whose Silva ECF at 100 kg is
24.9 kg against the paper's 25 kg, and whose age-and-BMI body fat is 29.7 kg against 30 kg).
The paper's delta above its baseline delta_bar is added to Hall's baseline delta; the
carbohydrate share of intake is held at the baseline's, so CI / CI_b = EI / EI_b.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from app.core import anthropometry, hall
from app.core.errors import ParameterError
from app.core.model import Forecast, ScheduleEntry, State, check_physical


@dataclass(frozen=True, slots=True)
class HallSubject:
    """Who the simulated person is, beyond the scenario's weight, fat and intake."""

    sex: anthropometry.Sex = "male"
    age: float = 40.0  # years
    height_m: float = 1.80


@dataclass(frozen=True, slots=True)
class HallPlant:
    """A Hall-model person for a scenario; ``delta_bar`` is the paper's baseline delta."""

    model: hall.HallModel
    delta_bar: float = 0.0

    @classmethod
    def for_scenario(
        cls, subject: HallSubject, x0: State, ei_bar: float, delta_bar: float = 0.0
    ) -> HallPlant:
        """The person whose weight is sum(x0), fat x0[0], in balance at ``ei_bar`` kcal/day."""
        return cls.for_subject(subject, x0[0] + x0[1] + x0[2], x0[0], ei_bar, delta_bar)

    @classmethod
    def for_subject(
        cls, subject: HallSubject, weight: float, fat: float, ei_bar: float, delta_bar: float = 0.0
    ) -> HallPlant:
        """The person of ``weight`` and ``fat`` kg in balance at ``ei_bar`` kcal/day."""
        rmr = anthropometry.rmr_mifflin(subject.sex, subject.age, subject.height_m, weight)
        baseline = hall.HallBaseline.build(
            subject.sex, subject.age, subject.height_m, weight, PAL=ei_bar / rmr,
            fat_mass_kg=fat, energy_intake=ei_bar,
        )  # fmt: skip
        return cls(model=hall.HallModel(baseline=baseline), delta_bar=delta_bar)

    @property
    def initial(self) -> hall.HallVector:
        """The day-0 Hall state [F, L, G, ECF, AT]."""
        return self.model.baseline.state

    def compartments(self, x: hall.HallVector) -> State:
        """The paper's view (F, L + 3.7 G, ECF) of a Hall state (kg)."""
        g = 1.0 + self.model.params.glycogen_water
        return (x[0], x[1] + g * x[2], x[3])

    def state_of(self, x: State) -> hall.HallVector:
        """The Hall state of the paper's compartments ``x``, at the baseline glycogen and AT = 0
        (:func:`hall_state`)."""
        return hall_state(x, self.model.baseline.G, self.model.params)

    def step_day(
        self, x: hall.HallVector, EI: float, delta: float, r_scale: float = 1.0
    ) -> hall.HallVector:
        """One day under intake EI (kcal/day) and the paper's delta (kcal/kg/day)."""
        model = self.model if r_scale == 1.0 else replace(self.model, r_scale=r_scale)
        return hall.step_day(x, hall.HallInput(EI, delta - self.delta_bar), model)


def hall_state(x: State, glycogen: float, params: hall.HallParameters) -> hall.HallVector:
    """A Hall state [F, L - 3.7 G0, G0, ECF, 0] from the paper's compartments x = [F, L, ECF].

    The paper's lean mass holds glycogen G0 (kg) and its water; the rest of it is Hall's lean
    tissue. Glycogen is taken at ``glycogen`` (the baseline's G0) and adaptive thermogenesis at
    zero: the paper's state carries neither, so a start from it assumes both at baseline. The
    inverse of :meth:`HallPlant.compartments` on such states.
    """
    fat, lean, ecf = x
    wet_glycogen = (1.0 + params.glycogen_water) * glycogen
    if lean <= wet_glycogen:
        raise ParameterError(
            "x", f"lean mass {lean!r} kg must exceed glycogen with its water {wet_glycogen!r} kg"
        )
    return (fat, lean - wet_glycogen, glycogen, ecf, 0.0)


def forecast(
    plant: HallPlant,
    days: int,
    schedule: Sequence[ScheduleEntry],
    x0: hall.HallVector | None = None,
) -> Forecast:
    """``days`` days from ``x0`` (default: the baseline) under a step-wise schedule, in the
    paper's compartments.

    Before the first entry the baseline intake and delta_bar hold, as in
    :func:`app.core.model.forecast`. A start from an estimate in the paper's compartments is
    ``x0 = plant.state_of(x)``.
    """
    if days < 0:
        raise ParameterError("days", f"must be >= 0, got {days!r}")
    entries = sorted(schedule, key=lambda e: e.from_day)
    x = plant.initial if x0 is None else x0
    out = np.empty((days + 1, 3))
    out[0] = plant.compartments(x)
    EI, delta, idx = plant.model.baseline.EI, plant.delta_bar, 0
    for k in range(days):
        while idx < len(entries) and entries[idx].from_day <= k:
            EI, delta = entries[idx].EI, entries[idx].delta
            idx += 1
        x = plant.step_day(x, EI, delta)
        out[k + 1] = plant.compartments(x)
        check_physical(out[k + 1], k + 1)
    return Forecast(
        day=np.arange(days + 1, dtype=np.float64), F=out[:, 0], L=out[:, 1], ECF=out[:, 2]
    )
