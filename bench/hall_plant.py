"""The paper's scenarios on two simulated people: the paper's own model and Hall's adult model.

    python bench/hall_plant.py [--seeds 20] [--no-plots]

For each scenario, the paper's observer and controllers run on both plants with the paper's
disturbances; the allocation scenarios (H = 365) also run with the model-mismatch state
(``app/core/mismatch.py``), also for two other Hall persons of the same weight and fat. Prints tracking RMS, fat-estimate RMS, saturated days and the
delta peak (means over seeds; tracking also its worst seed), writes
``bench/results/hall_plant.json`` and one figure per scenario, ``docs/figures/hall-*.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from app.core.hall_plant import HallSubject  # noqa: E402
from app.core.mismatch import MismatchGains  # noqa: E402
from app.core.scenarios import SCENARIOS, configure, run_seeds, summarise  # noqa: E402
from app.core.simulation import ScenarioConfig, SimulationResult  # noqa: E402

FIGURES = ROOT / "docs" / "figures"
# (label, plant, mismatch state); the last only for the allocation scenarios.
VARIANTS = (
    ("paper plant", "paper", False),
    ("hall plant", "hall", False),
    ("hall plant + mismatch state", "hall", True),
    ("paper plant + mismatch state", "paper", True),
)
# Other Hall persons at the same 100 kg and 30 kg fat (the allocation scenarios only).
OTHER_PERSONS = (HallSubject("male", 60.0, 1.70), HallSubject("female", 45.0, 1.70))


def _config(name: str, plant: str, with_mismatch: bool) -> ScenarioConfig:
    horizon = 365 if name.startswith("allocation") else None
    cfg = configure(name, horizon)
    gains = MismatchGains() if with_mismatch else None
    return replace(cfg, plant=plant, mismatch_gains=gains)  # type: ignore[arg-type]


def _row(doc: dict[str, Any], results: list[SimulationResult]) -> dict[str, float]:
    a = doc["aggregate"]
    return {
        "tracking_rms_kg_mean": a["tracking"]["rms_kg"]["mean"],
        "tracking_rms_kg_max": a["tracking"]["rms_kg"]["max"],
        "fat_estimate_rms_kg_mean": a["observer"]["rms_fat_kg"]["mean"],
        "saturated_days_mean": a["saturated_days"]["mean"],
        "delta_peak_mean": a["delta"]["max"]["mean"],
        "delta_peak_after_day_30_mean": float(np.mean([r.delta[30:].max() for r in results])),
        "final_weight_kg_mean": float(np.mean([r.x[-1].sum() for r in results])),
    }


def _plot(name: str, runs: dict[str, list[SimulationResult]]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), sharex=True)
    colors = dict(zip(runs, ("tab:blue", "tab:red", "tab:green", "tab:gray"), strict=False))
    r0 = next(iter(runs.values()))[0]
    days = np.arange(len(r0.reference))
    unit = "body mass" if r0.config.output == "body_mass" else "fat mass"
    axes[0, 0].plot(days, r0.reference, "k--", lw=1.0, label="reference")
    for label, results in runs.items():
        c = colors[label]
        first = results[0]
        axes[0, 0].plot(days, first.output, color=c, lw=1.0, label=label)
        err = np.array([r.error for r in results])
        axes[0, 1].plot(days, err.mean(axis=0), color=c, lw=1.0, label=f"{label} (mean)")
        axes[0, 1].fill_between(days, err.min(axis=0), err.max(axis=0), color=c, alpha=0.15)
        axes[1, 0].plot(days, np.mean([r.delta for r in results], axis=0), color=c, lw=1.0)
        axes[1, 1].plot(days, first.x[:, 0], color=c, lw=1.0)
        axes[1, 1].plot(days, first.x_hat[:, 0], color=c, lw=0.8, ls="--")
    axes[0, 0].set_ylabel(f"{unit} (kg), seed 0")
    axes[0, 0].legend(fontsize=8)
    axes[0, 1].axhline(0, color="k", lw=0.5)
    axes[0, 1].set_ylabel("true - reference (kg), mean and range")
    axes[0, 1].legend(fontsize=8)
    axes[1, 0].set_ylabel("commanded delta (kcal/kg/day), mean")
    axes[1, 1].set_ylabel("fat (kg): true solid, estimate dashed")
    for ax in axes[1]:
        ax.set_xlabel("day")
    n = len(r0.reference)
    fig.suptitle(
        f"{name} (H = {r0.config.horizon_days} d, {n} d, {len(runs[next(iter(runs))])} seeds)"
    )
    fig.tight_layout()
    path = FIGURES / f"hall-{name}.png"
    FIGURES.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--no-plots", action="store_true")
    args = ap.parse_args()
    seeds = list(range(args.seeds))
    t0 = time.perf_counter()
    doc: dict[str, Any] = {"seeds": seeds, "scenarios": {}}
    head = f"{'scenario':22s} {'variant':30s} {'rms mean':>9s} {'rms max':>8s} {'fat rms':>8s} {'sat d':>6s} {'d peak':>7s} {'d pk>30':>7s}"
    print(head)
    ok = True
    for name in SCENARIOS:
        runs: dict[str, list[SimulationResult]] = {}
        rows = {}
        for label, plant, with_mismatch in VARIANTS:
            if with_mismatch and not name.startswith("allocation"):
                continue
            cfg = _config(name, plant, with_mismatch)
            results = run_seeds(cfg, seeds)
            row = _row(summarise(name, cfg, results), results)
            rows[label] = row
            runs[label] = results
            print(
                f"{name:22s} {label:30s} {row['tracking_rms_kg_mean']:9.4f} {row['tracking_rms_kg_max']:8.4f} "
                f"{row['fat_estimate_rms_kg_mean']:8.3f} {row['saturated_days_mean']:6.1f} "
                f"{row['delta_peak_mean']:7.2f} {row['delta_peak_after_day_30_mean']:7.2f}",
                flush=True,
            )
            if name.startswith("allocation") and label == "hall plant + mismatch state":
                ok = ok and row["tracking_rms_kg_max"] <= 0.3
        doc["scenarios"][name] = rows
        if not args.no_plots:
            _plot(name, runs)
    doc["other_persons"] = {}
    for person in OTHER_PERSONS:
        who = f"{person.sex} {person.age:.0f} y {person.height_m} m"
        for name in ("allocation-fl", "allocation-smc"):
            for with_mismatch in (False, True):
                label = f"hall, {who}" + (" + mismatch state" if with_mismatch else "")
                cfg = replace(_config(name, "hall", with_mismatch), hall_subject=person)
                results = run_seeds(cfg, seeds)
                row = _row(summarise(name, cfg, results), results)
                doc["other_persons"][f"{name} {label}"] = row
                print(
                    f"{name:22s} {label:30s} {row['tracking_rms_kg_mean']:9.4f} {row['tracking_rms_kg_max']:8.4f} "
                    f"{row['fat_estimate_rms_kg_mean']:8.3f} {row['saturated_days_mean']:6.1f} "
                    f"{row['delta_peak_mean']:7.2f} {row['delta_peak_after_day_30_mean']:7.2f}",
                    flush=True,
                )
                if with_mismatch:
                    ok = ok and row["tracking_rms_kg_max"] <= 0.3
    out = ROOT / "bench" / "results" / "hall_plant.json"
    out.write_text(json.dumps(doc, indent=2) + "\n")
    print(
        f"{'PASS' if ok else 'FAIL'}: allocation on the Hall plant with the mismatch state, "
        f"worst seed tracking rms <= 0.3 kg; {time.perf_counter() - t0:.0f} s -> {out.relative_to(ROOT)}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
