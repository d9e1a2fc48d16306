"""The relay's UART against arbitrary bytes: it never stalls, ACKs every good frame, acts once."""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

from hypothesis import given
from hypothesis import strategies as st

from snapd.sim.timing import SimClock
from snapd.sim.uart import RelayUart
from snapd.wire import frames
from snapd.wire import messages as m


class InstantClock:
    """Enough of SimClock for feeding the UART: callbacks run at once."""

    time_scale = 1.0

    def now(self) -> float:
        return 0.0

    def call_at(self, t: float, callback: Callable[..., object], *args: object) -> None:
        del t
        callback(*args)


def instant_clock() -> SimClock:
    """The stand-in, typed as the clock it stands in for (it has the two methods RelayUart uses)."""
    return cast(SimClock, InstantClock())


class NullPort:
    async def write(self, data: bytes) -> None:
        del data


def host_frame(seq: int, nonce: int) -> bytes:
    packet = m.to_packet(m.Discover(nonce=nonce, backoff_ms=0), dest=frames.BROADCAST, src=0)
    return frames.encode_frame(frames.HostFrame(seq=seq, packet=packet))


@given(
    st.lists(
        st.one_of(
            st.tuples(st.just("frame"), st.integers(0, 255), st.integers(0, 0xFFFF)),
            st.tuples(st.just("junk"), st.binary(max_size=40), st.just(0)),
        ),
        max_size=30,
    ),
    st.integers(1, 7),
)
def test_good_frames_are_acked_and_acted_on_once_whatever_surrounds_them(
    parts: list[tuple[str, object, int]], chunk: int
) -> None:
    delivered: list[frames.AmPacket] = []
    uart = RelayUart(instant_clock(), 57600, delivered.append)
    uart.attach(NullPort())
    stream = bytearray()
    sent: list[bytes] = []
    for kind, a, b in parts:
        if kind == "frame":
            assert isinstance(a, int)
            wire = host_frame(a, b)
            sent.append(wire)
            stream += wire
        else:
            assert isinstance(a, bytes)
            # Junk without sync bytes, closed by one: it can only ever spoil itself.
            stream += a.replace(b"\x7e", b"") + b"\x7e"
    for k in range(0, len(stream), chunk):
        uart.feed(bytes(stream[k : k + chunk]))
    counters = uart.counters()
    assert counters.get("acks_sent", 0) == len(sent)
    # A frame identical to the one just before it is a repeat: ACKed, not acted on.
    distinct = sum(1 for k, w in enumerate(sent) if k == 0 or w != sent[k - 1])
    assert len(delivered) == distinct
    assert counters.get("repeats", 0) == len(sent) - distinct


def _accepted_at_once(uart: RelayUart, packet: frames.AmPacket, tries: int) -> int:
    before = uart.counts["dropped_queue_full"]
    for _ in range(tries):
        uart.send(packet, at=0.0)
    return tries - (uart.counts["dropped_queue_full"] - before)


async def test_a_replugged_line_takes_as_many_frames_as_a_fresh_one() -> None:
    packet = m.to_packet(m.Discover(nonce=1, backoff_ms=0), dest=frames.BROADCAST, src=1)
    fresh = RelayUart(instant_clock(), 57600, lambda _: None, queue_limit=4)
    fresh.attach(NullPort())
    expected = _accepted_at_once(fresh, packet, 10)
    uart = RelayUart(instant_clock(), 57600, lambda _: None, queue_limit=4)
    uart.attach(NullPort())
    _accepted_at_once(uart, packet, 10)  # a full queue, lost with the cable
    uart.detach()
    uart.attach(NullPort())
    assert _accepted_at_once(uart, packet, 10) == expected
