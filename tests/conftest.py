"""Shared test settings: seeded, derandomized hypothesis; nothing else global."""

from __future__ import annotations

from hypothesis import HealthCheck, settings

settings.register_profile(
    "snapd",
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    max_examples=200,
)
settings.load_profile("snapd")
