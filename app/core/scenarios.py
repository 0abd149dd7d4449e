"""The paper's named closed-loop scenarios and the many-seed runner behind ``bodycomp simulate``."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from app.core.allocation import Allocator
from app.core.control import DeltaBounds, SwitchingGains
from app.core.simulation import ScenarioConfig, SimulationResult, metrics, run


@dataclass(frozen=True, slots=True)
class Scenario:
    """A named scenario: its configuration and a one-line description."""

    name: str
    description: str
    config: ScenarioConfig

    def with_horizon(self, horizon_days: int) -> ScenarioConfig:
        """The configuration with another horizon; the run lasts long enough to see it settle."""
        return replace(
            self.config,
            horizon_days=horizon_days,
            duration_days=_duration(self.config.controller, horizon_days),
        )


def _duration(controller: str, horizon: int) -> int:
    # Tracking runs go 100 days past the target date; set-point regulation runs 1000 days.
    return max(horizon + 300, 1000) if controller == "switching" else horizon + 100


_FAT = {"output": "fat_mass", "y0": 30.0, "s0": -0.02, "y1": 15.0}
_ALLOC = {"ei_bar": 3500.0, "delta_bounds": DeltaBounds(0.0, 30.0)}

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("tdc-body-mass", "TDC of body mass 100 -> 70 kg (measured weight)",
                 ScenarioConfig(controller="tdc")),
        Scenario("tdc-fat-mass", "observer-based TDC of fat mass 30 -> 15 kg",
                 ScenarioConfig(controller="tdc", **_FAT)),  # type: ignore[arg-type]
        Scenario("switching-body-mass", "switching INC/PI regulation of body mass to 70 kg",
                 ScenarioConfig(controller="switching", duration_days=1000)),
        Scenario("switching-fat-mass", "switching INC/PI regulation of fat to 15 kg (k2 = 0.7)",
                 ScenarioConfig(controller="switching", duration_days=1000,
                                switching_gains=SwitchingGains(k2=0.7), **_FAT)),  # type: ignore[arg-type]
        Scenario("allocation-fl", "allocation of EI and delta, feedback linearisation",
                 ScenarioConfig(controller="allocation_fl", **_ALLOC)),  # type: ignore[arg-type]
        Scenario("allocation-smc", "allocation of EI and delta, sliding mode",
                 ScenarioConfig(controller="allocation_smc", **_ALLOC)),  # type: ignore[arg-type]
    )
}  # fmt: skip


def configure(
    name: str,
    horizon_days: int | None = None,
    disturbance: bool = True,
    delta_min: float | None = None,
    delta_max: float | None = None,
) -> ScenarioConfig:
    """The named scenario's configuration with the command line's overrides applied.

    Raises ``KeyError`` for an unknown name. Model-free scenarios run the paper's unbounded law
    unless a delta bound is given; allocation scenarios keep delta in [0, 30] unless overridden.
    """
    scenario = SCENARIOS[name]
    cfg = scenario.config if horizon_days is None else scenario.with_horizon(horizon_days)
    cfg = replace(cfg, disturbance=disturbance)
    if delta_min is not None or delta_max is not None:
        current = cfg.delta_bounds or DeltaBounds(0.0, 20.0)
        cfg = replace(
            cfg,
            delta_bounds=DeltaBounds(
                current.lower if delta_min is None else delta_min,
                current.upper if delta_max is None else delta_max,
            ),
        )
    return cfg


def run_seeds(
    cfg: ScenarioConfig,
    seeds: Sequence[int],
    progress: Callable[[int, int], None] | None = None,
) -> list[SimulationResult]:
    """Run ``cfg`` once per seed (seeded ``default_rng``), sharing one compiled allocator."""
    allocator = Allocator(cfg.allocation_weights) if cfg.allocation else None
    results = []
    for i, seed in enumerate(seeds):
        rng = np.random.default_rng(seed) if cfg.disturbance else None
        result = replace(run(cfg, rng, allocator), seed=seed)
        results.append(result)
        if progress is not None:
            progress(i + 1, len(seeds))
    return results


def summarise(
    name: str, cfg: ScenarioConfig, results: Sequence[SimulationResult]
) -> dict[str, object]:
    """The ``metrics.json`` document: per-seed figures and their mean and max over seeds."""
    per_seed = [metrics(r) for r in results]
    # The paper's documents stay as they were; a Hall-plant run says so.
    plant = {} if cfg.plant == "paper" else {"plant": cfg.plant}
    return {
        "scenario": name,
        **plant,
        "horizon_days": cfg.horizon_days,
        "duration_days": cfg.duration_days,
        "disturbance": cfg.disturbance,
        "delta_bounds": None
        if cfg.delta_bounds is None
        else [cfg.delta_bounds.lower, cfg.delta_bounds.upper],
        "seeds": [r.seed for r in results],
        "per_seed": per_seed,
        "aggregate": _aggregate(per_seed),
    }


def _aggregate(per_seed: Sequence[dict[str, object]]) -> dict[str, object]:
    def walk(items: list[object]) -> object:
        first = items[0]
        if isinstance(first, dict):
            return {k: walk([it[k] for it in items]) for k in first if k != "seed"}  # type: ignore[index]
        values = np.asarray(items, dtype=np.float64)
        return {"mean": float(np.mean(values)), "max": float(np.max(values))}

    agg = walk(list(per_seed))
    assert isinstance(agg, dict)
    return agg
