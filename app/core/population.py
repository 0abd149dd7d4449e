"""A synthetic population of patients for validating the estimator and the advice (issue 18).

Each :class:`Patient` has a physiology (the paper's model with its constants varied, or Hall's
adult model, both from the same body at day 0) and a behaviour: an under-report of 0-35% of what
was eaten, days without an intake log (25%) or a weigh-in (10%), a scale of 0.3-0.6 kg noise
with day-to-day water shifts (an AR(1) process), imperfect adherence (a persistent over- or
under-eating of the advice plus a daily scatter), activity done short of the advice, and DXA
with 0.7 kg error every 90 days.
:class:`Person` steps the truth one day at a time from what was eaten, and draws the day's
observations; the caller (a service run, or a core run) decides what to advise.

Randomness only through the passed generators; the draws of one patient come from its own
generator, so patient i is the same whatever N is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from app.core import anthropometry
from app.core.hall_plant import HallPlant, HallSubject
from app.core.model import Plant, State
from app.core.parameters import Baseline, ModelParameters

PlantName = Literal["paper", "hall"]
DXA_PERIOD_DAYS = 90
DXA_SD_KG = 0.7


@dataclass(frozen=True, slots=True)
class Patient:
    """One drawn patient (masses kg, intakes kcal/day, fractions 0-1).

    ``under_report`` is the share of what was eaten that the log leaves out; ``adherence`` the
    persistent factor on the advised intake actually eaten; ``intake_scatter`` the daily
    relative scatter about it; ``activity_done`` the share of the advised activity done;
    ``scale_sd`` the scale's noise; ``water_sd`` and ``water_rho`` the water shift's daily
    innovation and persistence; ``missing_intake`` and ``missing_weight`` the chances a day
    has no intake log or no weigh-in.
    """

    index: int
    sex: Literal["male", "female"]
    age: float
    height_m: float
    weight: float
    fat: float
    intake: float
    params: ModelParameters
    under_report: float
    adherence: float
    intake_scatter: float
    activity_done: float
    scale_sd: float
    water_sd: float
    water_rho: float
    missing_intake: float
    missing_weight: float
    seed: int

    @property
    def baseline(self) -> Baseline:
        """The person's true compartments at day 0: ECF by Silva's equation (as the Hall model
        starts), lean the remainder, so the two plants' people are the same at baseline and
        their ECF share of the fat-free mass varies as people's does, not the fixed 25/70 an
        estimator derives."""
        ecf = anthropometry.ecf_silva(self.sex, self.age, self.height_m, self.weight)
        return Baseline.from_weight(self.weight, self.fat, self.intake, ECF=ecf)


def draw(n: int, seed: int = 0) -> list[Patient]:
    """``n`` patients; patient i comes from generator (seed, i)."""
    return [_draw_one(i, np.random.default_rng([seed, i])) for i in range(n)]


def _draw_one(i: int, rng: np.random.Generator) -> Patient:
    sex: Literal["male", "female"] = "male" if rng.random() < 0.5 else "female"
    height = float(rng.normal(1.78 if sex == "male" else 1.64, 0.06))
    bmi = float(rng.uniform(26.0, 38.0))
    weight = round(bmi * height * height, 1)
    fat_share = float(rng.uniform(0.25, 0.35) if sex == "male" else rng.uniform(0.33, 0.45))
    fat = round(weight * fat_share, 1)
    age = float(rng.uniform(25.0, 65.0))
    # a maintenance intake in the range of a resting expenditure times 1.4-1.8
    rmr = 10.0 * weight + 625.0 * height - 5.0 * age + (5.0 if sex == "male" else -161.0)
    intake = round(rmr * float(rng.uniform(1.4, 1.8)), 0)
    base = ModelParameters()
    params = replace(
        base,
        gamma_L=base.gamma_L * float(rng.uniform(0.9, 1.1)),
        gamma_F=base.gamma_F * float(rng.uniform(0.8, 1.2)),
        beta=float(rng.uniform(0.2, 0.28)),
    )
    return Patient(
        index=i, sex=sex, age=age, height_m=height, weight=weight, fat=fat, intake=intake,
        params=params,
        under_report=float(rng.uniform(0.0, 0.35)),
        adherence=float(rng.uniform(0.95, 1.12)),
        intake_scatter=float(rng.uniform(0.05, 0.12)),
        activity_done=float(rng.uniform(0.6, 1.0)),
        scale_sd=float(rng.uniform(0.3, 0.6)),
        water_sd=float(rng.uniform(0.15, 0.35)),
        water_rho=float(rng.uniform(0.3, 0.7)),
        missing_intake=0.25,
        missing_weight=0.10,
        seed=int(rng.integers(2**31)),
    )  # fmt: skip


@dataclass(frozen=True, slots=True)
class DayObservation:
    """What one day leaves in the logs: the morning's weigh-in, the logged intake and activity
    (None: not logged) and a DXA fat mass on a DXA morning."""

    weight: float | None
    intake: float | None
    delta: float | None
    dxa_fat: float | None


class Person:
    """A patient living day by day: :meth:`morning` then :meth:`live` for each day."""

    def __init__(self, patient: Patient, plant: PlantName = "paper") -> None:
        self.patient = patient
        self.rng = np.random.default_rng(patient.seed)
        base = patient.baseline
        self._paper = Plant(patient.params, base) if plant == "paper" else None
        self._hall = None
        if plant == "hall":
            who = HallSubject(patient.sex, patient.age, patient.height_m)
            self._hall = HallPlant.for_subject(who, patient.weight, patient.fat, patient.intake)
            self._state: object = self._hall.initial
        else:
            self._state = (base.F, base.L, base.ECF)
        self.water = 0.0
        self.eaten: list[float] = []
        self.logged: list[float | None] = []

    @property
    def x(self) -> State:
        """The true compartments this morning (kg)."""
        if self._hall is not None:
            return self._hall.compartments(self._state)  # type: ignore[arg-type]
        return self._state  # type: ignore[return-value]

    def morning(self, day: int) -> tuple[float | None, float | None]:
        """This morning's weigh-in (None: skipped) and DXA fat (every 90 days from day 90)."""
        p, rng = self.patient, self.rng
        F, L, E = self.x
        self.water = p.water_rho * self.water + float(rng.normal(0.0, p.water_sd))
        noise = float(rng.normal(0.0, p.scale_sd))
        weighed = rng.random() >= p.missing_weight
        w = round(F + L + E + self.water + noise, 1) if weighed else None
        dxa = None
        if day > 0 and day % DXA_PERIOD_DAYS == 0:
            dxa = round(F + float(rng.normal(0.0, DXA_SD_KG)), 1)
        return w, dxa

    def live(self, advised_log: float, advised_delta: float) -> DayObservation:
        """Live the day told to log ``advised_log`` kcal and do ``advised_delta``: eat what
        would log as that (corrected by the patient's adherence and the day's scatter), log
        it short of the under-report (or not at all), and step the body."""
        p, rng = self.patient, self.rng
        intended = advised_log / (1.0 - p.under_report)
        eaten = max(0.0, intended * p.adherence * (1.0 + float(rng.normal(0.0, p.intake_scatter))))
        delta = max(0.0, advised_delta * p.activity_done * float(rng.uniform(0.8, 1.2)))
        logged = None
        if rng.random() >= p.missing_intake:
            logged = round(eaten * (1.0 - p.under_report) * (1 + float(rng.normal(0, 0.03))))
        self.eaten.append(eaten)
        self.logged.append(logged)
        if self._hall is not None:
            self._state = self._hall.step_day(self._state, eaten, delta)  # type: ignore[arg-type]
        else:
            assert self._paper is not None
            self._state = self._paper.step_day(self._state, eaten, delta)  # type: ignore[arg-type]
        return DayObservation(None, logged, round(delta, 3), None)

    def true_bias(self, day: int, window: int = 14) -> float:
        """The truth the bias estimate is held to on morning ``day``: eaten minus logged over
        the logged days of the ``window`` days before (NaN without one)."""
        pairs = [
            (e, g)
            for e, g in zip(self.eaten[max(0, day - window) : day],
                            self.logged[max(0, day - window) : day], strict=True)
            if g is not None
        ]  # fmt: skip
        if not pairs:
            return math.nan
        return float(np.mean([e - g for e, g in pairs]))
