"""The daemon's /metrics samples: link and frame counters, rounds, estimator timings.

Only reads counters that the parts keep; the HTTP layer renders them (Prometheus text format).
"""

from __future__ import annotations

from snapd.daemon.events import EventHub
from snapd.daemon.scheduler import RoundScheduler
from snapd.daemon.worker import Tracker
from snapd.domain import Metric
from snapd.rounds import Rotation
from snapd.wire import LinkState, RelayClient, SerialLink

# Counters of the link and relay whose names already say what they count.
_LINK_HELP = "serial link counter (snapd.wire.link.SerialLink.counters)"
_RELAY_HELP = "relay client counter (snapd.wire.relay.RelayClient.counters)"
_ROTATION_HELP = "round engine counter (snapd.rounds.engine.Rotation.counters)"


def collect_metrics(
    *,
    hub: EventHub,
    uptime_s: float,
    link: SerialLink | None,
    relay: RelayClient | None,
    rotation: Rotation | None,
    scheduler: RoundScheduler | None,
    tracker: Tracker | None,
) -> list[Metric]:
    """Every metric of the parts given (None: not started), named without the ``snapd_`` prefix."""
    out: list[Metric] = [
        Metric("up", 1.0, help="1 while the daemon answers"),
        Metric("uptime_seconds", uptime_s, help="seconds since start"),
        Metric(
            "events_dropped_total",
            float(hub.dropped),
            "counter",
            "SSE events a slow client's stream did not get (the stream is ended; it resumes on reconnect)",
        ),
        Metric("event_streams_lagged_total", float(hub.lagged), "counter", "SSE streams ended for lagging"),
        Metric(
            "event_streams_resumed_total", float(hub.resumed), "counter", "SSE streams resumed from an id"
        ),
        Metric(
            "event_streams_reset_total",
            float(hub.resets),
            "counter",
            "SSE streams that could not resume (restart, id older than the replay buffer): sent a reset",
        ),
        Metric("event_subscribers", float(hub.subscribers), help="open SSE streams"),
    ]
    if link is not None:
        out.append(
            Metric("link_up", 1.0 if link.state is LinkState.UP else 0.0, help="1 while the link is up")
        )
        out += [
            Metric(f"link_{k}_total", float(v), "counter", _LINK_HELP) for k, v in link.counters().items()
        ]
    if relay is not None:
        link_keys = set(link.counters()) if link is not None else set()
        out += [
            Metric(f"relay_{k}_total", float(v), "counter", _RELAY_HELP)
            for k, v in relay.counters().items()
            if k not in link_keys
        ]
    if rotation is not None:
        out += [
            Metric(f"{k}_total", float(v), "counter", _ROTATION_HELP) for k, v in rotation.counters.items()
        ]
        eligible = sum(1 for n in rotation.nodes.values() if n.eligible)
        out.append(Metric("sensors", float(eligible), help="sensors that take part in rounds"))
    if scheduler is not None:
        for state, count in scheduler.rounds_by_outcome.items():
            out.append(
                Metric(
                    "rounds_ended_total", float(count), "counter", "rounds ended, by state", {"state": state}
                )
            )
        out.append(
            Metric(
                "round_running", 1.0 if scheduler.current is not None else 0.0, help="1 while a round runs"
            )
        )
    if tracker is not None:
        for name, timing in (("solve", tracker.solve_timing), ("update", tracker.update_timing)):
            out.append(
                Metric(
                    f"estimator_{name}_seconds_sum", timing.seconds, "counter", f"time in estimator {name}s"
                )
            )
            out.append(
                Metric(
                    f"estimator_{name}_seconds_count", float(timing.count), "counter", f"estimator {name}s"
                )
            )
        out.append(
            Metric("estimator_failures_total", float(tracker.failures), "counter", "solves that failed")
        )
    return out
