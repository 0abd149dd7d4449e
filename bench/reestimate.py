"""Re-estimation throughput: ``bodycomp reestimate``'s production path (``reestimation.run``,
the same function the command calls) over a synthetic population, on SQLite and PostgreSQL,
with 1 and 2 worker processes.

    python bench/reestimate.py [--subjects 1000] [--days 365] [--workers 1 2]
                               [--engines sqlite postgres] [--postgres URL] [--sample 50]

The population is seeded in bulk (subjects through ``subjects.create_subject``, their day logs
and stale estimate rows as multi-row inserts), then re-estimated with ``--force`` semantics (every
subject, whatever version made its rows) once per worker count. Figures: subject-years per
second in all and per worker (wall time of the run, the workers' start included, and the
steady rate from the report lines), and one subject's time split into reads, compute and writes:
``store`` (the writes) and ``replay`` come from the report lines; the reads inside ``replay`` are
timed again on ``--sample`` subjects (the history and measurement queries the replay runs) and
the compute is the rest. PostgreSQL works in a schema of its own, dropped at the end; an
unreachable server skips that engine. Writes ``bench/results/reestimate.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
import uuid
from datetime import date, timedelta
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np
from common import table, write_json
from sqlalchemy import create_engine, insert, text
from sqlalchemy.engine import make_url

from app.db import repository
from app.db.migrations import upgrade_head
from app.db.models import DayLog, Estimate
from app.db.session import build_engine, build_sessionmaker, write_transaction
from app.schemas.subject import SubjectCreate
from app.services import auth, estimation, reestimation, subjects

DEFAULT_POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
BATCH = 5000  # rows per multi-row insert


def postgres_schema(base_url: str) -> tuple[str, str] | None:
    """A URL whose search_path is a new schema of the test database, and the schema's name."""
    schema = f"bench_reestimate_{uuid.uuid4().hex[:8]}"
    try:
        admin = create_engine(base_url, isolation_level="AUTOCOMMIT")
        with admin.connect() as c:
            c.execute(text(f'CREATE SCHEMA "{schema}"'))
        admin.dispose()
    except Exception as exc:  # an unreachable server skips the engine
        print(f"PostgreSQL at {base_url} unavailable ({type(exc).__name__}): skipped")
        return None
    url = make_url(base_url).update_query_dict({"options": f"-csearch_path={schema}"})
    return url.render_as_string(hide_password=False), schema


def drop_schema(base_url: str, schema: str) -> None:
    admin = create_engine(base_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
    admin.dispose()


def _payload(rng: np.random.Generator, base_date: date, days: int) -> SubjectCreate:
    weight = float(rng.uniform(70, 130))
    fat = weight * float(rng.uniform(0.25, 0.4))
    intake = float(rng.uniform(2400, 3600))
    return SubjectCreate.model_validate({
        "external_id": f"bench-{uuid.uuid4().hex[:10]}",
        "sex": "female" if rng.random() < 0.5 else "male",
        "birth_date": "1975-06-01",
        "height_cm": float(rng.uniform(155, 195)),
        "baseline": {
            "date": base_date.isoformat(), "weight_kg": round(weight, 1),
            "fat_mass_kg": round(fat, 1), "energy_intake_kcal": round(intake),
            "activity_delta": 0.0,
        },
        "plan": {
            "output": "body_mass", "controller": "allocation_fl",
            "target_kg": round(0.85 * weight, 1),
            "target_date": (base_date + timedelta(days=days + 200)).isoformat(),
            "bounds": {"energy_intake_kcal": {"min": 1500, "max": round(intake)}},
        },
    })  # fmt: skip


def _logs(
    rng: np.random.Generator, sid: uuid.UUID, p: SubjectCreate, days: int
) -> list[dict[str, Any]]:
    """A year of mornings: losing about 0.05 kg a day with 0.3 kg noise, 10% of weigh-ins and
    15% of intakes skipped, intake logged 20% low."""
    b = p.baseline
    assert b.energy_intake_kcal is not None
    loss = float(rng.uniform(0.02, 0.08))
    weights = b.weight_kg - loss * np.arange(days) + rng.normal(0, 0.3, days)
    intakes = 0.8 * (b.energy_intake_kcal - 500) * (1 + rng.normal(0, 0.1, days))
    weighed = rng.random(days) > 0.1
    logged = rng.random(days) > 0.15
    return [
        {
            "subject_id": sid, "date": b.date + timedelta(days=k),
            "weight_kg": round(float(weights[k]), 2) if weighed[k] else None,
            "energy_intake_kcal": round(float(intakes[k]), 1) if logged[k] else None,
            "activity_delta": 2.0,
        }
        for k in range(days)
    ]  # fmt: skip


def seed(url: str, n: int, days: int) -> tuple[list[uuid.UUID], float]:
    """``n`` subjects with ``days`` mornings each and a full set of stale estimate rows (the
    first subject's replay, cloned: a re-estimation replays from the logs, not from them)."""
    started = time.perf_counter()
    engine = build_engine(url)
    sessions = build_sessionmaker(engine)
    rng = np.random.default_rng(30)
    base_date = date.today() - timedelta(days=days)
    ids: list[uuid.UUID] = []
    with sessions() as session:
        owner, _ = auth.create_token(session, "clinician", "bench")
        logs: list[dict[str, Any]] = []
        for _ in range(n):
            payload = _payload(rng, base_date, days)
            made = subjects.create_subject(session, owner, payload, None)
            assert not isinstance(made, subjects.idempotency.Replay)
            sid = made[0].id
            ids.append(sid)
            logs.extend(_logs(rng, sid, payload, days))
            if len(logs) >= BATCH * 20:
                _insert(session, DayLog, logs)
                logs = []
        _insert(session, DayLog, logs)
        first = repository.get_subject(session, ids[0])
        assert first is not None
        with write_transaction(session, first) as plan:
            window = estimation.replay(session, first, plan, first.baseline_date)
            template = list(window.pending)
            session.rollback()
        rows: list[dict[str, Any]] = []
        for sid in ids:
            rows.extend({**r, "subject_id": sid, "model_version": None} for r in template)
            if len(rows) >= BATCH * 20:
                _insert(session, Estimate, rows)
                rows = []
        _insert(session, Estimate, rows)
    engine.dispose()
    return ids, time.perf_counter() - started


def _insert(session: Any, model: Any, rows: list[dict[str, Any]]) -> None:
    for i in range(0, len(rows), BATCH):
        session.execute(insert(model), rows[i : i + BATCH])
    session.commit()


def read_times(url: str, ids: list[uuid.UUID]) -> list[float]:
    """The reads of a replay from the baseline (the day logs, the measurements, the latest
    log's date, the advice of the day before), timed alone per subject."""
    engine = build_engine(url)
    out = []
    with build_sessionmaker(engine)() as session:
        for sid in ids:
            subject = repository.get_subject(session, sid)
            assert subject is not None
            session.commit()
            started = time.perf_counter()
            repository.day_input_rows(session, sid, None)
            repository.measurement_rows(session, sid)
            repository.last_logged_date(session, sid)
            repository.current_plan(session, sid)
            repository.latest_recommendation(session, sid, date.today())
            out.append(time.perf_counter() - started)
            session.commit()
    engine.dispose()
    return out


def run_engine(engine: str, url: str, args: argparse.Namespace, tmp: Path) -> dict[str, Any]:
    upgrade_head(url)
    ids, seeded_s = seed(url, args.subjects, args.days)
    print(
        f"{engine}: seeded {len(ids)} subjects x {args.days} days in {seeded_s:.0f} s", flush=True
    )
    runs = []
    for workers in args.workers:
        report = tmp / f"{engine}-{workers}.jsonl"
        summary = reestimation.run(
            url, reestimation.Selection("all", force=True), reestimation.Options(),
            workers=workers, report=report,
        )  # fmt: skip
        lines = [json.loads(x) for x in report.read_text().splitlines()[:-1]]
        assert summary.statuses == {"reestimated": len(ids)}, summary.statuses
        years = summary.subject_years
        busy = sum(line["seconds"]["total"] for line in lines)  # worker-seconds in subjects
        phases = ("lock", "check", "replay", "advise", "report", "store", "commit", "total")
        phase = {k: statistics.median(line["seconds"][k] for line in lines) for k in phases}
        runs.append({
            "workers": workers, "seconds": summary.seconds, "subject_years": years,
            "per_s": years / summary.seconds, "per_s_per_worker": years / summary.seconds / workers,
            "steady_per_s_per_worker": years / busy, "median_s": phase,
        })  # fmt: skip
        print(f"{engine}: {workers} worker(s): {summary.seconds:.1f} s, "
              f"{years / summary.seconds:.1f} subject-years/s", flush=True)  # fmt: skip
    reads = read_times(url, ids[: args.sample])
    one = runs[0]["median_s"]
    read_s = statistics.median(reads)
    split = {
        "reads_s": read_s + one["check"] + one["report"],
        "compute_s": one["replay"] - read_s + one["advise"],
        "writes_s": one["store"] + one["commit"],
        "lock_s": one["lock"],
    }
    return {"engine": engine, "subjects": len(ids), "days": args.days, "seed_s": seeded_s,
            "runs": runs, "one_subject_year_at_1_worker": split}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subjects", type=int, default=1000)
    parser.add_argument("--days", type=int, default=365)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--engines", nargs="+", default=["sqlite", "postgres"])
    parser.add_argument("--postgres", default=DEFAULT_POSTGRES)
    parser.add_argument("--sample", type=int, default=50, help="subjects whose reads are timed")
    parser.add_argument("--out", default="reestimate")
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp_dir:
        tmp = Path(tmp_dir)
        for engine in args.engines:
            if engine == "sqlite":
                results.append(run_engine(engine, f"sqlite:///{tmp / 'bench.db'}", args, tmp))
                continue
            made = postgres_schema(args.postgres)
            if made is None:
                continue
            url, schema = made
            try:
                results.append(run_engine(engine, url, args, tmp))
            finally:
                drop_schema(args.postgres, schema)
    rows = []
    for r in results:
        base = r["runs"][0]["per_s"]
        for run in r["runs"]:
            rows.append([r["engine"], run["workers"], round(run["seconds"], 1),
                         round(run["per_s"], 1), round(run["per_s_per_worker"], 1),
                         round(run["steady_per_s_per_worker"], 1), round(run["per_s"] / base, 2)])  # fmt: skip
    print(table(["engine", "workers", "wall s", "subject-years/s", "per worker",
                 "steady per worker", "scaling"], rows))  # fmt: skip
    for r in results:
        s = r["one_subject_year_at_1_worker"]
        print(f"{r['engine']}: one subject-year at 1 worker: reads {1000 * s['reads_s']:.1f} ms, "
              f"compute {1000 * s['compute_s']:.1f} ms, writes and commit {1000 * s['writes_s']:.1f} ms, "
              f"taking the lock {1000 * s['lock_s']:.1f} ms")  # fmt: skip
    path = write_json(args.out, {"results": results})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
