"""Round-engine settings for tests against a fake relay: short windows, no simulated sweep time."""

from __future__ import annotations

from snapd.rounds.engine import RotationSettings


def fast_rotation(*, max_retries: int) -> RotationSettings:
    """Windows and timeouts of tenths of a second: a fake relay answers at once."""
    return RotationSettings(
        discover_window_s=0.2,
        discover_backoff_ms=10,
        configure_window_s=0.1,
        ack_timeout_s=0.2,
        done_margin_s=0.3,
        sweep_time_scale=0.0,
        max_retries=max_retries,
        link_wait_s=1.0,
    )
