"""Model constants, subject baselines and their validation.

Symbols follow the paper; units are kg, kcal, days.

=========  ==========================================  ===============
symbol     meaning                                     unit
=========  ==========================================  ===============
F, L, ECF  fat, lean and extracellular-fluid mass       kg
EI         energy intake                                kcal/day
delta      physical-activity coefficient, PA = delta*BM kcal/kg/day
rho_F      energy density of fat                        kcal/kg
rho_L      energy density of lean mass                  kcal/kg
kk         Forbes constant                              kg
rho_w      density of water                             kg/l
Na         sodium concentration term                    kg/l
zeta_Na    ECF sodium relaxation coefficient            kg/day/l
zeta_ci    ECF carbohydrate coefficient                 kg/day
beta       thermic effect of food (share of EI)         1
gamma_L/F  maintenance cost of lean/fat                 kcal/kg/day
eta_L/F    synthesis cost of lean/fat                   kcal/kg
=========  ==========================================  ===============
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import IntEnum

from app.core.errors import ParameterError


class Compartment(IntEnum):
    """Index of each compartment in a state vector x = [F, L, ECF]."""

    F = 0
    L = 1
    ECF = 2


def _check_finite(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        is_number = isinstance(value, float | int) and not isinstance(value, bool)
        if is_number and not math.isfinite(value):
            raise ParameterError(f.name, f"must be finite, got {value!r}")


def _check_positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ParameterError(name, f"must be > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class ModelParameters:
    """The paper's physiological constants (defaults are the paper's values)."""

    rho_F: float = 9400.0
    rho_L: float = 1800.0
    kk: float = 10.4
    rho_w: float = 1.0
    Na: float = 3.22
    zeta_Na: float = 3.0
    zeta_ci: float = 4.0
    beta: float = 0.24
    gamma_L: float = 22.0
    gamma_F: float = 3.2
    eta_L: float = 230.0
    eta_F: float = 180.0

    def __post_init__(self) -> None:
        _check_finite(self)
        _check_positive(self, "rho_F", "rho_L", "kk", "rho_w", "Na", "zeta_Na")
        if not 0.0 <= self.beta < 1.0:
            raise ParameterError("beta", f"must be in [0, 1), got {self.beta!r}")
        for name in ("zeta_ci", "gamma_L", "gamma_F", "eta_L", "eta_F"):
            if getattr(self, name) < 0:
                raise ParameterError(name, f"must be >= 0, got {getattr(self, name)!r}")

    @property
    def c(self) -> float:
        """Forbes constant c = kk * rho_L / rho_F (kg), about 1.99 kg with the paper's numbers."""
        return self.kk * self.rho_L / self.rho_F

    @property
    def ecf_rate(self) -> float:
        """ECF relaxation rate rho_w * zeta_Na / Na (1/day)."""
        return self.rho_w * self.zeta_Na / self.Na


@dataclass(frozen=True, slots=True)
class Baseline:
    """A subject at steady state on day 0.

    Parameters
    ----------
    F, L, ECF : float
        Fat, lean and extracellular-fluid mass (kg) at baseline.
    EI : float
        Baseline energy intake EI_bar (kcal/day), also the reference intake of the allocator.
    delta : float
        Baseline activity coefficient delta_bar (kcal/kg/day).
    """

    F: float
    L: float
    ECF: float
    EI: float
    delta: float = 0.0

    def __post_init__(self) -> None:
        _check_finite(self)
        _check_positive(self, "F", "L", "ECF", "EI")
        if self.delta < 0:
            raise ParameterError("delta", f"must be >= 0, got {self.delta!r}")

    @property
    def weight(self) -> float:
        """Body mass BM = F + L + ECF (kg)."""
        return self.F + self.L + self.ECF

    @classmethod
    def from_weight(
        cls,
        weight: float,
        F: float,
        EI: float,
        delta: float = 0.0,
        L: float | None = None,
        ECF: float | None = None,
        tolerance_kg: float = 0.5,
    ) -> Baseline:
        """Build a baseline from a weighed subject, deriving missing compartments.

        Missing ECF is taken as the paper's ECF/(L+ECF) ratio of 25/70 of the fat-free mass;
        missing lean is the remainder. Given compartments must add up to ``weight`` within
        ``tolerance_kg``.
        """
        if not weight > F:
            raise ParameterError("fat_mass_kg", f"must be below the weight {weight!r}, got {F!r}")
        ffm = weight - F
        if L is None and ECF is None:
            ECF = ffm * 25.0 / 70.0
            L = ffm - ECF
        elif L is None:
            assert ECF is not None
            L = ffm - ECF
        elif ECF is None:
            ECF = ffm - L
        total = F + L + ECF
        if abs(total - weight) > tolerance_kg:
            raise ParameterError(
                "lean_mass_kg",
                f"fat + lean + ECF = {total:.3f} kg differs from the weight {weight:.3f} kg "
                f"by more than {tolerance_kg} kg",
            )
        return cls(F=F, L=L, ECF=ECF, EI=EI, delta=delta)


@dataclass(frozen=True, slots=True)
class ObserverGains:
    """Soft-switching observer gains (the paper's values as defaults).

    G1 corrects [F, L, ECF] from the weight residual (per day); G2 is the diagonal of the
    composition-measurement gain; k_q (days) is the decay of the switching weight q.
    """

    G1: tuple[float, float, float] = (1.9, 1.2, -0.3)
    G2: tuple[float, float, float] = (0.8, 1.0, -0.2)
    k_q: float = 5.0
    substeps: int = 10

    def __post_init__(self) -> None:
        for name in ("G1", "G2"):
            value = getattr(self, name)
            if len(value) != 3 or not all(math.isfinite(v) for v in value):
                raise ParameterError(name, f"must be three finite numbers, got {value!r}")
        if not (math.isfinite(self.k_q) and self.k_q > 0):
            raise ParameterError("k_q", f"must be > 0, got {self.k_q!r}")
        if self.substeps < 1:
            raise ParameterError("substeps", f"must be >= 1, got {self.substeps!r}")
