"""The image and compose run the server as decision 0021 describes: ``bodycomp serve`` (its
limits, its one access line, its bounded stop) as PID 1 stopped by SIGTERM, and compose waits
longer than the stop can take before it kills."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import yaml

from app.server import STOP_MARGIN_S
from app.settings import Settings

ROOT = Path(__file__).resolve().parents[1]
REPLICAS = ("api1", "api2")  # compose's API services, one server line of the proxy each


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
    for name in REPLICAS:
        api = compose["services"][name]
        assert api.get("stop_signal", "SIGTERM") == "SIGTERM"
        grace = Settings(database_url="sqlite://").shutdown_grace_s
        assert _seconds(api["stop_grace_period"]) > grace + STOP_MARGIN_S
        command = api.get("command") or []
        assert not any("uvicorn" in part for part in command)  # the image's CMD: bodycomp serve


def test_compose_publishes_the_proxy_alone_in_front_of_the_api() -> None:
    # decision 0035: what uvicorn does not bound is the proxy's, so clients reach the API
    # through it only
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    services = compose["services"]
    assert all("ports" not in services[name] for name in REPLICAS)
    proxy = services["proxy"]
    assert proxy["build"]["context"] == "deploy/haproxy"
    assert proxy["environment"]["BODYCOMP_UPSTREAM"] == "api1:8000"
    assert proxy["environment"]["BODYCOMP_UPSTREAM2"] == "api2:8000"
    assert set(proxy["depends_on"]) == set(REPLICAS)
    (published,) = proxy["ports"]
    assert published.endswith(":8080")
    assert proxy["environment"]["BODYCOMP_PROXY_BIND"] == ":8080"
    dockerfile = (ROOT / "deploy" / "haproxy" / "Dockerfile").read_text()
    assert "apt-get install -y --no-install-recommends haproxy" in dockerfile  # Debian's
    assert "COPY haproxy.cfg /etc/haproxy/haproxy.cfg" in dockerfile
    # the proxy stops softly (SIGUSR1) within compose's wait, which outlasts the API's stop
    assert proxy["stop_signal"] == "SIGUSR1"
    assert _seconds(proxy["stop_grace_period"]) >= _seconds(services["api1"]["stop_grace_period"])


def test_compose_replicas_reach_postgres_through_the_pooler() -> None:
    # decision 0037: PgBouncer in transaction mode, and the engine set up for it
    services = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    for name in REPLICAS:
        environment = services[name]["environment"]
        assert "@pooler:6432/" in environment["DATABASE_URL"]
        assert environment["APP_DATABASE_POOLER"] == "transaction"
        assert services[name]["depends_on"]["pooler"]["condition"] == "service_started"
    assert "@db:5432/" in services["migrate"]["environment"]["DATABASE_URL"]  # one session
    pooler = services["pooler"]
    assert pooler["build"]["context"] == "deploy/pgbouncer"
    assert pooler["environment"]["BODYCOMP_POOLER_SERVER"] == "db:5432"
    assert "ports" not in pooler
    ini = (ROOT / "deploy" / "pgbouncer" / "pgbouncer.ini").read_text()
    assert re.search(r"^pool_mode = transaction$", ini, re.MULTILINE)
    # one section, which run continues (a second [pgbouncer] would reset it)
    assert re.findall(r"^\[.*\]$", ini, re.MULTILINE) == ["[pgbouncer]"]
    dockerfile = (ROOT / "deploy" / "pgbouncer" / "Dockerfile").read_text()
    assert "apt-get install -y --no-install-recommends pgbouncer" in dockerfile  # Debian's


def test_the_proxy_configuration_is_valid() -> None:
    from tests.reliability.proxy import CONFIG, UPSTREAM_ENV, haproxy_command

    for replicas in range(1, len(UPSTREAM_ENV) + 1):
        upstreams = {name: f"127.0.0.1:{8000 + i}" for i, name in enumerate(UPSTREAM_ENV)}
        env = {k: v for k, v in os.environ.items() if k not in UPSTREAM_ENV}
        env.update(dict(list(upstreams.items())[:replicas]))
        result = subprocess.run(
            [haproxy_command(), "-c", "-f", str(CONFIG)],
            env=env,
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )
        assert result.returncode == 0, result.stdout + result.stderr
    text = CONFIG.read_text()
    assert len(re.findall(r"^\s*server api\d ", text, re.MULTILINE)) == len(UPSTREAM_ENV)
