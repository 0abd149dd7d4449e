"""Use case: a synthetic population lived through the service's own use cases (issue 18 item 6).

Each patient of :mod:`app.core.population` is a subject on a temporary SQLite database: its
day logs go through ``logs.put_day`` (one write per day, as a phone posts them), its DXA results
through ``logs.add_measurement``, and the advice it lives by is the recommendation each write
returns, told in what it logs. Afterwards its stored estimates are held against its truth,
beside the paper's observer fed the same logs at face value (:func:`run`); :func:`summary`
pools the figures of the acceptance list.
"""

from __future__ import annotations

import itertools
import math
import tempfile
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any, Literal

import numpy as np

from app.core import observer, outsample, population
from app.core.allocation import Allocator
from app.core.vocabulary import SAFETY_LIMITS, Cadence
from app.db import migrations, repository
from app.db.session import build_engine, build_sessionmaker
from app.schemas.day import DayPut
from app.schemas.measurement import MeasurementCreate
from app.schemas.subject import SubjectCreate
from app.services import auth, estimation, logs, subjects
from app.services.idempotency import Replay

CLINICAL_FLOOR_KCAL = 1200.0
LOSS_SHARE = 0.08  # each plan: lose 8% of the baseline weight by day 180
DELTA_MAX = 10.0


Generator = Literal["in-sample", "out-of-sample"]
GENERATORS: tuple[Generator, ...] = ("in-sample", "out-of-sample")


@dataclass(frozen=True, slots=True)
class PatientRun:
    """One patient's run: truth and stored estimates per morning (days 0 .. D), advice per day.

    Arrays: ``truth`` (D + 1, 3); ``estimate``, ``low``, ``high`` (D + 1, 4) for F, L, ECF and
    body mass; ``filter_fat`` the filter's own fat; ``plain_fat`` the paper's observer fed the
    logs at face value (unlogged days: the advice told); ``bias``, ``true_bias`` (D + 1,) and
    the bias interval ``bias_low``, ``bias_high``; ``adherence`` served and ``true_adherence``
    (logged over eaten, 14 days before each morning); ``observer`` (D + 1, 3) the observer's
    own F, L, ECF where the service stores them (NaN otherwise); ``advice`` (D, 2): intake told
    (kcal/day) and delta; ``status`` per day (``"unlogged"``: nothing was posted that day).
    ``stored_baseline`` the fat, intake (and its source, where stored) the service keeps for
    day 0. ``arm``: ``"dxa"`` (a baseline DXA) or ``"anthropometric"`` (the service estimates
    the baseline fat); ``generator`` the patient's generator.
    """

    patient: Any
    plant: str
    truth: np.ndarray
    estimate: np.ndarray
    low: np.ndarray
    high: np.ndarray
    filter_fat: np.ndarray
    plain_fat: np.ndarray
    bias: np.ndarray
    true_bias: np.ndarray
    advice: np.ndarray
    status: list[str]
    active_bounds: list[list[str]]
    ei_bounds: tuple[float, float]
    target_kg: float
    nan_count: int
    bias_low: np.ndarray
    bias_high: np.ndarray
    adherence: np.ndarray
    true_adherence: np.ndarray
    observer: np.ndarray
    stored_baseline: dict[str, Any] = field(default_factory=dict)
    arm: str = "dxa"
    generator: Generator = "in-sample"
    # the intake the model planned the body to eat per day (kcal/day; NaN: nothing posted)
    model_intake: np.ndarray = field(default_factory=lambda: np.empty(0))


@dataclass(frozen=True, slots=True)
class _Start:
    """What the clinic enters on day 0: the fat mass (None: estimated by the service from a
    birth date), the intake and where it comes from, and the body the patient is."""

    person: Any
    fat_mass_kg: float | None
    intake_kcal: float
    intake_source: str
    usual_log_kcal: float  # day 0's log, as usual
    age_years: float | None


def run(
    patients: Sequence[population.Patient],
    plant: population.PlantName = "paper",
    days: int = 180,
    progress: Callable[[int, int], None] | None = None,
) -> list[PatientRun]:
    """Live the in-sample ``patients`` for ``days`` days through the service on a temporary
    SQLite file."""
    return _run(patients, lambda p: _in_sample_start(p, plant), plant, "dxa", days, progress)


def run_out_of_sample(
    patients: Sequence[outsample.Patient],
    arm: outsample.Arm,
    days: int = 180,
    progress: Callable[[int, int], None] | None = None,
    cadence: Cadence = "daily",
) -> list[PatientRun]:
    """Live out-of-sample ``patients`` (:mod:`app.core.outsample`) for ``days`` days in one
    arm: ``"dxa"`` posts a baseline DXA, ``"anthropometric"`` leaves the baseline fat to the
    service (a birth date instead); both post the under-reported food record as the baseline
    intake and a DXA every 90 days. ``cadence``: the plans' (daily or weekly advice)."""
    return _run(patients, lambda p: _out_of_sample_start(p, arm, days), "hall", arm, days,
                progress, cadence)  # fmt: skip


def _in_sample_start(patient: population.Patient, plant: population.PlantName) -> _Start:
    rng = np.random.default_rng([patient.seed, 1])
    # the baseline fat from a DXA on day 0, with its error; the intake a clinic's figure
    fat0 = round(patient.fat + float(rng.normal(0.0, population.DXA_SD_KG)), 1)
    return _Start(population.Person(patient, plant), fat0, patient.intake, "measured",
                  patient.intake * (1.0 - patient.under_report), None)  # fmt: skip


def _out_of_sample_start(patient: outsample.Patient, arm: outsample.Arm, days: int) -> _Start:
    person = outsample.Person(patient, days)
    fat0 = person.baseline_dxa() if arm == "dxa" else None
    usual = patient.maintenance * (1.0 - patient.under_report)
    # a clinic knows the birth date in both arms: they differ by the baseline DXA alone
    return _Start(person, fat0, float(patient.food_record), "food_record", usual,
                  patient.age)  # fmt: skip


def _run(
    patients: Sequence[Any],
    start: Callable[[Any], _Start],
    plant: str,
    arm: str,
    days: int,
    progress: Callable[[int, int], None] | None,
    cadence: Cadence = "daily",
) -> list[PatientRun]:
    out = []
    generator: Generator = (
        "out-of-sample" if isinstance(patients[0], outsample.Patient) else ("in-sample")
    )
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{Path(tmp) / 'population.db'}"
        migrations.upgrade_head(url)
        engine = build_engine(url)
        allocator = Allocator()
        try:
            with build_sessionmaker(engine)() as session:
                principal, _ = auth.create_token(session, "clinician", "population")
                owner_id = principal.id
                for i, patient in enumerate(patients):
                    run_ = _run_patient(session, owner_id, patient, start(patient), plant, days,
                                        allocator, cadence)  # fmt: skip
                    out.append(replace(run_, arm=arm, generator=generator))
                    if progress is not None:
                        progress(i + 1, len(patients))
        finally:
            engine.dispose()
    return out


def _run_patient(
    session: Any,
    owner_id: uuid.UUID,
    patient: Any,
    start: _Start,
    plant: str,
    days: int,
    allocator: Allocator,
    cadence: Cadence = "daily",
) -> PatientRun:
    person = start.person
    base_date = datetime.now(UTC).date() - timedelta(days=days + 1)
    target = round(patient.weight * (1.0 - LOSS_SHARE), 1)
    ei_bounds = (CLINICAL_FLOOR_KCAL, start.intake_kcal)
    baseline: dict[str, Any] = {
        "date": base_date.isoformat(),
        "weight_kg": patient.weight,
        "energy_intake_kcal": start.intake_kcal,
        "activity_delta": 0.0,
    }
    if start.fat_mass_kg is not None:
        baseline["fat_mass_kg"] = start.fat_mass_kg
    baseline["energy_intake_source"] = start.intake_source
    birth = {}
    if start.age_years is not None:
        birth_date = base_date - timedelta(days=round(start.age_years * 365.25))
        birth = {"birth_date": birth_date.isoformat()}
    payload = SubjectCreate.model_validate(
        {
            "external_id": f"population-{patient.index}-{uuid.uuid4().hex[:6]}",
            "sex": patient.sex,
            **birth,
            "height_cm": round(patient.height_m * 100.0, 1),
            "baseline": baseline,
            "plan": {
                "output": "body_mass",
                "controller": "allocation_fl",
                "target_kg": target,
                "target_date": (base_date + timedelta(days=days)).isoformat(),
                "initial_slope_kg_per_day": 0.0,
                "cadence": cadence,
                "bounds": {
                    "energy_intake_kcal": {"min": ei_bounds[0], "max": ei_bounds[1]},
                    "activity_delta": {"min": 0.0, "max": DELTA_MAX},
                },
            },
        }
    )
    owner = repository.get_principal(session, owner_id)
    assert owner is not None
    created = subjects.create_subject(session, owner, payload, None)
    assert not isinstance(created, Replay)
    sid = created[0].id
    truth = np.empty((days + 1, 3))
    advice = np.empty((days, 2))
    model_intake = np.full(days, math.nan)
    status: list[str] = []
    bounds: list[list[str]] = []
    told = (start.usual_log_kcal, 0.0)  # day 0: as usual
    raw: list[observer.DayInput] = []
    told_by_day: dict[int, tuple[float, float]] = {}
    meas: list[observer.Measurement] = []
    true_bias = np.full(days + 1, math.nan)
    for k in range(days):
        truth[k] = person.x
        true_bias[k] = person.true_bias(k)
        weight, dxa = person.morning(k)
        if dxa is not None:
            subject, owner = _load(session, sid, owner_id)
            dxa_in = MeasurementCreate(date=base_date + timedelta(days=k), method="dxa",
                                       fat_mass_kg=dxa)  # fmt: skip
            logs.add_measurement(session, owner, subject, dxa_in, allocator, None)
            meas.append(observer.Measurement(k, F=dxa))
        advice[k] = told
        told_by_day[k] = told
        day = person.live(*told)
        raw.append(observer.DayInput(k, weight, day.intake, day.delta))
        if weight is None and day.intake is None and day.delta is None:
            status.append("unlogged")  # nothing to post: the phone stays silent
            bounds.append([])
            continue
        subject, owner = _load(session, sid, owner_id)
        log = DayPut(weight_kg=weight, energy_intake_kcal=day.intake, activity_delta=day.delta)
        response = logs.put_day(session, owner, subject, base_date + timedelta(days=k), log,
                                allocator)  # fmt: skip
        rec = response.recommendation
        assert rec is not None
        status.append(rec.status)
        bounds.append(list(rec.active_bounds))
        told = (rec.energy_intake_kcal, rec.activity_delta)
        if k + 1 < days and rec.model_energy_intake_kcal is not None:
            model_intake[k + 1] = rec.model_energy_intake_kcal
    truth[days] = person.x
    true_bias[days] = person.true_bias(days)
    rows = repository.list_estimates(session, sid)
    assert len(rows) == days + 1, (len(rows), days)
    est = np.array([[r.fat_mass_kg, r.lean_mass_kg, r.ecf_kg, r.weight_kg] for r in rows])
    low = np.array([[r.fat_mass_low_kg, r.lean_mass_low_kg, r.ecf_low_kg, r.weight_low_kg]
                    for r in rows], dtype=np.float64)  # fmt: skip
    high = np.array([[r.fat_mass_high_kg, r.lean_mass_high_kg, r.ecf_high_kg, r.weight_high_kg]
                     for r in rows], dtype=np.float64)  # fmt: skip
    bias = np.array([r.intake_bias_kcal for r in rows], dtype=np.float64)
    filter_fat = np.array([(r.filter_state or [0.0, math.nan])[1] for r in rows], dtype=float)
    subject, _ = _load(session, sid, owner_id)
    stored = {
        "fat_mass_kg": subject.baseline_fat_mass_kg,
        "energy_intake_kcal": subject.baseline_energy_intake_kcal,
        "energy_intake_source": subject.energy_intake_source,
    }
    plan = repository.current_plan(session, sid)
    model = estimation.control_model(subject, plan)
    plain = observer.replay(model, estimation.GAINS, raw, meas, days, told_by_day)
    numbers = np.concatenate([est.ravel(), low.ravel(), high.ravel(), bias, advice.ravel()])
    return PatientRun(
        patient=patient, plant=plant, truth=truth, estimate=est, low=low, high=high,
        filter_fat=filter_fat, plain_fat=np.array([e.F for e in plain]), bias=bias,
        true_bias=true_bias, advice=advice, status=status, active_bounds=bounds,
        ei_bounds=ei_bounds, target_kg=target,
        nan_count=int(np.count_nonzero(~np.isfinite(numbers))),
        bias_low=_column(rows, "intake_bias_low_kcal"),
        bias_high=_column(rows, "intake_bias_high_kcal"),
        adherence=_column(rows, "adherence"),
        true_adherence=np.array([_true_adherence(person, k) for k in range(days + 1)]),
        observer=np.column_stack([_column(rows, f"observer_{name}")
                                  for name in ("fat_mass_kg", "lean_mass_kg", "ecf_kg")]),
        stored_baseline=stored, model_intake=model_intake,
    )  # fmt: skip


def _column(rows: Sequence[Any], name: str) -> np.ndarray:
    """A stored estimate column as floats (NaN where None, or where the store has none)."""
    return np.array([math.nan if (v := getattr(r, name, None)) is None else v for r in rows],
                    dtype=np.float64)  # fmt: skip


def _true_adherence(person: Any, day: int, window: int = 14) -> float:
    """Logged over eaten in the ``window`` days before morning ``day`` (an unlogged day logs
    0), as the served adherence is described."""
    eaten = float(sum(person.eaten[max(0, day - window) : day]))
    if eaten <= 0:
        return math.nan
    return float(sum(g or 0.0 for g in person.logged[max(0, day - window) : day])) / eaten


def _load(session: Any, sid: uuid.UUID, owner_id: uuid.UUID) -> tuple[Any, Any]:
    subject = repository.get_subject(session, sid)
    owner = repository.get_principal(session, owner_id)
    assert subject is not None
    assert owner is not None
    return subject, owner


def summary(runs: Sequence[PatientRun], bias_day: int = 60) -> dict[str, Any]:
    """The pooled figures of issue 18's acceptance list for one plant."""
    d = len(runs[0].truth) - 1
    late = slice(91, d + 1)
    sq: dict[str, list[float]] = {"service": [], "plain": [], "filter": []}
    bias_err: list[float] = []
    covered: list[bool] = []
    cover_by: dict[str, list[bool]] = {n: [] for n in ("fat", "lean", "ecf", "weight")}
    nan = 0
    for r in runs:
        F = r.truth[:, 0]
        sq["service"] += list((r.estimate[late, 0] - F[late]) ** 2)
        sq["plain"] += list((r.plain_fat[late] - F[late]) ** 2)
        sq["filter"] += list((r.filter_fat[late] - F[late]) ** 2)
        bias_err.append(float(r.bias[bias_day] - r.true_bias[bias_day]))
        truth4 = np.column_stack([r.truth, r.truth.sum(axis=1)])
        inside = (r.low[90:] <= truth4[90:]) & (truth4[90:] <= r.high[90:])
        covered += list(inside.ravel())
        for j, name in enumerate(cover_by):
            cover_by[name] += list(inside[:, j])
        nan += r.nan_count
    berr = np.abs(np.array(bias_err))
    return {
        "patients": len(runs),
        "plant": runs[0].plant,
        "fat_rms_days_91_180_kg": {k: float(np.sqrt(np.mean(v))) for k, v in sq.items()},
        "bias_error_day_60_kcal": {
            "within_150_share": float(np.mean(berr < 150.0)),
            "median_abs": float(np.median(berr)),
            "p90_abs": float(np.quantile(berr, 0.9)),
        },
        "coverage_90_after_first_dxa": {
            "pooled": float(np.mean(covered)),
            **{k: float(np.mean(v)) for k, v in cover_by.items()},
        },
        "weight_at_plan_date_minus_target_kg": _tracking(runs),
        "advice": _advice(runs),
        "nan_count": nan,
    }


def summary_text(summaries: dict[str, dict[str, Any]], out: Path) -> str:
    """A one-screen summary of :func:`summary` per plant."""
    lines = []
    for plant, s in summaries.items():
        rms = s["fat_rms_days_91_180_kg"]
        bias = s["bias_error_day_60_kcal"]
        cov = s["coverage_90_after_first_dxa"]
        plan = s["weight_at_plan_date_minus_target_kg"]
        adv = s["advice"]
        lines += [
            f"{plant} plant, {s['patients']} patients ({s.get('seconds', '?')} s):",
            f"  fat RMS days 91-180: {rms['service']:.2f} kg with the bias state, "
            f"{rms['plain']:.2f} kg observer fed the logs as logged, "
            f"{rms['filter']:.2f} kg the filter's own mean (target <= 1.0)",
            f"  bias within 150 kcal/day on day 60: {bias['within_150_share']:.0%} "
            f"(median |error| {bias['median_abs']:.0f} kcal/day; target 80%)",
            f"  90% coverage after the first DXA: {cov['pooled']:.1%} pooled (fat "
            f"{cov['fat']:.1%}, lean {cov['lean']:.1%}, ECF {cov['ecf']:.1%}, weight "
            f"{cov['weight']:.1%}; target 85-95%)",
            f"  weight at the plan's date - target: mean {plan['mean']:+.2f} kg, within 1.5 kg "
            f"{plan['within_1_5_share']:.0%}",
            f"  advice: {adv['days_out_of_bounds']} days out of bounds, saturated "
            f"{adv['saturated_share']:.0%}, mean daily change {adv['mean_daily_change_kcal']:.0f} "
            f"kcal and {adv['mean_daily_change_delta']:.2f} delta",
            f"  NaN: {s['nan_count']}",
        ]
    lines.append(f"written to {out}")
    return "\n".join(lines)


COMPARTMENTS = ("fat", "lean", "ecf", "weight")
WINDOWS = {"days_1_90": (1, 90), "days_91_180": (91, 180)}
BIAS_DAYS = (60, 180)
POOR_COVERAGE = 0.70
FAT_SERIES = {
    "served": "served",
    "observer": "observer (stored)",
    "filter": "filter's own",
    "plain": "observer, logs as logged",
}


def _window(d: int, name: str) -> slice:
    lo, hi = WINDOWS[name]
    return slice(lo, min(hi, d) + 1)


def _rms(err: np.ndarray) -> float:
    err = err[np.isfinite(err)]
    return float(np.sqrt(np.mean(err**2))) if err.size else math.nan


def _fat_rms(runs: Sequence[PatientRun], which: str, w: slice) -> dict[str, Any]:
    """Pooled and worst-patient RMS of one fat series against the truth over window ``w``."""
    per = []
    pooled: list[np.ndarray] = []
    for r in runs:
        series = {
            "served": r.estimate[:, 0],
            "observer": r.observer[:, 0],
            "filter": r.filter_fat,
            "plain": r.plain_fat,
        }[which]
        err = series[w] - r.truth[w, 0]
        pooled.append(err)
        per.append(_rms(err))
    if not np.isfinite(per).any():
        return {"pooled": None, "worst_patient": None, "worst_index": None}
    worst = int(np.nanargmax(per))
    return {
        "pooled": _rms(np.concatenate(pooled)),
        "worst_patient": per[worst],
        "worst_index": runs[worst].patient.index,
    }


def _coverage(runs: Sequence[PatientRun], w: slice) -> dict[str, Any]:
    """90% coverage per compartment over window ``w``: pooled over patient-days, and per
    patient (the worst, and how many under :data:`POOR_COVERAGE`)."""
    out: dict[str, Any] = {}
    for j, name in enumerate(COMPARTMENTS):
        inside_all: list[bool] = []
        per: list[float] = []
        for r in runs:
            truth = r.truth[w, j] if j < 3 else r.truth[w].sum(axis=1)
            inside = (r.low[w, j] <= truth) & (truth <= r.high[w, j])
            inside_all += list(inside)
            per.append(float(np.mean(inside)))
        worst = int(np.argmin(per))
        out[name] = {
            "pooled": float(np.mean(inside_all)),
            "patients_under_70": int(np.sum(np.array(per) < POOR_COVERAGE)),
            "worst_patient": per[worst],
            "worst_index": runs[worst].patient.index,
            "median_half_width_kg": float(np.median(np.concatenate(
                [(r.high[w, j] - r.low[w, j]) / 2 for r in runs]))),
        }  # fmt: skip
    return out


def summary_out_of_sample(runs: Sequence[PatientRun]) -> dict[str, Any]:
    """The out-of-sample report of one arm (issue 26 item 4)."""
    d = len(runs[0].truth) - 1
    lo, hi = BIAS_DAYS
    b = slice(lo, min(hi, d) + 1)
    err = np.concatenate([r.bias[b] - r.true_bias[b] for r in runs])
    known = np.isfinite(err)
    inside = np.concatenate([(r.bias_low[b] <= r.true_bias[b]) & (r.true_bias[b] <= r.bias_high[b])
                             for r in runs])  # fmt: skip
    with_interval = np.concatenate([np.isfinite(r.bias_low[b] + r.bias_high[b]) for r in runs])
    served_adh = np.concatenate([r.adherence[14:] for r in runs])
    true_adh = np.concatenate([r.true_adherence[14:] for r in runs])
    both = np.isfinite(served_adh) & np.isfinite(true_adh)
    windows = {name: _window(d, name) for name in WINDOWS}
    fat_rms = {
        which: {name: _fat_rms(runs, which, w) for name, w in windows.items()}
        for which in ("served", "observer", "filter", "plain")
    }
    return {
        "patients": len(runs),
        "arm": runs[0].arm,
        "days": d,
        "intake_bias": {
            "days": [lo, min(hi, d)],
            "mean_abs_error_kcal": float(np.mean(np.abs(err[known]))),
            "within_150_share": float(np.mean(np.abs(err[known]) < 150.0)),
            "mean_true_kcal": float(np.nanmean(np.concatenate([r.true_bias[b] for r in runs]))),
            "mean_served_kcal": float(np.nanmean(np.concatenate([r.bias[b] for r in runs]))),
            "coverage_90": float(np.mean(inside[known & with_interval]))
            if (known & with_interval).any()
            else None,
        },
        "coverage_90": {name: _coverage(runs, w) for name, w in windows.items()},
        "fat_rms_kg": fat_rms,
        "fat_rms_after_day_90_dxa_kg": fat_rms["served"]["days_91_180"]["pooled"],
        "adherence": {
            "mean_served": float(np.mean(served_adh[both])) if both.any() else None,
            "mean_true": float(np.mean(true_adh[both])) if both.any() else None,
            "mean_abs_error": float(np.mean(np.abs(served_adh - true_adh)[both]))
            if both.any()
            else None,
        },
        "weight_at_plan_date_minus_target_kg": _tracking(runs),
        "advice": _advice(runs),
        "nan_count": int(sum(r.nan_count for r in runs)),
        "safety": _safety(runs),
    }


LIMITED_WEEKS = 8  # the plan's last weeks, over which a patient's advice is judged limited
LIMITED_SHARE = 0.25  # at a limit on more than this share of them: the plan was not feasible


def _tracking(runs: Sequence[PatientRun]) -> dict[str, Any]:
    """True body mass at the plan's date minus the target: mean, mean |.|, share within 1.5 kg,
    the worst patient; and the same among the feasible patients: those whose advice was at a
    limit on at most a quarter of the plan's last 8 weeks. At a limit: the allocator could not
    meet the demand inside the bounds (``saturated``), or a safety limit held the demand itself
    (the clinical floor, the weekly loss cap, the lean guardrail); a patient held there could
    not have been asked for more, so the plan's date was out of reach. One input at its bound
    with the other free is not a limit."""
    err = np.array([r.truth[-1].sum() - r.target_kg for r in runs])
    limited = np.array([_limited_share(r) for r in runs])
    feasible = limited <= LIMITED_SHARE
    worst = int(np.argmax(np.abs(err)))
    return {
        "mean": float(np.mean(err)),
        "mean_abs": float(np.mean(np.abs(err))),
        "within_1_5_share": float(np.mean(np.abs(err) <= 1.5)),
        "worst_kg": float(err[worst]),
        "worst_index": int(runs[worst].patient.index),
        "feasible": int(np.count_nonzero(feasible)),
        "feasible_within_1_5": int(np.count_nonzero(feasible & (np.abs(err) <= 1.5))),
        "median_share_at_a_limit": float(np.median(limited)),
    }


def _limited_share(run: PatientRun) -> float:
    """The share of the plan's last weeks on which the advice was at a limit."""
    days = LIMITED_WEEKS * 7
    at_limit = [s == "saturated" or not set(SAFETY_LIMITS).isdisjoint(b) for s, b in
                zip(run.status[-days:], run.active_bounds[-days:], strict=True)]  # fmt: skip
    return float(np.mean(at_limit)) if at_limit else 0.0


def _advice(runs: Sequence[PatientRun]) -> dict[str, Any]:
    """Days the advice left its bounds, saturated days, its mean day-to-day change, and the
    weeks (7-day blocks from the plan's start) in which it changed more than once."""
    out_of_bounds = busy_weeks = n_weeks = 0
    d_ei: list[float] = []
    d_delta: list[float] = []
    for r in runs:
        lo, hi = r.ei_bounds
        ei, delta = r.advice[1:, 0], r.advice[1:, 1]
        out_of_bounds += int(np.count_nonzero(
            (ei < max(lo, CLINICAL_FLOOR_KCAL) - 1e-6) | (ei > hi + 1e-6)
            | (delta < -1e-9) | (delta > DELTA_MAX + 1e-9)
        ))  # fmt: skip
        d_ei += list(np.abs(np.diff(ei)))
        d_delta += list(np.abs(np.diff(delta)))
        changed = np.concatenate([[False], (np.abs(np.diff(r.advice[:, 0])) > 1e-6)
                                  | (np.abs(np.diff(r.advice[:, 1])) > 1e-9)])  # fmt: skip
        weeks = changed[: len(changed) // 7 * 7].reshape(-1, 7).sum(axis=1)
        busy_weeks += int(np.count_nonzero(weeks > 1))
        n_weeks += len(weeks)
    return {
        "weeks": n_weeks,
        "weeks_changing_more_than_once": busy_weeks,
        "days_out_of_bounds": out_of_bounds,
        "saturated_share": float(np.mean([s == "saturated" for r in runs for s in r.status])),
        "mean_daily_change_kcal": float(np.mean(d_ei)),
        "mean_daily_change_delta": float(np.mean(d_delta)),
    }


def _safety(runs: Sequence[PatientRun]) -> dict[str, Any]:
    """Limits checked against the body (issue 27): weeks (consecutive 7-day blocks) whose mean
    true body weight fell more than 1% / 1.2% below the block before, the largest such fall,
    and days whose told or model-planned intake was below the clinical floor."""
    falls: list[float] = []
    below_told = below_model = 0
    for r in runs:
        weight = r.truth.sum(axis=1)
        blocks = weight[: len(weight) // 7 * 7].reshape(-1, 7).mean(axis=1)
        falls += list((blocks[:-1] - blocks[1:]) / blocks[:-1])
        below_told += int(np.count_nonzero(r.advice[1:, 0] < CLINICAL_FLOOR_KCAL - 0.5))
        planned = r.model_intake[np.isfinite(r.model_intake)]
        below_model += int(np.count_nonzero(planned < CLINICAL_FLOOR_KCAL - 0.5))
    f = np.array(falls)
    return {
        "weeks": len(f),
        "weeks_losing_over_1_percent": int(np.count_nonzero(f > 0.01)),
        "weeks_losing_over_1_2_percent": int(np.count_nonzero(f > 0.012)),
        "largest_weekly_loss_percent": float(100 * f.max()) if len(f) else None,
        "days_told_below_floor": below_told,
        "days_model_intake_below_floor": below_model,
        "after_a_holiday": _after_holiday(runs),
    }


def _after_holiday(runs: Sequence[PatientRun], weeks: int = 3) -> dict[str, Any]:
    """The ``weeks`` weeks after each patient's holiday (a stretch with no log of any kind):
    how many lost more than 1% of the 7-day mean true body weight against the week before, the
    first week back against the last week before the holiday, and the largest such loss."""
    falls: list[float] = []
    for r in runs:
        holiday = getattr(r.patient, "holiday", None)
        days = len(r.truth) - 1
        if holiday is None or not r.patient.on_holiday(holiday[0], days):
            continue
        weight = r.truth.sum(axis=1)
        start, end = holiday[0], holiday[0] + holiday[1]
        blocks = [weight[max(0, start - 7) : start].mean()]
        blocks += [weight[end + 7 * k : end + 7 * (k + 1)].mean() for k in range(weeks)
                   if end + 7 * (k + 1) <= days + 1]  # fmt: skip
        falls += [(a - b) / a for a, b in itertools.pairwise(blocks)]
    f = np.array(falls)
    return {
        "weeks": len(f),
        "weeks_losing_over_1_percent": int(np.count_nonzero(f > 0.01)),
        "largest_weekly_loss_percent": float(100 * f.max()) if len(f) else None,
    }


def _label(window: str) -> str:
    lo, hi = WINDOWS[window]
    return f"days {lo}-{hi}"


def _f(v: float | None, fmt: str) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def summary_text_out_of_sample(summaries: dict[str, dict[str, Any]], out: Path) -> str:
    """A one-screen summary of :func:`summary_out_of_sample` per arm."""
    lines = []
    for arm, s in summaries.items():
        safe = s["safety"]
        hol = safe["after_a_holiday"]
        ib, adh, plan, adv = (s["intake_bias"], s["adherence"],
                              s["weight_at_plan_date_minus_target_kg"], s["advice"])  # fmt: skip
        lines += [
            f"{arm} arm, {s['patients']} out-of-sample patients x {s['days']} days "
            f"({s.get('seconds', '?')} s):",
            f"  intake bias days {ib['days'][0]}-{ib['days'][1]}: mean |error| "
            f"{ib['mean_abs_error_kcal']:.0f} kcal/day (target <= 250; true mean "
            f"{ib['mean_true_kcal']:.0f}, served {ib['mean_served_kcal']:.0f}), within 150 "
            f"{ib['within_150_share']:.0%}, 90% interval covers {_f(ib['coverage_90'], '.0%')} "
            "(target 85-95%)",
        ]
        for wname, cov in s["coverage_90"].items():
            lines.append(
                f"  90% coverage {_label(wname)}: "
                + ", ".join(f"{c} {cov[c]['pooled']:.0%}" for c in COMPARTMENTS)
                + f" pooled; per patient: fat under 70% in {cov['fat']['patients_under_70']}"
                + f"/{s['patients']}; worst "
                + ", ".join(
                    f"{c} {cov[c]['worst_patient']:.0%} (#{cov[c]['worst_index']})"
                    for c in COMPARTMENTS
                )
            )
        for which, label in FAT_SERIES.items():
            rms = s["fat_rms_kg"][which]
            lines.append(
                f"  fat RMS {label}: "
                + ", ".join(
                    f"{_label(w)} {_f(v['pooled'], '.2f')} kg (worst "
                    f"{_f(v['worst_patient'], '.2f')}, #{v['worst_index']})"
                    for w, v in rms.items()
                )
            )
        lines += [
            f"  adherence: served {_f(adh['mean_served'], '.2f')}, true "
            f"{_f(adh['mean_true'], '.2f')}, mean |error| {_f(adh['mean_abs_error'], '.2f')}",
            f"  weight at the plan's date - target: mean {plan['mean']:+.2f} kg, within 1.5 kg "
            f"{plan['within_1_5_share']:.0%}, worst {plan['worst_kg']:+.2f} kg "
            f"(#{plan['worst_index']}); feasible (at a limit on <= 25% of the last 8 weeks; "
            f"median {plan['median_share_at_a_limit']:.0%}): {plan['feasible_within_1_5']} of "
            f"{plan['feasible']} within 1.5 kg",
            f"  advice: {adv['days_out_of_bounds']} days out of bounds, saturated "
            f"{adv['saturated_share']:.0%}, changed more than once in "
            f"{adv['weeks_changing_more_than_once']} of {adv['weeks']} weeks, mean daily change "
            f"{adv['mean_daily_change_kcal']:.0f} kcal and {adv['mean_daily_change_delta']:.2f} "
            "delta",
            f"  on the body: {safe['weeks_losing_over_1_2_percent']} of {safe['weeks']} weeks "
            f"lost more than 1.2% ({safe['weeks_losing_over_1_percent']} more than 1%; target "
            f"0), the largest {_f(safe['largest_weekly_loss_percent'], '.2f')}%; days below "
            f"the floor told {safe['days_told_below_floor']}, planned to be eaten "
            f"{safe['days_model_intake_below_floor']} (target 0)",
            f"  after a holiday: {hol['weeks_losing_over_1_percent']} of {hol['weeks']} weeks "
            f"lost more than 1% (target 0), the largest "
            f"{_f(hol['largest_weekly_loss_percent'], '.2f')}%",
            f"  NaN: {s['nan_count']}",
        ]
    lines.append(f"written to {out}")
    return "\n".join(lines)
