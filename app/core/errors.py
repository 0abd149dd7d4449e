"""Errors raised by the numerical core. They know nothing about HTTP; the web layer maps them."""


class CoreError(Exception):
    """Base class of every error the core raises on purpose."""


class ParameterError(CoreError, ValueError):
    """A parameter, baseline or input is out of its physical range. The message names the field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class ShapeError(CoreError, ValueError):
    """An array argument has the wrong shape; the message names the argument and both shapes."""


class PlanError(CoreError, ValueError):
    """A plan or reference trajectory is unsafe or ill-formed (non-monotone, too fast)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


class InfeasibleAllocation(CoreError):
    """The allocation QP has no solution within the bounds (only raised by the hard form)."""


class SolverFailure(CoreError):
    """The QP solver failed for a reason other than infeasibility."""


class OutOfPhysicalRange(CoreError):
    """A forecast would leave the physical ranges (a compartment at or below 0 kg, or a body
    mass above 400 kg) on ``day``: it stops there instead of reporting impossible bodies."""

    def __init__(self, day: int, message: str) -> None:
        super().__init__(f"day {day}: {message}")
        self.day = day
        self.message = message
