"""Parity of the Hall adult model with the bw package's frozen trajectories.

    python bench/hall_parity.py

Prints, per trajectory and integration scheme, the largest |difference| along the run in body
weight, fat and lean (kg), and writes ``bench/results/hall_parity.json``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from app.core import hall  # noqa: E402
from app.core.hall import HallState  # noqa: E402

DATA = ROOT / "tests" / "core" / "data" / "hall_parity"


def main() -> int:
    cases = json.loads((DATA / "cases.json").read_text())
    rows = []
    print(
        f"{'trajectory':28s} {'scheme':7s} {'weight':>10s} {'fat':>10s} {'lean':>10s}  (max |diff|, kg)"
    )
    for name in sorted(cases):
        ref = json.loads((DATA / f"{name}.json").read_text())
        days = len(ref["Time"]) - 1
        for i, subject in enumerate(cases[name]["subjects"]):
            model = hall.HallModel(baseline=hall.HallBaseline.build(**subject))
            ei = model.baseline.EI + cases[name]["energy_intake_change"]
            label = name if len(cases[name]["subjects"]) == 1 else f"{name}[{i}]"
            for scheme in ("staged", "rk4"):
                tr = hall.simulate(model, days, energy_intake=ei, scheme=scheme)  # type: ignore[arg-type]
                row = {
                    "trajectory": label,
                    "scheme": scheme,
                    "days": days,
                    "weight_kg": float(np.max(np.abs(tr.weight - ref["Body_Weight"][i]))),
                    "fat_kg": float(np.max(np.abs(tr[HallState.F] - ref["Fat_Mass"][i]))),
                    "lean_kg": float(np.max(np.abs(tr[HallState.L] - ref["Lean_Mass"][i]))),
                }
                rows.append(row)
                print(
                    f"{label:28s} {scheme:7s} {row['weight_kg']:10.2e} {row['fat_kg']:10.2e} {row['lean_kg']:10.2e}"
                )
    out = ROOT / "bench" / "results" / "hall_parity.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(
            {"source": "INSP-RH/bw 4e8b1f38 tests/parity/reference_values", "rows": rows}, indent=2
        )
        + "\n"
    )
    worst = max(r["weight_kg"] for r in rows)
    print(f"worst weight difference {worst:.2e} kg -> {out.relative_to(ROOT)}")
    return 0 if worst <= 0.01 else 1


if __name__ == "__main__":
    raise SystemExit(main())
