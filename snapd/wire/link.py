"""The serial link to the relay mote: stop-and-wait framing, ACKs, resends, supervision, counters.

``SerialLink`` owns one supervisor task. It opens the port, reads and decodes frames, hands every
mote packet to its subscribers, and completes the pending send when the relay's ACK arrives. When
the port fails (a read error, end of stream, a write error) it fails the pending send with
``LinkDown``, announces link-down, and reopens the port with capped exponential backoff until it
is back, then announces link-up. The wire rules are docs/protocol.md sections 1 and 2. Over a
TinyOS SerialForwarder (``sf@HOST:PORT``) the same link reads and writes the forwarder's packets
(``snapd.wire.sf``) instead of frames, and a send is not acknowledged: the forwarder does the
serial line's stop-and-wait.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import random
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal, TypeVar

from snapd.errors import SnapdError
from snapd.logs import TRACE
from snapd.wire import frames, sf
from snapd.wire.transport import DEFAULT_BAUD, Connection, Opener, PortBusy, open_serial, parse_serial_url

log = logging.getLogger(__name__)
_T = TypeVar("_T")

_DECODER_REASONS = (
    "bad_crc",
    "too_short",
    "too_long",
    "unknown_protocol",
    "unknown_dispatch",
    "length_mismatch",
    "malformed",
)
_COUNTERS = (
    "frames_in",
    "frames_out",
    "bytes_out",
    "acks",
    "stale_acks",
    "retries",
    "send_failures",
    "unexpected_host_frames",
    "opens",
    "open_failures",
    "reconnects",
    "link_downs",
    "callback_errors",
    "supervisor_errors",
    "tap_errors",
)
"""The link's own counters; counters() adds the decoder's (bytes in, resyncs, drops by reason)."""


class LinkState(enum.Enum):
    DOWN = "down"
    """Not connected: never opened, (re)connecting, or stopped. Sends fail at once."""
    UP = "up"
    """The port is open and being read; sends are written and their ACK awaited."""


@dataclass(frozen=True, slots=True)
class LinkEvent:
    """A change of link state and why it happened."""

    state: LinkState
    reason: str


class LinkError(SnapdError):
    """The link could not deliver a frame."""


class LinkDown(LinkError):
    """The link is down, or went down while a send was pending."""


class NotAcknowledged(LinkError):
    """The relay did not acknowledge a frame, however often it was resent."""


RETRY_LOG_EVERY_S = 60.0
"""While the port cannot be opened, at most one log line this often (the first at once)."""


class SerialLink:
    """Stop-and-wait link to the relay over one serial port, reconnecting by itself.

    ``opener`` is a serial URL (opened with ``transport.open_serial``) or a coroutine function
    returning a ``Connection``. Subscriber and state callbacks are plain functions run on the
    reader task: they must not block, and an exception in one is logged and counted, never raised.
    """

    def __init__(
        self,
        opener: Opener | str,
        *,
        mtu: int = frames.DEFAULT_MTU,
        ack_timeout_s: float = 0.25,
        max_retries: int = 3,
        reconnect_min_s: float = 0.1,
        reconnect_max_s: float = 10.0,
        write_timeout_s: float = 2.0,
        rng: random.Random | None = None,
        tap: Callable[[str, bytes], None] | None = None,
        baudrate: int = DEFAULT_BAUD,
        framing: Literal["hdlc", "sf"] = "hdlc",
        retry_log_every_s: float = RETRY_LOG_EVERY_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        """``baudrate`` applies to a URL that names none (a plain device path). ``framing`` is
        the URL's (``sf@`` is SerialForwarder packets); for an opener function, it is given.
        While the port cannot be opened, the reason is logged at once, then at most once every
        ``retry_log_every_s`` (by ``clock``), and once more when it opens."""
        if isinstance(opener, str):
            url = opener
            # A bad URL is a ConfigError now, not a reconnect loop later.
            framing = parse_serial_url(url, baudrate=baudrate).framing
            self.name = url

            async def open_url() -> Connection:
                return await open_serial(url, baudrate=baudrate)

            self._opener: Opener = open_url
        else:
            self.name = "serial link"
            self._opener = opener
        if ack_timeout_s <= 0 or write_timeout_s <= 0 or max_retries < 0:
            raise ValueError("need ack_timeout_s > 0, write_timeout_s > 0 and max_retries >= 0")
        if not 0 < reconnect_min_s <= reconnect_max_s:
            raise ValueError("need 0 < reconnect_min_s <= reconnect_max_s")
        self.mtu = mtu
        self.ack_timeout_s = ack_timeout_s
        self.max_retries = max_retries
        self.reconnect_min_s = reconnect_min_s
        self.reconnect_max_s = reconnect_max_s
        self.write_timeout_s = write_timeout_s
        self._rng = rng if rng is not None else random.Random()
        self._tap = tap
        self.framing = framing
        """hdlc: stop-and-wait frames, each host frame acknowledged by the relay; sf: a TinyOS
        SerialForwarder's packets, which the forwarder acknowledges on the serial line itself."""
        self._decoder: frames.FrameDecoder | sf.PacketDecoder = (
            sf.PacketDecoder(mtu, on_error=self._on_frame_error)
            if framing == "sf"
            else frames.FrameDecoder(mtu, on_error=self._on_frame_error)
        )
        self._counts: dict[str, int] = dict.fromkeys(_COUNTERS, 0)
        self._state = LinkState.DOWN
        self._up = asyncio.Event()
        self._conn: Connection | None = None
        self._lost: asyncio.Future[str] | None = None
        self._seq = 0
        self._send_lock = asyncio.Lock()
        self._ack_waiter: tuple[int, asyncio.Future[None]] | None = None
        self._subscribers: list[Callable[[frames.AmPacket], None]] = []
        self._state_listeners: list[Callable[[LinkEvent], None]] = []
        self._supervisor: asyncio.Task[None] | None = None
        self._first_open: asyncio.Future[Exception | None] | None = None
        self.retry_log_every_s = retry_log_every_s
        self._clock = clock
        self.reason: str | None = "not started"
        """Why the link is down (None while it is up): the last open failure or what took it down."""

    # -- public surface -------------------------------------------------------------------------

    @property
    def state(self) -> LinkState:
        return self._state

    @property
    def running(self) -> bool:
        """True while the supervisor task runs (started and not dead): the watchdog's check.

        A link that is down but reconnecting is running; a pulled cable is not a failure."""
        task = self._supervisor
        return task is not None and not task.done()

    async def start(self, *, fail_fast: bool = False) -> None:
        """Start the supervisor (open, read, reconnect) and return after its first open attempt.

        If that attempt finds the port held by another process, this raises PortBusy (a second
        snapd on one port is a mistake to report, not to wait out). Any other failure (the device
        is not plugged in yet, say) is retried in the background, unless ``fail_fast``: then the
        first failure is raised, whatever it is. Later failures are always retried.
        """
        if self._supervisor is not None:
            return
        first_open: asyncio.Future[Exception | None] = asyncio.get_running_loop().create_future()
        self._first_open = first_open
        self._supervisor = asyncio.create_task(self._supervise(), name=f"link {self.name}")
        self._supervisor.add_done_callback(self._supervisor_ended)
        error = await first_open
        if error is not None and (fail_fast or isinstance(error, PortBusy)):
            await self.stop()
            raise error

    async def stop(self) -> None:
        """Stop the supervisor and close the port; a pending send fails with LinkDown."""
        task, self._supervisor = self._supervisor, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._first_opened(None)
        await self._go_down("stopped")

    async def wait_up(self, timeout_s: float | None = None) -> None:
        """Return once the link is up; TimeoutError if it is not within ``timeout_s``."""
        async with asyncio.timeout(timeout_s):
            await self._up.wait()

    def subscribe(self, callback: Callable[[frames.AmPacket], None]) -> Callable[[], None]:
        """Call ``callback`` with every packet from a mote; returns the unsubscribe function."""
        return _add(self._subscribers, callback)

    def on_state(self, callback: Callable[[LinkEvent], None]) -> Callable[[], None]:
        """Call ``callback`` on every link-up and link-down; returns the unsubscribe function."""
        return _add(self._state_listeners, callback)

    def counters(self) -> dict[str, int]:
        """Monotonic counters for metrics: frames, bytes, ACKs, retries, drops by reason, reconnects."""
        stats = self._decoder.stats
        out = dict(self._counts)
        out["bytes_in"] = stats.bytes_in
        out["bytes_dropped"] = stats.bytes_dropped
        out["resyncs"] = stats.resyncs
        for reason in _DECODER_REASONS:
            out[reason] = stats.dropped.get(reason, 0)
        out["observer_errors"] = stats.dropped.get("observer_error", 0)
        return out

    async def send(self, packet: frames.AmPacket) -> None:
        """Send one packet and return once the relay acknowledged it.

        One host frame is outstanding at a time (concurrent sends queue). An unacknowledged frame
        is resent unchanged every ``ack_timeout_s``, up to ``max_retries`` times. Raises LinkDown
        (the link is or went down) or NotAcknowledged (no ACK after the last resend). Over a
        SerialForwarder (``sf@``) the packet is written and that is all: the forwarder does the
        serial line's ACKs and resends, and tells its clients nothing about them.
        """
        if len(packet.payload) > self.mtu:
            raise LinkError(
                f"packet of AM type 0x{packet.am_type:02x}: payload of {len(packet.payload)} bytes "
                f"exceeds the MTU of {self.mtu}"
            )
        async with self._send_lock:
            conn = self._conn
            if self._state is not LinkState.UP or conn is None:
                raise LinkDown(f"{self.name}: link is down")
            if self.framing == "sf":
                await self._write(conn, sf.encode_packet(packet))
                return
            seq = self._seq
            self._seq = (seq + 1) % 256
            data = frames.encode_frame(frames.HostFrame(seq=seq, packet=packet))
            acked: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._ack_waiter = (seq, acked)
            try:
                await self._await_ack(conn, data, seq, acked)
            finally:
                self._ack_waiter = None
                if acked.done() and not acked.cancelled():
                    acked.exception()  # mark a LinkDown set after the last wait as retrieved

    # -- sending --------------------------------------------------------------------------------

    async def _await_ack(self, conn: Connection, data: bytes, seq: int, acked: asyncio.Future[None]) -> None:
        for attempt in range(1 + self.max_retries):
            if attempt:
                self._counts["retries"] += 1
                log.debug("%s: no ACK for seq %d, resend %d of %d", self.name, seq, attempt, self.max_retries)
            await self._write(conn, data)
            try:
                async with asyncio.timeout(self.ack_timeout_s):
                    await asyncio.shield(acked)
                return
            except TimeoutError:
                continue
        self._counts["send_failures"] += 1
        raise NotAcknowledged(
            f"{self.name}: the relay did not acknowledge seq {seq} "
            f"({1 + self.max_retries} writes, {self.ack_timeout_s} s apart)"
        )

    async def _write(self, conn: Connection, data: bytes) -> None:
        if log.isEnabledFor(TRACE):
            log.log(TRACE, "%s tx %s", self.name, data.hex(" "))
        self._record("tx", data)
        try:
            async with asyncio.timeout(self.write_timeout_s):
                await conn.write(data)
        except TimeoutError as err:
            # A port that never drains (a wedged adapter, flow control stuck) is as dead as EIO.
            problem = f"write did not complete in {self.write_timeout_s} s"
            self._lose(conn, f"write error: {problem}")
            raise LinkDown(f"{self.name}: write failed: {problem}") from err
        except OSError as err:
            self._lose(conn, f"write error: {err}")
            raise LinkDown(f"{self.name}: write failed: {err}") from err
        self._counts["frames_out"] += 1
        self._counts["bytes_out"] += len(data)

    # -- supervision ----------------------------------------------------------------------------

    async def _supervise(self) -> None:
        """Open, read until the port fails, go down, back off, reopen: forever, until cancelled."""
        delays = backoff_delays(self.reconnect_min_s, self.reconnect_max_s)
        failures = 0
        first_failed = last_logged = 0.0
        while True:
            try:
                conn = await self._opener()
            except asyncio.CancelledError:
                raise
            except Exception as err:  # noqa: BLE001 - whatever an opener raises, log it and keep trying
                self._first_opened(err)
                self._counts["open_failures"] += 1
                failures += 1
                delay = next(delays)
                self.reason = f"cannot open: {err}"
                now = self._clock()
                if failures == 1:
                    first_failed = last_logged = now
                    log.warning("%s: cannot open (%s); retrying in %.2f s", self.name, err, delay)
                elif now - last_logged >= self.retry_log_every_s:
                    # A bounded rate, whatever the backoff: one line a minute while it fails.
                    last_logged = now
                    log.warning(
                        "%s: still cannot open after %d attempts in %.0f s (%s); retrying every %.2f s",
                        self.name,
                        failures,
                        now - first_failed,
                        err,
                        delay,
                    )
                else:
                    log.debug("%s: cannot open (%s); retrying in %.2f s", self.name, err, delay)
                await asyncio.sleep(delay)
                continue
            self._first_opened(None)
            if failures:
                log.info(
                    "%s: opened after %d failed attempts in %.0f s",
                    self.name,
                    failures,
                    self._clock() - first_failed,
                )
            failures = 0
            delays = backoff_delays(self.reconnect_min_s, self.reconnect_max_s)
            try:
                reason = await self._run_connection(conn)
            except asyncio.CancelledError:
                raise
            except Exception as err:  # a bug here must cost one connection, not the link
                self._counts["supervisor_errors"] += 1
                log.exception("%s: supervisor error; reconnecting", self.name)
                reason = f"supervisor error: {type(err).__name__}: {err}"
            await self._go_down(reason)
            await asyncio.sleep(next(delays))

    def _first_opened(self, error: Exception | None) -> None:
        """Tell start() how the first open attempt went (later attempts: nobody is waiting)."""
        if self._first_open is not None and not self._first_open.done():
            self._first_open.set_result(error)

    def _supervisor_ended(self, task: asyncio.Task[None]) -> None:
        # It only ends by stop()'s cancel; anything else is a bug that must not pass silently.
        self._first_opened(None)
        if not task.cancelled() and task.exception() is not None:
            log.critical(
                "%s: supervisor died; the link will not reconnect", self.name, exc_info=task.exception()
            )

    async def _run_connection(self, conn: Connection) -> str:
        """The link is up on ``conn`` until it fails; returns why it went down."""
        loop = asyncio.get_running_loop()
        lost: asyncio.Future[str] = loop.create_future()
        self._conn = conn
        self._lost = lost
        self._seq = self._rng.randrange(256)
        self._decoder.reset()
        self._counts["opens"] += 1
        if self._counts["opens"] > 1:
            self._counts["reconnects"] += 1
        reader = asyncio.create_task(self._read_loop(conn, lost), name=f"link reader {self.name}")
        try:
            self._set_state(LinkState.UP, "opened")
            return await lost
        finally:
            reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await reader

    async def _read_loop(self, conn: Connection, lost: asyncio.Future[str]) -> None:
        try:
            while True:
                data = await conn.read()
                if not data:
                    self._lose(conn, "end of stream")
                    return
                self._on_bytes(data)
        except OSError as err:
            self._lose(conn, f"read error: {err}")
        except asyncio.CancelledError:
            raise
        except Exception as err:  # a backend bug must bring the link down, not hang it
            log.exception("%s: reader failed", self.name)
            self._lose(conn, f"reader failed: {type(err).__name__}: {err}")

    def _lose(self, conn: Connection, reason: str) -> None:
        """Mark ``conn`` as failed (the supervisor takes it down); later calls are no-ops."""
        if self._conn is conn and self._lost is not None and not self._lost.done():
            self._lost.set_result(reason)

    async def _go_down(self, reason: str) -> None:
        conn, self._conn, self._lost = self._conn, None, None
        if self._ack_waiter is not None:
            _, acked = self._ack_waiter
            if not acked.done():
                acked.set_exception(LinkDown(f"{self.name}: link went down ({reason})"))
        if conn is not None:
            try:
                await conn.close()
            except Exception as err:  # noqa: BLE001 - a port that vanished may not close cleanly
                log.debug("%s: closing after %s failed: %s", self.name, reason, err)
        if self._state is LinkState.UP:
            self._counts["link_downs"] += 1
            self._set_state(LinkState.DOWN, reason)

    def _set_state(self, state: LinkState, reason: str) -> None:
        self._state = state
        self.reason = None if state is LinkState.UP else reason
        if state is LinkState.UP:
            self._up.set()
            log.info("%s: link up", self.name)
        else:
            self._up.clear()
            level = logging.INFO if reason == "stopped" else logging.WARNING
            log.log(level, "%s: link down (%s)", self.name, reason)
        event = LinkEvent(state=state, reason=reason)
        for listener in list(self._state_listeners):
            self._call(listener, event)

    # -- receiving ------------------------------------------------------------------------------

    def _on_bytes(self, data: bytes) -> None:
        if log.isEnabledFor(TRACE):
            log.log(TRACE, "%s rx %s", self.name, data.hex(" "))
        self._record("rx", data)
        for frame in self._decoder.feed(data):
            self._counts["frames_in"] += 1
            if isinstance(frame, frames.AckFrame):
                self._on_ack(frame.seq)
            elif isinstance(frame, frames.MoteFrame):
                for subscriber in list(self._subscribers):
                    self._call(subscriber, frame.packet)
            else:
                # A host frame coming back: an echo or a misbehaving peer; never acted on.
                self._counts["unexpected_host_frames"] += 1

    def _record(self, direction: str, data: bytes) -> None:
        if self._tap is None:
            return
        try:
            self._tap(direction, data)
        except Exception:  # a failing capture (disk full, say) must not cost the link
            self._counts["tap_errors"] += 1
            log.exception("%s: capture tap failed", self.name)

    def _on_ack(self, seq: int) -> None:
        waiter = self._ack_waiter
        if waiter is not None and waiter[0] == seq and not waiter[1].done():
            self._counts["acks"] += 1
            waiter[1].set_result(None)
        else:
            # The ACK of a resend whose first ACK already arrived, or of a send given up on.
            self._counts["stale_acks"] += 1

    def _on_frame_error(self, err: frames.FrameError, raw: bytes) -> None:
        log.debug("%s: dropped frame: %s (%d bytes)", self.name, err, len(raw))

    def _call(self, callback: Callable[[_T], None], arg: _T) -> None:
        try:
            callback(arg)
        except Exception:  # a faulty subscriber must not stall the link
            self._counts["callback_errors"] += 1
            log.exception("%s: callback %r failed", self.name, callback)


def backoff_delays(first_s: float, cap_s: float) -> Iterator[float]:
    """Reconnect delays: ``first_s``, doubling each time, never more than ``cap_s``."""
    delay = first_s
    while True:
        yield delay
        delay = min(2 * delay, cap_s)


def _add(callbacks: list[_T], callback: _T) -> Callable[[], None]:
    callbacks.append(callback)

    def remove() -> None:
        with contextlib.suppress(ValueError):
            callbacks.remove(callback)

    return remove
