"""The image and compose run the server as decision 0021 describes: ``bodycomp serve`` (its
limits, its one access line, its bounded stop) as PID 1 stopped by SIGTERM, and compose waits
longer than the stop can take before it kills."""

from __future__ import annotations

import re
from pathlib import Path

import yaml

from app.server import STOP_MARGIN_S
from app.settings import Settings

ROOT = Path(__file__).resolve().parents[1]


def _seconds(text: str) -> float:
    match = re.fullmatch(r"(?:(\d+)m)?(?:(\d+(?:\.\d+)?)s)?", text)
    assert text
    assert match, text
    return int(match[1] or 0) * 60 + float(match[2] or 0)


def test_the_image_execs_bodycomp_serve_and_stops_it_with_sigterm() -> None:
    dockerfile = (ROOT / "Dockerfile").read_text()
    (cmd,) = [line for line in dockerfile.splitlines() if line.startswith("CMD ")]
    assert "exec bodycomp serve" in cmd
    assert "uvicorn" not in cmd
    assert "STOPSIGNAL SIGTERM" in dockerfile.splitlines()


def test_compose_waits_longer_than_the_bounded_stop() -> None:
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    api = compose["services"]["api"]
    assert api.get("stop_signal", "SIGTERM") == "SIGTERM"
    grace = Settings(database_url="sqlite://").shutdown_grace_s
    assert _seconds(api["stop_grace_period"]) > grace + STOP_MARGIN_S
    command = api.get("command") or []
    assert not any("uvicorn" in part for part in command)  # the image's CMD: bodycomp serve
