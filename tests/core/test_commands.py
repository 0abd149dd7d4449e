"""The core's command-line verbs: simulate writes its contract files; forecast reads JSON."""

import argparse
import csv
import io
import json
from pathlib import Path

import pytest

from app.commands import SERIES_COLUMNS, add_core_commands


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bodycomp")
    add_core_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return int(args.func(args))


def test_simulate_writes_metrics_series_and_figures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = _run(
        [
            "simulate",
            "tdc-body-mass",
            "--horizon-days",
            "40",
            "--seeds",
            "2",
            "--seed-base",
            "5",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["scenario"] == "tdc-body-mass"
    assert doc["horizon_days"] == 40
    assert doc["disturbance"] is True
    assert doc["seeds"] == [5, 6]
    with (out / "series.csv").open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == list(SERIES_COLUMNS)
    assert len(rows) == 1 + 2 * 140  # two seeds, H + 100 days each
    assert {p.name for p in out.glob("*.png")} == {
        "output.png",
        "composition.png",
        "observer.png",
        "inputs.png",
    }
    captured = capsys.readouterr()
    assert "tracking rms" in captured.out
    assert "seed 2/2" in captured.err  # progress over many seeds


def test_forecast_reads_the_contract_from_stdin(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    req = {
        "baseline": {
            "weight_kg": 100,
            "fat_mass_kg": 30,
            "lean_mass_kg": 45,
            "ecf_kg": 25,
            "energy_intake_kcal": 3500,
            "activity_delta": 0,
        },
        "days": 30,
        "schedule": [{"from_day": 0, "energy_intake_kcal": 3000, "activity_delta": 5}],
    }
    monkeypatch.setattr("sys.stdin", io.StringIO(json.dumps(req)))
    assert _run(["forecast", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    bands = {f"{n}_{end}_kg" for n in ("weight", "fat_mass", "lean_mass", "ecf")
             for end in ("low", "high")}  # fmt: skip
    assert set(doc) == {"day", "weight_kg", "fat_mass_kg", "lean_mass_kg", "ecf_kg", "model",
                        *bands}  # fmt: skip
    assert doc["model"] == "paper"
    assert len(doc["day"]) == 31
    assert doc["weight_kg"][0] == pytest.approx(100.0)
    assert doc["weight_kg"][-1] < 100.0


def test_forecast_rejects_bad_input_naming_the_field(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    req = {
        "baseline": {"weight_kg": 100, "fat_mass_kg": 130, "energy_intake_kcal": 3500},
        "days": 3,
    }
    monkeypatch.setattr("sys.stdin", io.StringIO(json.dumps(req)))
    assert _run(["forecast"]) == 2
    assert "fat_mass_kg" in capsys.readouterr().err


def test_scenarios_lists_every_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["scenarios"]) == 0
    out = capsys.readouterr().out
    for name in (
        "tdc-body-mass",
        "tdc-fat-mass",
        "switching-body-mass",
        "switching-fat-mass",
        "allocation-fl",
        "allocation-smc",
    ):
        assert name in out


def test_simulate_on_the_hall_plant_says_so(tmp_path: Path) -> None:
    out = tmp_path / "hall"
    args = ["simulate", "allocation-fl", "--horizon-days", "30", "--plant", "hall"]
    assert _run([*args, "--no-plots", "--out", str(out)]) == 0
    assert json.loads((out / "metrics.json").read_text())["plant"] == "hall"
    assert _run([*args[:4], "--no-plots", "--out", str(tmp_path / "p")]) == 0
    assert "plant" not in json.loads((tmp_path / "p" / "metrics.json").read_text())
