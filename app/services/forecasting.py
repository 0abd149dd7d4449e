"""Use case: forecast a body under an intake/activity schedule (no storage)."""

from __future__ import annotations

from app.core import model
from app.core.parameters import Baseline, ModelParameters
from app.schemas.forecast import ForecastRequest, ForecastResponse


def forecast(request: ForecastRequest, params: ModelParameters | None = None) -> ForecastResponse:
    """Run the plant from the request's baseline for ``request.days`` days."""
    b = request.baseline
    baseline = Baseline.from_weight(
        b.weight_kg,
        b.fat_mass_kg,
        b.energy_intake_kcal,
        b.activity_delta,
        L=b.lean_mass_kg,
        ECF=b.ecf_kg,
    )
    plant = model.Plant(params or ModelParameters(), baseline)
    schedule = [
        model.ScheduleEntry(s.from_day, s.energy_intake_kcal, s.activity_delta)
        for s in request.schedule
    ]
    traj = model.forecast(plant, request.days, schedule)
    return ForecastResponse(
        day=[int(d) for d in traj.day],
        weight_kg=traj.weight.tolist(),
        fat_mass_kg=traj.F.tolist(),
        lean_mass_kg=traj.L.tolist(),
        ecf_kg=traj.ECF.tolist(),
    )
