"""schemathesis against a running server's OpenAPI document, with valid tokens and ids.

Starts ``bodycomp serve`` on a fresh database, creates an admin and a clinician with
``bodycomp create-token``, a subject with a few logged days and a DXA (so every
``{subject_id}`` resolves), a second subject for ``DELETE`` to remove, and a device token
for ``DELETE /v1/tokens/{token_id}``. Then ``schemathesis run`` (examples, coverage,
fuzzing and stateful phases) with every check but ``positive_data_acceptance``: the API
refuses, with a documented 409/422, schema-valid requests that break rules a schema cannot
state (dates relative to the baseline and today, the 5 kg daily jump, a safe plan, one DXA
per date).

Prints the number of generated cases and every failure; exits non-zero on any failure or
error, or when fewer than ``--min-cases`` cases ran. Run: ``scripts/fuzz``.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx

from tests.reliability import harness
from tests.reliability.workload import day_values, device_token, new_subject, today

SKIPPED_CHECKS = ("positive_data_acceptance",)
ADMIN_OPERATIONS = "^POST /v1/(principals|tokens)$"
RUN_TIMEOUT_S = 900


TOOL_ERROR = "Runtime Error"  # how the fuzzer's report names a crash of its own


@dataclass
class Figures:
    engine: str
    operations: int = 0
    cases: int = 0
    failures: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    server_errors: list[str] = field(default_factory=list)
    secrets_logged: int = 0
    exit_code: int = -1
    min_cases: int = 3000

    @property
    def ok(self) -> bool:
        return (
            self.exit_code == 0
            and not self.failures
            and not self.errors
            and not self.server_errors
            and self.secrets_logged == 0
            and self.cases >= self.min_cases
        )

    @property
    def tool_crashed_only(self) -> bool:
        """Whether the only thing wrong is the fuzzer crashing inside itself (its "Runtime
        Error", e.g. the interpreter failing to parse a strategy's lambda): no failing check,
        no server error, so nothing was found about the service."""
        return (
            bool(self.errors)
            and all(e.startswith(TOOL_ERROR) for e in self.errors)
            and not self.failures
            and not self.server_errors
            and self.secrets_logged == 0
        )

    def report(self) -> str:
        lines = [
            f"[{self.engine}] schemathesis: {self.operations} operations, {self.cases} generated "
            f"cases, {len(self.failures)} failures, {len(self.errors)} errors, "
            f"server error lines {len(self.server_errors)}, log lines with a token secret "
            f"{self.secrets_logged} (checks: all but "
            f"{', '.join(SKIPPED_CHECKS)})"
        ]
        lines += [f"  failure: {f}" for f in self.failures[:30]]
        lines += [f"  error: {e}" for e in self.errors[:10]]
        lines += [f"  server: {s}" for s in self.server_errors[:10]]
        if self.cases < self.min_cases:
            lines.append(f"  fewer than {self.min_cases} cases")
        return "\n".join(lines)


def seed_data(base_url: str, clinician: str) -> dict[str, str]:
    """A subject with five logged days and a DXA, another to delete, a token to revoke."""
    baseline = today() - timedelta(days=30)
    with httpx.Client(base_url=base_url, timeout=60) as client:
        subject_id = new_subject(client, clinician, baseline)
        victim_id = new_subject(client, clinician, baseline)
        days = [
            {"date": (baseline + timedelta(days=d)).isoformat(), **day_values(1, d)}
            for d in range(5)
        ]
        headers = harness.bearer(clinician)
        response = client.post(
            f"/v1/subjects/{subject_id}/days", json={"days": days}, headers=headers
        )
        response.raise_for_status()
        dxa = {
            "date": (baseline + timedelta(days=2)).isoformat(),
            "method": "dxa",
            "fat_mass_kg": 29.6,
        }
        client.post(f"/v1/subjects/{subject_id}/measurements", json=dxa, headers=headers)
        client.get(f"/v1/subjects/{subject_id}/recommendation", headers=headers)
        token = client.post(
            f"/v1/subjects/{subject_id}/device-tokens", json={"name": "fuzz"}, headers=headers
        )
        token.raise_for_status()
        device_token(client, clinician, subject_id)  # a second device, left alone
    return {"subject_id": subject_id, "victim_id": victim_id, "token_id": token.json()["id"]}


def _toml_string(value: str) -> str:
    return json.dumps(value)  # a JSON string literal is a valid TOML basic string


def write_config(
    path: Path,
    base_url: str,
    admin: str,
    clinician: str,
    ids: dict[str, str],
    max_examples: int,
    seed: int,
) -> None:
    checks = "\n".join(f"{name}.enabled = false" for name in SKIPPED_CHECKS)
    path.write_text(
        f"""
base-url = {_toml_string(base_url)}
seed = {seed}
workers = 2
request-timeout = 60
headers = {{ Authorization = {_toml_string("Bearer " + clinician)} }}

[generation]
max-examples = {max_examples}
database = "none"

[checks]
{checks}

[parameters]
subject_id = {_toml_string(ids["subject_id"])}
token_id = {_toml_string(ids["token_id"])}

[[operations]]
include-name-regex = {_toml_string(ADMIN_OPERATIONS)}
headers = {{ Authorization = {_toml_string("Bearer " + admin)} }}

[[operations]]
include-name = "DELETE /v1/subjects/{{subject_id}}"
parameters = {{ subject_id = {_toml_string(ids["victim_id"])} }}
"""
    )


def schemathesis_command() -> str:
    beside = Path(sys.executable).with_name("schemathesis")
    found = str(beside) if beside.exists() else shutil.which("schemathesis")
    if found is None:
        raise RuntimeError("schemathesis is not installed (pip install -e '.[dev]')")
    return found


def read_report(report: dict[str, Any], figures: Figures) -> None:
    figures.operations = int(report.get("operations", {}).get("tested", 0))
    figures.cases = int(report.get("test_cases", {}).get("generated", 0))
    for failure in report.get("failures", []):
        figures.failures.append(_describe(failure))
    for error in report.get("errors", []):
        figures.errors.append(_describe(error))


def _describe(item: Any) -> str:
    if not isinstance(item, dict):
        return str(item)[:300]
    head = " ".join(str(item[k]) for k in ("code", "title") if item.get(k))
    where = ", ".join(item.get("operations") or [])
    return f"{head} x{item.get('count', 1)}" + (f": {where}" if where else "")


def run_engine(
    engine: str, *, max_examples: int = 60, seed: int = 20261214, min_cases: int = 1000
) -> Figures:
    figures = Figures(engine, min_cases=min_cases)
    with tempfile.TemporaryDirectory(prefix=f"bc-fuzz-{engine}-") as tmp:
        directory = Path(tmp)
        with harness.fresh_database(engine, directory) as url:
            admin = harness.create_token(url, directory, "admin", "fuzz-admin")
            clinician = harness.create_token(url, directory, "clinician", "fuzz-clinician")
            # webhooks configured, so registering an endpoint is exercised, not refused (503)
            key = base64.urlsafe_b64encode(os.urandom(32)).decode("ascii")
            with harness.Deployment(url, directory, {"APP_WEBHOOK_KEY": key}) as server:
                ids = seed_data(server.base_url, clinician)
                config = directory / "schemathesis.toml"
                write_config(config, server.base_url, admin, clinician, ids, max_examples, seed)
                command = [
                    schemathesis_command(),
                    "--config-file",
                    str(config),
                    "run",
                    f"{server.base_url}/openapi.json",
                    "--report",
                    "json",
                    "--report-json-path",
                    str(directory / "report.json"),
                    "--no-color",
                ]
                result = subprocess.run(
                    command,
                    cwd=directory,
                    capture_output=True,
                    text=True,
                    timeout=RUN_TIMEOUT_S,
                    check=False,
                )
                figures.exit_code = result.returncode
                report_path = directory / "report.json"
                if report_path.exists():
                    read_report(json.loads(report_path.read_text()), figures)
                if result.returncode != 0:
                    harness.say(result.stdout[-20000:])
                    harness.say(result.stderr[-4000:])
            figures.server_errors = server.server_errors()
            figures.secrets_logged = server.secrets_in_log()
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--engine", choices=("sqlite", "postgres", "all"), default="sqlite")
    parser.add_argument("--max-examples", type=int, default=60)
    parser.add_argument("--seed", type=int, default=20261214)
    parser.add_argument("--min-cases", type=int, default=3000)
    args = parser.parse_args(argv)
    engines = ("sqlite", "postgres") if args.engine == "all" else (args.engine,)
    ok = True
    for engine in engines:
        figures = run_engine(
            engine, max_examples=args.max_examples, seed=args.seed, min_cases=args.min_cases
        )
        if figures.tool_crashed_only:
            # a crash inside the fuzzer is no finding, but its run is incomplete: run again
            # once with the next seed, and judge that run whole
            harness.say(figures.report() + "\n  the fuzzer crashed inside itself: once more, "
                        f"seed {args.seed + 1}")  # fmt: skip
            figures = run_engine(
                engine, max_examples=args.max_examples, seed=args.seed + 1,
                min_cases=args.min_cases,
            )  # fmt: skip
        harness.say(figures.report())
        ok = ok and figures.ok
    harness.say("fuzz: " + ("PASS" if ok else "FAIL"))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
