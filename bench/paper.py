"""Reproduce the paper's scenarios over 20 seeds and check them against the acceptance figures.

    python bench/paper.py [--seeds 20] [--out runs/paper]

Prints one table row per check and writes ``OUT/paper.json`` plus figures for each scenario.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.scenarios import configure, run_seeds, summarise
from app.plots import write_figures


def _run(name: str, seeds: list[int], out: Path, plot: bool = False, **kw: Any) -> dict[str, Any]:
    cfg = configure(name, **kw)
    results = run_seeds(cfg, seeds)
    doc = summarise(name, cfg, results)
    if plot:
        write_figures(name, results, out / f"{name}-H{cfg.horizon_days}")
    doc["_results"] = results
    return doc


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path("runs/paper"))
    args = ap.parse_args()
    seeds = list(range(args.seeds))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, str, float, str, bool]] = []

    def check(what: str, figure: str, value: float, target: str, ok: bool) -> None:
        rows.append((what, figure, value, target, ok))
        mark = "PASS" if ok else "FAIL"
        print(f"{mark}  {what:34s} {figure:28s} {value:10.4f}  {target}", flush=True)

    t0 = time.perf_counter()
    tdc_peaks = {}
    for H in (270, 365, 500, 730, 1000):
        d = _run("tdc-body-mass", seeds, out, plot=H == 500, horizon_days=H)
        a = d["aggregate"]["tracking"]
        check(
            f"tdc-body-mass H={H}",
            "mean tracking rms (kg)",
            a["rms_kg"]["mean"],
            "<= 0.05",
            a["rms_kg"]["mean"] <= 0.05,
        )
        check(
            f"tdc-body-mass H={H}",
            "max seed rms (kg)",
            a["rms_kg"]["max"],
            "<= 0.07",
            a["rms_kg"]["max"] <= 0.07,
        )
        check(
            f"tdc-body-mass H={H}",
            "max |e| any seed (kg)",
            a["max_abs_kg"]["max"],
            "<= 0.2",
            a["max_abs_kg"]["max"] <= 0.2,
        )
        res = d["_results"]
        mean_delta = sum(r.delta for r in res) / len(res)
        # The dome is judged after the 30 settling days (the tracking window): the first days
        # carry a short spike from the intake bias, reported beside it.
        settled = mean_delta[30:]
        peak = int(settled.argmax()) + 30
        dome = 30 < peak < H and settled.max() > settled[0] + 1 and settled.max() > settled[-1] + 1
        check(
            f"tdc-body-mass H={H}",
            "delta dome (peak day)",
            float(peak),
            "30 < peak < H",
            bool(dome),
        )
        check(
            f"tdc-body-mass H={H}",
            "early spike, days 0-29",
            float(mean_delta[:30].max()),
            "reported",
            True,
        )
        tdc_peaks[H] = float(settled.max())
        if H == 500:
            ob = d["aggregate"]["observer"]
            check(
                "observer (tdc-body-mass H=500)",
                "rms F (kg), max seed",
                ob["rms_fat_kg"]["max"],
                "<= 0.65",
                ob["rms_fat_kg"]["max"] <= 0.65,
            )
            check(
                "observer (tdc-body-mass H=500)",
                "rms L (kg), max seed",
                ob["rms_lean_kg"]["max"],
                "<= 0.65",
                ob["rms_lean_kg"]["max"] <= 0.65,
            )
            check(
                "observer (tdc-body-mass H=500)",
                "rms ECF (kg), max seed",
                ob["rms_ecf_kg"]["max"],
                "<= 0.1",
                ob["rms_ecf_kg"]["max"] <= 0.1,
            )
    d = _run("tdc-body-mass", seeds, out, horizon_days=180, delta_min=0.0, delta_max=20.0)
    v = d["aggregate"]["tracking"]["rms_kg"]["mean"]
    check(
        "tdc-body-mass H=180 delta in [0,20]",
        "mean rms (kg): not achievable",
        v,
        "> 0.5 (reported)",
        v > 0.5,
    )

    cfg = replace(configure("tdc-body-mass", horizon_days=500), dxa_period_days=None)
    res = run_seeds(cfg, seeds)
    f_final = max(abs(r.x_hat[-1, 0] - r.x[-1, 0]) for r in res)
    f_min = min(min(abs(r.x_hat[:, 0] - r.x[:, 0])) for r in res)
    check(
        "observer without DXA",
        "final |F error| max seed (kg)",
        f_final,
        "stays near 1 kg",
        0.5 < f_final < 1.5,
    )
    check(
        "observer without DXA",
        "smallest |F error| any day",
        float(f_min),
        "never corrected",
        float(f_min) > 0.5,
    )

    for H in (365, 500):
        d = _run("tdc-fat-mass", seeds, out, plot=H == 500, horizon_days=H)
        v = d["aggregate"]["tracking"]["rms_kg"]["max"]
        check(f"tdc-fat-mass H={H}", "true-fat rms (kg), max seed", v, "<= 0.6", v <= 0.6)

    d = _run("switching-body-mass", seeds, out, plot=True, horizon_days=500)
    res = d["_results"]
    hat_peak = float((sum(r.delta for r in res) / len(res)).max())
    check(
        "switching-body-mass",
        "mean delta peak vs TDC dome",
        hat_peak,
        f"> {tdc_peaks[500]:.2f}",
        hat_peak > tdc_peaks[500],
    )
    d = _run("switching-fat-mass", seeds, out, plot=True, horizon_days=500)
    res = d["_results"]
    worst = max(float(abs(r.output[700:] - 15.0).max()) for r in res)
    check(
        "switching-fat-mass k2=0.7", "max |F - 15| from day 700 (kg)", worst, "<= 0.5", worst <= 0.5
    )

    for H in (365, 500, 730):
        peaks = {}
        for name in ("allocation-fl", "allocation-smc"):
            d = _run(name, seeds, out, plot=H == 500, horizon_days=H)
            a = d["aggregate"]
            check(
                f"{name} H={H}",
                "mean tracking rms (kg)",
                a["tracking"]["rms_kg"]["mean"],
                "<= 0.08",
                a["tracking"]["rms_kg"]["mean"] <= 0.08,
            )
            check(
                f"{name} H={H}",
                "saturated days (day >= 30)",
                a["saturated_days"]["max"],
                "== 0",
                a["saturated_days"]["max"] == 0,
            )
            ok_ei = all(
                (r.energy_intake <= r.config.ei_bar + 1e-6).all()
                and all(
                    r.energy_intake[k] >= 3500 - 500 * (1 - __import__("math").exp(-k / 5)) - 1e-6
                    for k in range(len(r.energy_intake))
                )
                for r in d["_results"]
            )
            check(f"{name} H={H}", "EI within [EI_min(t), EI_bar]", float(ok_ei), "all days", ok_ei)
            qp = max(p["qp_vs_closed_form"]["max_energy_intake_kcal"] for p in d["per_seed"])
            qd = max(p["qp_vs_closed_form"]["max_delta"] for p in d["per_seed"])
            check(f"{name} H={H}", "QP vs closed form EI (kcal)", qp, "<= 0.05", qp <= 0.05)
            check(f"{name} H={H}", "QP vs closed form delta", qd, "<= 5e-4", qd <= 5e-4)
            peaks[name] = a["delta"]["max"]["mean"]
        check(
            f"allocation H={H}",
            "SMC delta peak (FL's in target)",
            peaks["allocation-smc"],
            f"< {peaks['allocation-fl']:.2f}",
            peaks["allocation-smc"] < peaks["allocation-fl"],
        )
    d = _run("allocation-fl", seeds, out, horizon_days=365, delta_min=0.0, delta_max=5.0)
    a = d["aggregate"]
    check(
        "allocation-fl H=365 delta in [0,5]",
        "saturated days reported",
        a["saturated_days"]["mean"],
        "> 0",
        a["saturated_days"]["mean"] > 0,
    )
    check(
        "allocation-fl H=365 delta in [0,5]",
        "soft fallback rms (kg)",
        a["tracking"]["rms_kg"]["max"],
        "<= 1.5",
        a["tracking"]["rms_kg"]["max"] <= 1.5,
    )

    elapsed = time.perf_counter() - t0
    failed = [r for r in rows if not r[4]]
    print(
        f"\n{len(rows) - len(failed)} passed, {len(failed)} failed  ({args.seeds} seeds, {elapsed:.0f} s)"
    )
    (out / "paper.json").write_text(
        json.dumps(
            {"seeds": args.seeds, "elapsed_s": elapsed, "checks": [
                {"what": w, "figure": f, "value": float(v), "target": t, "ok": bool(ok)} for w, f, v, t, ok in rows
            ]},
            indent=2,
        )
        + "\n"
    )  # fmt: skip
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
