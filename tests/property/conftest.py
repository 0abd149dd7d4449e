"""Property-based tests (issue 21, item 6). Few examples by default, so the suite stays fast;
``HYPOTHESIS_PROFILE=ci`` runs more (``.ci/run``), ``HYPOTHESIS_PROFILE=thorough`` many more.

No example database is kept (the checkout stays clean) and there is no deadline: an example
makes real requests, whose time depends on the machine. A failing example is printed with
its reproduction blob.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

_COMMON = {
    "deadline": None,
    "database": None,
    "print_blob": True,
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
}
settings.register_profile("default", max_examples=10, **_COMMON)  # type: ignore[arg-type]
settings.register_profile("ci", max_examples=60, **_COMMON)  # type: ignore[arg-type]
settings.register_profile("thorough", max_examples=400, **_COMMON)  # type: ignore[arg-type]
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


def scaled(default: int) -> int:
    """An example count for a test that is cheaper (or dearer) than a typical one: ``default``
    under the default profile, in proportion under the others."""
    return max(1, default * settings.default.max_examples // 10)
