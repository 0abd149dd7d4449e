"""``bodycomp reestimate`` (issue 30, item 3): every selected subject replayed from its baseline
in the write transaction a day write takes, through the same session code as the served app.

On both engines: nothing moves when nothing changed, tampered or stale rows come back equal to
a fresh replay, a rerun after an interruption does only what was left, a dry run stores nothing,
the report lists a subject whose advice moved beyond the threshold, and a day PUT to a subject
being re-estimated waits for it and is kept.
"""

from __future__ import annotations

import json
import threading
import uuid
from collections.abc import Callable, Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session

from app import cli
from app.db import repository
from app.db.models import Estimate, Recommendation
from app.db.session import write_transaction
from app.services import estimation, reestimation
from app.settings import get_settings
from tests.support import bearer, subject_payload, today

DAYS = 40
# every stored column but the version stamp, which a replay sets
COLUMNS = [c.name for c in Estimate.__table__.columns if c.name != "model_version"]


OLD = "bodycomp-core/0"  # the model version an earlier release stamped its rows with


def _seed(client: TestClient, token: str, days: int = DAYS, lose: float = 0.08) -> str:
    """A subject logging ``days`` mornings through the API (one batch), under-logging intake;
    its plan's intake bounds wide enough that the advice is rarely at one. Written by an
    earlier model: its rows carry :data:`OLD`, so a re-estimation has them to do."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(estimation, "MODEL_VERSION", OLD)
        return _post_days(client, token, days, lose)


def _post_days(client: TestClient, token: str, days: int, lose: float) -> str:
    base_date = today() - timedelta(days=days)
    payload = subject_payload()
    payload["baseline"]["date"] = base_date.isoformat()
    payload["plan"]["bounds"] = {"energy_intake_kcal": {"min": 1500.0, "max": 3500.0}}
    r = client.post("/v1/subjects", json=payload, headers=bearer(token))
    assert r.status_code == 201, r.text
    sid: str = r.json()["id"]
    logged = [
        {
            "date": (base_date + timedelta(days=k)).isoformat(),
            "weight_kg": round(100.0 - lose * k + 0.2 * ((k * 7) % 3 - 1), 2),
            "energy_intake_kcal": 2400.0 + 10 * (k % 5),
            "activity_delta": 2.0,
        }
        for k in range(days)
    ]
    r = client.post(f"/v1/subjects/{sid}/days", json={"days": logged}, headers=bearer(token))
    assert r.status_code == 200, r.text
    return sid


def _stored(session: Session, sid: str) -> list[dict[str, Any]]:
    session.commit()  # a new snapshot: what the other connections committed since
    rows = repository.list_estimates(session, uuid.UUID(sid))
    return [{name: getattr(row, name) for name in COLUMNS} for row in rows]


def _versions(session: Session, sid: str) -> set[str | None]:
    session.commit()
    found = session.scalars(
        select(Estimate.model_version).where(Estimate.subject_id == uuid.UUID(sid)).distinct()
    )
    return set(found)


def _fresh(app: FastAPI, sid: str) -> list[dict[str, Any]]:
    """A replay from the baseline of what is stored now, rolled back: the reference."""
    with app.state.sessionmaker() as session:
        subject = repository.get_subject(session, uuid.UUID(sid))
        assert subject is not None
        with write_transaction(session, subject) as plan:
            window = estimation.replay(session, subject, plan, subject.baseline_date)
            rows = [{name: row[name] for name in COLUMNS} for row in window.pending]
            session.rollback()
    return rows


def _recommendations(session: Session) -> int:
    session.commit()
    return session.scalar(select(func.count()).select_from(Recommendation)) or 0


def _lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


@pytest.fixture
def rerun(database_url: str, tmp_path: Path) -> Callable[..., reestimation.Summary]:
    """``reestimation.run`` on the test's database, its report in ``tmp_path``."""

    def call(
        selection: reestimation.Selection | None = None,
        report: str = "report.jsonl",
        **options: Any,
    ) -> reestimation.Summary:
        workers = options.pop("workers", 1)
        return reestimation.run(
            database_url,
            selection or reestimation.Selection("all"),
            reestimation.Options(**options),
            workers=workers,
            report=tmp_path / report,
        )

    return call


def test_nothing_moves_when_nothing_changed(
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    rerun: Callable[..., reestimation.Summary],
    tmp_path: Path,
) -> None:
    """Rows a day write stored are replayed to the same values, stamped with the model
    version; the advice the next read issues is the one reported; a second run finds nothing
    to do, and a forced one stores the same values again."""
    sids = [_seed(client, clinician_token), _seed(client, clinician_token, lose=0.02)]
    before = {sid: _stored(db_session, sid) for sid in sids}
    issued = _recommendations(db_session)
    assert all(_versions(db_session, sid) == {OLD} for sid in sids)

    summary = rerun()
    assert summary.statuses == {"reestimated": 2}
    assert summary.review == []
    for sid in sids:
        assert _stored(db_session, sid) == before[sid]
        assert _versions(db_session, sid) == {estimation.MODEL_VERSION}
    assert _recommendations(db_session) == issued  # nothing issued by the re-estimation
    lines = {line["subject_id"]: line for line in _lines(tmp_path / "report.jsonl")[:-1]}
    for sid in sids:
        line = lines[sid]
        assert line["fat_mass_change_kg"] == 0.0
        assert line["days"] == DAYS + 1
        advised = client.get(f"/v1/subjects/{sid}/recommendation", headers=bearer(clinician_token))
        assert advised.status_code == 200, advised.text
        assert advised.json()["date"] == line["advice_date"]
        # the response rounds to 0.1 kcal
        assert advised.json()["energy_intake_kcal"] == pytest.approx(
            line["energy_intake_kcal_after"], abs=0.051
        )
        assert abs(line["energy_intake_change_kcal"]) < 1e-6

    assert rerun(report="again.jsonl").selected == 0
    forced = rerun(reestimation.Selection("all", force=True), report="forced.jsonl")
    assert forced.statuses == {"reestimated": 2}
    for sid in sids:
        assert _stored(db_session, sid) == before[sid]


def test_tampered_and_stale_rows_come_back_equal_to_a_fresh_replay(
    app: FastAPI,
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    rerun: Callable[..., reestimation.Summary],
    tmp_path: Path,
) -> None:
    current, stale = _seed(client, clinician_token), _seed(client, clinician_token)
    rerun()
    for sid in (current, stale):  # values changed, mornings dropped, a filter state lost
        key = uuid.UUID(sid)
        db_session.execute(
            update(Estimate)
            .where(Estimate.subject_id == key)
            .values(fat_mass_kg=Estimate.fat_mass_kg + 3.0, filter_state=None)
        )
        repository.delete_estimates_from(db_session, key, today() - timedelta(days=5))
    db_session.execute(
        update(Estimate)
        .where(Estimate.subject_id == uuid.UUID(stale))
        .values(model_version="bodycomp-core/0")
    )
    db_session.commit()

    # --all replays the subject with rows of another version only
    summary = rerun()
    assert summary.statuses == {"reestimated": 1}
    assert _stored(db_session, stale) == _fresh(app, stale)
    assert _stored(db_session, current) != _fresh(app, current)
    line = _lines(tmp_path / "report.jsonl")[-2]
    assert line["subject_id"] == stale
    assert line["model_versions_before"] == ["bodycomp-core/0"]
    assert line["fat_mass_change_kg"] != 0.0

    # named subjects are replayed whatever made their rows
    summary = rerun(reestimation.Selection("subjects", subject_ids=(uuid.UUID(current),)))
    assert summary.statuses == {"reestimated": 1}
    assert _stored(db_session, current) == _fresh(app, current)
    assert _versions(db_session, current) == {estimation.MODEL_VERSION}


def test_a_rerun_after_an_interruption_does_only_what_was_left(
    app: FastAPI,
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    rerun: Callable[..., reestimation.Summary],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    sids = sorted(_seed(client, clinician_token, days=20) for _ in range(4))
    stored_before = {sid: _stored(db_session, sid) for sid in sids}
    store = estimation.store
    calls: list[int] = []

    def killed_in_the_third(session: Session, window: estimation.Window) -> None:
        calls.append(1)
        store(session, window)
        if len(calls) == 3:  # after its rows were written, before its commit
            raise KeyboardInterrupt

    monkeypatch.setattr(estimation, "store", killed_in_the_third)
    with pytest.raises(KeyboardInterrupt):
        rerun()
    monkeypatch.setattr(estimation, "store", store)
    done, left = sids[:2], sids[2:]
    for sid in done:
        assert _versions(db_session, sid) == {estimation.MODEL_VERSION}
    for sid in left:  # the third one's transaction was rolled back
        assert _versions(db_session, sid) == {OLD}
        assert _stored(db_session, sid) == stored_before[sid]
    assert [line["subject_id"] for line in _lines(tmp_path / "report.jsonl")] == done

    replayed: list[str] = []
    replay = estimation.replay

    def counted(session: Session, subject: Any, *args: Any, **kwargs: Any) -> Any:
        replayed.append(str(subject.id))
        return replay(session, subject, *args, **kwargs)

    monkeypatch.setattr(estimation, "replay", counted)
    summary = rerun()
    assert replayed == left
    assert summary.statuses == {"reestimated": 2}
    monkeypatch.setattr(estimation, "replay", replay)
    for sid in sids:
        assert _versions(db_session, sid) == {estimation.MODEL_VERSION}
        assert _stored(db_session, sid) == _fresh(app, sid)
    lines = _lines(tmp_path / "report.jsonl")
    assert [line["subject_id"] for line in lines if line["kind"] == "subject"] == sids


def test_a_dry_run_stores_nothing(
    app: FastAPI,
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    rerun: Callable[..., reestimation.Summary],
    tmp_path: Path,
) -> None:
    sid = _seed(client, clinician_token)
    db_session.execute(
        update(Estimate)
        .where(Estimate.subject_id == uuid.UUID(sid))
        .values(fat_mass_kg=Estimate.fat_mass_kg - 2.0)
    )
    db_session.commit()
    before, issued = _stored(db_session, sid), _recommendations(db_session)
    fresh = _fresh(app, sid)

    summary = rerun(dry_run=True)
    assert summary.statuses == {"dry_run": 1}
    assert _stored(db_session, sid) == before
    assert _versions(db_session, sid) == {OLD}
    assert _recommendations(db_session) == issued
    line = _lines(tmp_path / "report.jsonl")[0]
    assert line["fat_mass_kg_before"] == before[-1]["fat_mass_kg"]
    assert line["fat_mass_kg_after"] == fresh[-1]["fat_mass_kg"]
    assert line["fat_mass_change_kg"] == pytest.approx(2.0, abs=0.5)
    assert rerun(dry_run=True, report="again.jsonl").statuses == {"dry_run": 1}


def test_the_report_lists_a_subject_whose_advice_moved_beyond_the_threshold(
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    rerun: Callable[..., reestimation.Summary],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    """One subject's days were written under an earlier advice rule (150 kcal more told); its
    next advice moves when re-estimated, the other's does not."""
    told = estimation.told_intake

    def earlier_rule(spec: Any, eaten_kcal: float, bias: float) -> float:
        return told(spec, eaten_kcal, bias) + 150.0

    monkeypatch.setattr(estimation, "told_intake", earlier_rule)
    monkeypatch.setattr(estimation, "MODEL_VERSION", "bodycomp-core/0")
    moved = _seed(client, clinician_token)
    monkeypatch.undo()
    kept = _seed(client, clinician_token)

    summary = rerun(threshold_kcal=100.0)
    assert summary.review == [moved]
    lines = {line["subject_id"]: line for line in _lines(tmp_path / "report.jsonl")[:-1]}
    assert lines[moved]["energy_intake_change_kcal"] == pytest.approx(-150.0, abs=1e-6)
    assert lines[moved]["review"] is True
    assert abs(lines[kept]["energy_intake_change_kcal"]) < 1e-6
    assert lines[kept]["review"] is False
    assert _lines(tmp_path / "report.jsonl")[-1]["review"] == [moved]
    advised = client.get(f"/v1/subjects/{moved}/recommendation", headers=bearer(clinician_token))
    assert advised.json()["energy_intake_kcal"] == pytest.approx(
        lines[moved]["energy_intake_kcal_after"], abs=0.051
    )


def test_a_day_put_during_the_reestimation_waits_and_is_kept(
    app: FastAPI,
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    rerun: Callable[..., reestimation.Summary],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The re-estimation holds the subject (its replay read the history) when a PUT of a new
    morning arrives: the PUT waits for its commit, then stores its day and re-estimates from
    the re-estimated rows; nothing is lost."""
    sid = _seed(client, clinician_token)
    holding, release = threading.Event(), threading.Event()
    replay = estimation.replay

    def slow(*args: Any, **kwargs: Any) -> Any:
        window = replay(*args, **kwargs)
        if threading.current_thread().name == "reestimate":
            holding.set()
            release.wait(10)
        return window

    monkeypatch.setattr(estimation, "replay", slow)
    results: list[reestimation.Summary] = []
    worker = threading.Thread(target=lambda: results.append(rerun()), name="reestimate")
    worker.start()
    assert holding.wait(30)
    new_day = today().isoformat()
    answered: list[Any] = []
    put = threading.Thread(
        target=lambda: answered.append(
            client.put(
                f"/v1/subjects/{sid}/days/{new_day}",
                json={"weight_kg": 96.0, "energy_intake_kcal": 2500.0, "activity_delta": 2.0},
                headers=bearer(clinician_token),
            )
        )
    )
    put.start()
    put.join(1.0)
    assert put.is_alive(), "the PUT waits for the re-estimation's transaction"
    release.set()
    worker.join(30)
    put.join(30)
    assert results[0].statuses == {"reestimated": 1}
    assert answered[0].status_code == 200, answered[0].text
    monkeypatch.setattr(estimation, "replay", replay)
    stored = _stored(db_session, sid)
    assert stored[-2]["date"].isoformat() == new_day
    assert stored[-2]["measured_weight_kg"] == 96.0
    assert stored == _fresh(app, sid)
    assert answered[0].json()["estimate"]["fat_mass_kg"] == pytest.approx(
        stored[-2]["fat_mass_kg"], abs=0.0006
    )  # the response rounds to grams


def test_two_worker_processes_replay_each_subject_once(
    app: FastAPI,
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    rerun: Callable[..., reestimation.Summary],
    tmp_path: Path,
) -> None:
    sids = sorted(_seed(client, clinician_token, days=15) for _ in range(3))
    summary = rerun(workers=2)
    assert summary.statuses == {"reestimated": 3}
    lines = _lines(tmp_path / "report.jsonl")
    assert sorted(line["subject_id"] for line in lines[:-1]) == sids
    assert lines[-1]["workers"] == 2
    for sid in sids:
        assert _versions(db_session, sid) == {estimation.MODEL_VERSION}
        assert _stored(db_session, sid) == _fresh(app, sid)


@pytest.fixture
def served_database(database_url: str, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    monkeypatch.setenv("DATABASE_URL", database_url)
    get_settings.cache_clear()
    yield database_url
    get_settings.cache_clear()


def test_the_command_reads_its_subjects_file_and_refuses_a_bad_line(
    served_database: str,
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    sid = _seed(client, clinician_token, days=10)
    listed = tmp_path / "subjects.txt"
    listed.write_text(f"# to review\n{sid}\n\n{uuid.uuid4()}  # deleted since\n")
    report = tmp_path / "cli.jsonl"
    assert cli.main(["reestimate", "--subjects", str(listed), "--report", str(report)]) == 0
    statuses = {line["subject_id"]: line["status"] for line in _lines(report)[:-1]}
    assert statuses[sid] == "reestimated"
    assert sorted(statuses.values()) == ["gone", "reestimated"]
    assert report.stat().st_mode & 0o777 == 0o600
    assert json.loads(capsys.readouterr().out)["statuses"] == {"gone": 1, "reestimated": 1}

    listed.write_text(f"{sid}\nnot-an-id\n")
    assert cli.main(["reestimate", "--subjects", str(listed), "--report", str(report)]) == 2
    assert "line 2: not a subject id" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["reestimate", "--since", "yesterday"])


def test_since_selects_the_subjects_written_since_then(
    client: TestClient, clinician_token: str, rerun: Callable[..., reestimation.Summary]
) -> None:
    sid = _seed(client, clinician_token, days=10)
    tomorrow = cli._since((today() + timedelta(days=1)).isoformat())
    assert rerun(reestimation.Selection("since", since=tomorrow), dry_run=True).selected == 0
    summary = rerun(reestimation.Selection("since", since=cli._since(today().isoformat())))
    assert summary.statuses == {"reestimated": 1}
    assert summary.selected == 1, sid


def test_rows_a_day_write_stores_carry_the_current_model_version(
    client: TestClient,
    db_session: Session,
    clinician_token: str,
    rerun: Callable[..., reestimation.Summary],
) -> None:
    sid = _post_days(client, clinician_token, 10, 0.08)
    assert _versions(db_session, sid) == {estimation.MODEL_VERSION}
    summary = rerun()  # nothing a re-estimation of the current model has to do
    assert summary.selected == 0
    assert summary.statuses == {}
