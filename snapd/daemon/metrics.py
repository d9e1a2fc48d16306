"""The daemon's /metrics: a prometheus_client collector over the counters its parts keep.

Nothing is counted twice: the link, the relay client, the round engine, the scheduler, the
estimator worker and the event hub keep their own totals, and ``DaemonCollector.collect``
turns them into metric families at each scrape. Names follow Prometheus' conventions (the
``snapd_`` prefix, the base unit last, ``_total`` on counters only, one metric per thing with
labels for its kinds); the HTTP layer adds its own (``snapd.http.metrics``) and the
exposition is the library's. docs/metrics.md lists them all.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass

from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    InfoMetricFamily,
    Metric,
)

from snapd import __version__
from snapd.daemon.events import EventHub
from snapd.daemon.scheduler import RoundScheduler
from snapd.daemon.worker import Timing, Tracker
from snapd.rounds import Rotation
from snapd.wire import LinkState, RelayClient, SerialForwarder, SerialLink

PREFIX = "snapd_"


@dataclass(frozen=True, slots=True)
class CounterSpec:
    """How one of a part's counters is exposed: the metric's name (without the prefix and
    ``_total``), its HELP text, and a label value when several counters share one metric."""

    name: str
    help: str
    label: tuple[str, str] | None = None


_LINK_DROP = "Frames from the relay dropped undecoded, by reason (docs/protocol.md section 1)."
_LINK_ERRORS = "Errors caught inside the serial link (a bug, or a failing capture file), by where."

LINK_COUNTERS: Mapping[str, CounterSpec] = {
    "frames_in": CounterSpec("link_frames_received", "Frames decoded from the relay (ACKs included)."),
    "frames_out": CounterSpec("link_frames_sent", "Frames written to the relay (resends included)."),
    "bytes_in": CounterSpec("link_received_bytes", "Bytes read from the relay's port."),
    "bytes_out": CounterSpec("link_sent_bytes", "Bytes written to the relay's port."),
    "bytes_dropped": CounterSpec(
        "link_dropped_bytes", "Bytes read from the relay that belonged to no frame."
    ),
    "resyncs": CounterSpec("link_resyncs", "Times the decoder skipped bytes to find the start of a frame."),
    "acks": CounterSpec("link_acks", "Host frames the relay acknowledged."),
    "stale_acks": CounterSpec(
        "link_stale_acks", "ACKs for no frame awaiting one (the second ACK of a resend)."
    ),
    "retries": CounterSpec("link_resends", "Host frames written again for want of an ACK."),
    "send_failures": CounterSpec("link_send_failures", "Host frames never acknowledged after every resend."),
    "unexpected_host_frames": CounterSpec(
        "link_unexpected_host_frames", "Host-to-relay frames that came back from the relay (ignored)."
    ),
    "opens": CounterSpec("link_opens", "Times the port was opened."),
    "open_failures": CounterSpec(
        "link_open_failures", "Failed attempts to open the port (retried with backoff)."
    ),
    "reconnects": CounterSpec("link_reconnects", "Times the port was opened again after the link went down."),
    "link_downs": CounterSpec("link_downs", "Times the link went down (read or write error, end of stream)."),
    **{
        reason: CounterSpec("link_frames_dropped", _LINK_DROP, ("reason", reason))
        for reason in (
            "bad_crc",
            "too_short",
            "too_long",
            "unknown_protocol",
            "unknown_dispatch",
            "length_mismatch",
            "malformed",
        )
    },
    "callback_errors": CounterSpec("link_errors", _LINK_ERRORS, ("where", "subscriber")),
    "supervisor_errors": CounterSpec("link_errors", _LINK_ERRORS, ("where", "supervisor")),
    "tap_errors": CounterSpec("link_errors", _LINK_ERRORS, ("where", "capture")),
    "observer_errors": CounterSpec("link_errors", _LINK_ERRORS, ("where", "decoder_observer")),
}

_IGNORED = "Packets from the relay that the relay client ignored, by reason (docs/protocol.md section 1)."

RELAY_COUNTERS: Mapping[str, CounterSpec] = {
    "foreign_group": CounterSpec("relay_packets_ignored", _IGNORED, ("reason", "foreign_group")),
    "unknown_am_type": CounterSpec("relay_packets_ignored", _IGNORED, ("reason", "unknown_am_type")),
    "bad_payload": CounterSpec("relay_packets_ignored", _IGNORED, ("reason", "bad_payload")),
    "unmatched": CounterSpec("relay_packets_ignored", _IGNORED, ("reason", "unmatched")),
    "answers": CounterSpec("relay_answers", "Answers matched to a command waiting for them."),
    "unsolicited": CounterSpec(
        "relay_unsolicited_packets",
        "Reports and announcements that arrived with no command waiting for them.",
    ),
    "answer_timeouts": CounterSpec("relay_answer_timeouts", "Commands whose answer did not come in time."),
    "subscriber_errors": CounterSpec(
        "relay_subscriber_errors", "Errors raised by a subscriber to the relay's messages (a bug)."
    ),
    "passive_on_up_failures": CounterSpec(
        "relay_passive_on_up_failures", "SET_PASSIVE(0) broadcasts after a link-up that could not be written."
    ),
}

ROUND_COUNTERS: Mapping[str, CounterSpec | None] = {
    "rounds_started": CounterSpec("rounds_started", "Rounds whose sweeps began."),
    # How rounds end is the scheduler's snapd_rounds_ended_total{state} (after the batch solve).
    "rounds_swept": None,
    "rounds_stopped": None,
    "rounds_failed": None,
    "samples": CounterSpec("samples", "RSSI samples stored: exchanges never seen before, both directions."),
    "reports": CounterSpec("rssi_reports", "RSSI_REPORT messages received in rounds."),
    "reports_lost": CounterSpec(
        "rssi_reports_lost", "RSSI_REPORTs known lost (gaps in report_seq, ACTIVE_DONE totals)."
    ),
    "duplicate_exchanges": CounterSpec(
        "duplicate_exchanges", "Exchanges reported again (a resent report); stored once."
    ),
    "set_active_resends": CounterSpec("set_active_resends", "SET_ACTIVE commands sent again."),
    "busy_answers": CounterSpec("busy_answers", "SET_ACTIVE answered BUSY by a sensor still in a sweep."),
    "node_failures": CounterSpec("node_failures", "Sensors that did not complete their turn in a round."),
    "stray_messages": CounterSpec("stray_messages", "Messages of another round, or from no active sensor."),
    "link_waits": CounterSpec("link_waits", "Times a round waited for the link to come back."),
}


FORWARDER_COUNTERS: Mapping[str, CounterSpec | None] = {
    "clients_accepted": CounterSpec(
        "forwarder_clients_accepted", "SerialForwarder clients that connected (serial.sf_listen)."
    ),
    "handshake_failures": CounterSpec(
        "forwarder_handshake_failures",
        "Connections to the SerialForwarder that did not open with its version bytes.",
    ),
    "packets_to_clients": CounterSpec(
        "forwarder_packets_sent",
        "Packets from the relay passed to SerialForwarder clients (one per client).",
    ),
    "packets_dropped": CounterSpec(
        "forwarder_packets_dropped",
        "Packets a SerialForwarder client did not get because it read too slowly.",
    ),
    "packets_from_clients": CounterSpec(
        "forwarder_packets_received", "Packets SerialForwarder clients sent towards the relay."
    ),
    "bad_packets_from_clients": CounterSpec(
        "forwarder_bad_packets",
        "Packets from SerialForwarder clients that were not active messages (dropped).",
    ),
    "send_failures": CounterSpec(
        "forwarder_send_failures", "Packets from SerialForwarder clients the relay did not acknowledge."
    ),
}


def counter_families(counts: Mapping[str, int], specs: Mapping[str, CounterSpec | None]) -> list[Metric]:
    """One family per metric name in ``specs`` with the values of ``counts`` (keys it lacks: skipped)."""
    families: dict[str, CounterMetricFamily] = {}
    for key, spec in specs.items():
        if spec is None or key not in counts:
            continue
        family = families.get(spec.name)
        if family is None:
            labels = [spec.label[0]] if spec.label else []
            family = CounterMetricFamily(PREFIX + spec.name, spec.help, labels=labels)
            families[spec.name] = family
        family.add_metric([spec.label[1]] if spec.label else [], counts[key])
    return list(families.values())


def histogram(name: str, help_text: str, timing: Timing) -> HistogramMetricFamily:
    """A Timing as a Prometheus histogram (cumulative buckets, the last +Inf)."""
    buckets = [(repr(float(bound)), float(count)) for bound, count in timing.cumulative()]
    buckets.append(("+Inf", float(timing.count)))
    family = HistogramMetricFamily(PREFIX + name, help_text, unit="seconds")
    family.add_metric([], buckets, sum_value=timing.seconds)
    return family


def _gauge(name: str, help_text: str, value: float) -> GaugeMetricFamily:
    return GaugeMetricFamily(PREFIX + name, help_text, value=value)


def _counter(name: str, help_text: str, value: float) -> CounterMetricFamily:
    return CounterMetricFamily(PREFIX + name, help_text, value=value)


@dataclass(frozen=True, slots=True)
class DaemonParts:
    """The parts whose counters are exposed; None: not started (yet)."""

    hub: EventHub
    link: SerialLink | None
    relay: RelayClient | None
    rotation: Rotation | None
    scheduler: RoundScheduler | None
    tracker: Tracker | None
    forwarder: SerialForwarder | None = None


class DaemonCollector:
    """A prometheus_client collector: ``parts()`` gives the parts as they are at a scrape."""

    def __init__(self, parts: Callable[[], DaemonParts]) -> None:
        self._parts = parts

    def collect(self) -> Iterator[Metric]:
        p = self._parts()
        info = InfoMetricFamily(PREFIX + "build", "The snapd version running.")
        info.add_metric([], {"version": __version__})
        yield info
        yield from _hub_families(p.hub)
        if p.link is not None:
            yield _gauge(
                "link_up",
                "1 while the serial link to the relay is up, else 0.",
                1.0 if p.link.state is LinkState.UP else 0.0,
            )
            yield from counter_families(p.link.counters(), LINK_COUNTERS)
        if p.relay is not None:
            yield from counter_families(p.relay.counters(), RELAY_COUNTERS)
        if p.rotation is not None:
            yield from counter_families(p.rotation.counters, ROUND_COUNTERS)
            eligible = sum(1 for n in p.rotation.nodes.values() if n.eligible)
            yield _gauge("sensors", "Sensors discovered that take part in rounds.", eligible)
        if p.scheduler is not None:
            ended = CounterMetricFamily(
                PREFIX + "rounds_ended",
                "Rounds ended, by final state (complete, stopped, failed).",
                labels=["state"],
            )
            for state, count in sorted(p.scheduler.rounds_by_outcome.items()):
                ended.add_metric([state], count)
            yield ended
            yield _gauge(
                "round_running",
                "1 while a round runs, else 0.",
                1.0 if p.scheduler.current is not None else 0.0,
            )
        if p.forwarder is not None:
            yield _gauge("forwarder_clients", "SerialForwarder clients connected now.", p.forwarder.clients)
            yield from counter_families(p.forwarder.counters(), FORWARDER_COUNTERS)
        if p.tracker is not None:
            yield histogram(
                "estimator_solve_duration",
                "Time the batch solves took (one at the end of each round).",
                p.tracker.solve_timing,
            )
            yield histogram(
                "estimator_update_duration",
                "Time the streaming updates took (one per batch of new samples).",
                p.tracker.update_timing,
            )
            yield _counter(
                "estimator_failures", "Estimator updates or solves that failed (logged).", p.tracker.failures
            )
            yield _counter(
                "estimator_reports_batched",
                "Streamed reports that arrived while an update ran and went to the estimator together"
                " (positions computed once for them).",
                p.tracker.reports_batched,
            )
            yield _counter(
                "estimator_worker_restarts",
                "Times the estimator's worker process was started again.",
                p.tracker.worker_restarts,
            )


def _hub_families(hub: EventHub) -> Iterator[Metric]:
    yield _gauge("event_streams", "Open server-sent event streams (GET /api/v1/events).", hub.subscribers)
    yield _counter(
        "event_streams_lagged",
        "Event streams ended because their client fell too far behind (it resumes by reconnecting).",
        hub.lagged,
    )
    yield _counter(
        "event_streams_resumed", "Event streams that resumed after a client's last event id.", hub.resumed
    )
    yield _counter(
        "event_streams_reset",
        "Event streams that could not resume (a restart, or an id older than the replay buffer) and got a reset event.",
        hub.resets,
    )
