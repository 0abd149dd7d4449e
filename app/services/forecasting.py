"""Use case: forecast a body under an intake/activity schedule (no storage)."""

from __future__ import annotations

from app.core import hall_plant, model
from app.core.parameters import Baseline, ModelParameters
from app.schemas.forecast import ForecastModel, ForecastRequest, ForecastResponse


def forecast(request: ForecastRequest, params: ModelParameters | None = None) -> ForecastResponse:
    """Run the request's model from its baseline for ``request.days`` days."""
    b = request.baseline
    schedule = [
        model.ScheduleEntry(s.from_day, s.energy_intake_kcal, s.activity_delta)
        for s in request.schedule
    ]
    if request.model == "hall":
        assert request.person is not None  # the schema requires it
        person = hall_plant.HallSubject(
            request.person.sex, request.person.age_years, request.person.height_m
        )
        plant_h = hall_plant.HallPlant.for_subject(
            person, b.weight_kg, b.fat_mass_kg, b.energy_intake_kcal, b.activity_delta
        )
        return _response(hall_plant.forecast(plant_h, request.days, schedule), "hall")
    baseline = Baseline.from_weight(
        b.weight_kg,
        b.fat_mass_kg,
        b.energy_intake_kcal,
        b.activity_delta,
        L=b.lean_mass_kg,
        ECF=b.ecf_kg,
    )
    plant = model.Plant(params or ModelParameters(), baseline)
    return _response(model.forecast(plant, request.days, schedule), "paper")


def _response(traj: model.Forecast, which: ForecastModel) -> ForecastResponse:
    return ForecastResponse(
        day=[int(d) for d in traj.day],
        weight_kg=traj.weight.tolist(),
        fat_mass_kg=traj.F.tolist(),
        lean_mass_kg=traj.L.tolist(),
        ecf_kg=traj.ECF.tolist(),
        model=which,
    )
