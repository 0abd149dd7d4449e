"""Shared helpers for the benches: the machine, interleaved timing, tables, JSON, synthetic data.

The machine these run on is shared and noisy, so every bench times its variants interleaved in
one run (round-robin, several rounds) and reports ratios between them next to the absolute
figures; CPU time (``time.process_time``) is reported beside wall time because other tenants
inflate the latter.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from app.core.model import ControlModel, Plant, State  # noqa: E402
from app.core.observer import DayInput, Measurement  # noqa: E402
from app.core.parameters import Baseline, ModelParameters  # noqa: E402


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        commit = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, check=False,
        ).stdout.strip()  # fmt: skip
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain"],
            capture_output=True, text=True, check=False,
        ).stdout.strip()  # fmt: skip
    except OSError:
        commit, dirty = "", ""
    return {
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "nproc": os.cpu_count(),
        "cpu": cpu,
        "load_average": os.getloadavg(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "commit": commit + ("+dirty" if dirty else ""),
    }


@dataclass
class Timing:
    """Per-call times of one variant over interleaved rounds (seconds)."""

    name: str
    wall: list[float]
    cpu: list[float]

    @property
    def best(self) -> float:
        return min(self.wall)

    @property
    def median(self) -> float:
        return statistics.median(self.wall)

    @property
    def cpu_best(self) -> float:
        return min(self.cpu)

    def as_dict(self) -> dict[str, float]:
        return {
            "best_s": self.best,
            "median_s": self.median,
            "cpu_best_s": self.cpu_best,
            "rounds": len(self.wall),
        }


def interleaved(
    variants: dict[str, Callable[[], object]], rounds: int = 7, number: int = 1
) -> dict[str, Timing]:
    """Time each variant ``number`` calls at a time, round-robin over ``rounds`` rounds."""
    out = {name: Timing(name, [], []) for name in variants}
    for fn in variants.values():  # warm-up (imports, caches, first compilation)
        fn()
    for _ in range(rounds):
        for name, fn in variants.items():
            c0, t0 = time.process_time(), time.perf_counter()
            for _ in range(number):
                fn()
            out[name].wall.append((time.perf_counter() - t0) / number)
            out[name].cpu.append((time.process_time() - c0) / number)
    return out


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A plain-text table (also valid Markdown)."""

    def fmt(v: object) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    cells = [[fmt(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(headers)]
    lines = [
        "| " + " | ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)) + " |",
        "|" + "|".join("-" * (w + 2) for w in widths) + "|",
    ]
    lines += [
        "| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |"
        for row in cells
    ]
    return "\n".join(lines)


def write_json(name: str, doc: dict[str, Any]) -> Path:
    """Write ``bench/results/NAME.json`` with the machine description added."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps({"machine": machine(), **doc}, indent=2, default=float) + "\n")
    return path


# -- synthetic subjects --------------------------------------------------------------------------

PARAMS = ModelParameters()
BASELINE = Baseline(F=30.0, L=45.0, ECF=25.0, EI=3500.0)
MODEL = ControlModel.fitted(PARAMS, BASELINE, 10.0, 35.0)


@dataclass(frozen=True)
class History:
    """One subject's logs as the service hands them to ``observer.replay``."""

    logs: list[DayInput]
    measurements: list[Measurement]
    assumed: dict[int, tuple[float, float]]
    last_day: int


def synthetic_history(days: int, seed: int = 0, noise_kg: float = 0.3) -> History:
    """A realistic history from the plant: a 15% intake cut with 5% day-to-day scatter, activity
    around 5 kcal/kg/day, scale noise of ``noise_kg`` (sd), 5% of weigh-ins and of intakes
    missing (the missing intakes assumed, as the issued recommendation would be), and a DXA
    every 90 days (fat only, and fat + lean on alternate ones)."""
    rng = np.random.default_rng(seed)
    plant = Plant(PARAMS, BASELINE)
    x: State = (BASELINE.F, BASELINE.L, BASELINE.ECF)
    logs, meas, assumed = [], [], {}
    for k in range(days + 1):
        EI = 0.85 * BASELINE.EI * (1 + 0.05 * rng.standard_normal())
        delta = max(0.0, 5.0 * (1 + 0.2 * rng.standard_normal()))
        weight = None if rng.random() < 0.05 else sum(x) + noise_kg * rng.standard_normal()
        logged = None if rng.random() < 0.05 else EI
        logs.append(DayInput(k, weight=weight, EI=logged, delta=delta))
        if logged is None:
            assumed[k] = (EI, delta)
        if k and k % 90 == 0:
            meas.append(Measurement(k, F=x[0], L=x[1] if (k // 90) % 2 else None))
        x = plant.step_day(x, EI, delta)
    return History(logs, meas, assumed, days)
