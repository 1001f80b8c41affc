"""How heavy one Hypothesis example is; the profile (tests/conftest.py) decides how many run.

``@heavy`` for a test whose examples each run a bench, a plant integration or a compiled
call chain: a fifth of the profile's examples (at least 5), no deadline, no too-slow
health check.  Everything else takes the profile as it is.
"""

from __future__ import annotations

from hypothesis import HealthCheck, settings


def _scaled(fraction: float) -> int:
    return max(5, int(settings.default.max_examples * fraction))


heavy = settings(
    max_examples=_scaled(0.2), deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
"""One example costs a bench run or more."""

light = settings(deadline=None)
"""The profile's count; no deadline (a loaded machine must not fail a test on time)."""
