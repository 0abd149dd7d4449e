"""Figures of closed-loop runs (matplotlib, headless). Outside the core: plotting is not maths."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from app.core.simulation import SimulationResult

_NAMES = ("fat", "lean", "ECF")


def write_figures(name: str, results: Sequence[SimulationResult], out_dir: Path) -> list[Path]:
    """Write output.png, composition.png, observer.png and inputs.png; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    days = np.arange(len(results[0].reference))
    unit = "body mass" if results[0].config.output == "body_mass" else "fat mass"
    paths = []

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for r in results:
        ax1.plot(days, r.output, color="tab:blue", alpha=0.3, lw=0.8)
        ax2.plot(days, r.error, color="tab:red", alpha=0.3, lw=0.8)
    ax1.plot(days, results[0].reference, "k--", lw=1.2, label="reference")
    ax1.set_ylabel(f"{unit} (kg)")
    ax1.legend()
    ax2.set_ylabel("true - reference (kg)")
    ax2.set_xlabel("day")
    ax1.set_title(f"{name}: output and tracking error ({len(results)} seeds)")
    paths.append(_save(fig, out_dir / "output.png"))

    r0 = results[0]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, (label, color) in enumerate(
        zip(_NAMES, ("tab:orange", "tab:green", "tab:blue"), strict=True)
    ):
        ax.plot(days, r0.x[:, i], color=color, label=f"{label} (true)")
        ax.plot(days, r0.x_hat[:, i], color=color, ls="--", label=f"{label} (estimated)")
    ax.set_xlabel("day")
    ax.set_ylabel("mass (kg)")
    ax.set_title(f"{name}: compartments, seed {r0.seed}")
    ax.legend(ncol=3, fontsize=8)
    paths.append(_save(fig, out_dir / "composition.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    for i, label in enumerate(_NAMES):
        ax.plot(days, r0.x_hat[:, i] - r0.x[:, i], label=label)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("day")
    ax.set_ylabel("estimate - true (kg)")
    ax.set_title(f"{name}: observer error, seed {r0.seed}")
    ax.legend()
    paths.append(_save(fig, out_dir / "observer.png"))

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    delta = np.array([r.delta for r in results])
    ei = np.array([r.energy_intake for r in results])
    ax1.plot(days, delta.T, color="tab:purple", alpha=0.25, lw=0.8)
    ax1.plot(days, delta.mean(axis=0), color="k", lw=1.2, label="mean over seeds")
    ax1.set_ylabel("delta (kcal/kg/day)")
    ax1.legend()
    ax2.plot(days, ei.T, color="tab:brown", alpha=0.25, lw=0.8)
    ax2.set_ylabel("energy intake (kcal/day)")
    ax2.set_xlabel("day")
    ax1.set_title(f"{name}: commanded inputs")
    paths.append(_save(fig, out_dir / "inputs.png"))
    return paths


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
