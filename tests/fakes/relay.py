"""A fake relay mote and the sensors behind it, speaking snapd's real frames and messages.

``FakeRelay`` is the mote side of the serial link as docs/protocol.md describes it: it ACKs every host
frame (a repeat, same seq and same bytes as the last frame ACKed, is ACKed again and not acted
on), and its sensors answer at once: DISCOVER with ANNOUNCE; CONFIGURE, SET_ACTIVE and SET_PASSIVE
with ACK; SET_ACTIVE also with a whole sweep (RSSI_REPORTs, then ACTIVE_DONE). It is synchronous:
bytes in through ``feed``, bytes out through the ``send`` callback, so it can sit behind a fake
transport or a real pty.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from snapd.wire import frames
from snapd.wire import messages as m

SweepRssi = Callable[[int, int, int], tuple[int, int]]
"""(active, peer, seq) -> (rssi_at_active, rssi_at_peer)."""


def default_rssi(active: int, peer: int, seq: int) -> tuple[int, int]:
    """Deterministic dBm readings that fall with the id distance (a line of sensors)."""
    base = -40 - 6 * abs(active - peer)
    return base - seq % 3, base - (seq + 1) % 3


@dataclass
class FakeNode:
    node_id: int
    battery_mv: int = 3000
    tx_power: int = 15
    rssi_kind: int = m.RssiKind.DBM
    silent: bool = False
    last_sweep: m.SetActive | None = None
    last_done: m.ActiveDone | None = None


@dataclass
class FakeRelay:
    """The relay (node ``relay_id``) and its sensors; see the module docstring."""

    send: Callable[[bytes], None]
    node_ids: Iterable[int] = (1, 2, 3)
    relay_id: int = 1
    group: int = frames.DEFAULT_GROUP
    rssi: SweepRssi = default_rssi
    drop_serial_acks: int = 0
    """Swallow this many of the next serial ACK frames (the host must resend)."""
    answer_before_ack: bool = False
    """Send the sensors' answers before the relay's serial ACK (an answer overtaking the ACK)."""
    duplicate_answers: bool = False
    """Send every answer twice (a radio frame heard twice)."""
    drop_answer: Callable[[int, m.Message], bool] | None = None
    """(src, message) -> True to lose that answer on the radio."""
    nodes: dict[int, FakeNode] = field(init=False)
    acted: list[tuple[int, m.Message]] = field(init=False, default_factory=list)
    """(dest, message) of every new host frame, in order: what the network acted on."""
    repeats: int = field(init=False, default=0)
    host_frames: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.nodes = {i: FakeNode(i) for i in self.node_ids}
        self._decoder = frames.FrameDecoder()
        self._last_acked: tuple[int, bytes] | None = None
        self._outbox: list[bytes] = []

    @property
    def decoder_stats(self) -> frames.DecoderStats:
        return self._decoder.stats

    def feed(self, data: bytes) -> None:
        """Bytes from the host."""
        for frame in self._decoder.feed(data):
            if isinstance(frame, frames.HostFrame):
                self._on_host_frame(frame)

    def emit(self, src: int, message: m.Message, *, dest: int = frames.SNAP_ADDRESS) -> None:
        """Send a message from sensor ``src`` to the host (as the relay forwards it)."""
        packet = m.to_packet(message, dest=dest, src=src, group=self.group)
        self.send(frames.encode_frame(frames.MoteFrame(packet=packet)))

    def _on_host_frame(self, frame: frames.HostFrame) -> None:
        self.host_frames += 1
        body = frame.body()
        repeat = self._last_acked == (frame.seq, body)
        self._last_acked = (frame.seq, body)
        ack = b""
        if self.drop_serial_acks > 0:
            self.drop_serial_acks -= 1
        else:
            ack = frames.encode_frame(frames.AckFrame(frame.seq))
        if repeat:
            self.repeats += 1
        else:
            self._act(frame.packet)
        answers, self._outbox = self._outbox, []
        for data in [*answers, ack] if self.answer_before_ack else [ack, *answers]:
            if data:
                self.send(data)

    def _reply(self, src: int, message: m.Message) -> None:
        if self.drop_answer is not None and self.drop_answer(src, message):
            return
        packet = m.to_packet(message, dest=frames.SNAP_ADDRESS, src=src, group=self.group)
        data = frames.encode_frame(frames.MoteFrame(packet=packet))
        self._outbox.extend([data, data] if self.duplicate_answers else [data])

    def _act(self, packet: frames.AmPacket) -> None:
        if packet.group != self.group:
            return
        try:
            message = m.from_packet(packet)
        except m.MessageError:
            return
        self.acted.append((packet.dest, message))
        for node in self._addressed(packet.dest):
            if not node.silent:
                self._answer(node, message)

    def _addressed(self, dest: int) -> list[FakeNode]:
        if dest == frames.BROADCAST:
            return list(self.nodes.values())
        node = self.nodes.get(dest)
        return [node] if node is not None else []

    def _answer(self, node: FakeNode, message: m.Message) -> None:
        src = node.node_id
        if isinstance(message, m.Discover):
            flags = m.ANNOUNCE_FLAG_RELAY if src == self.relay_id else 0
            announce = m.Announce(
                message.nonce, m.FW_VERSION, node.rssi_kind, node.battery_mv, node.tx_power, flags
            )
            self._reply(src, announce)
        elif isinstance(message, m.Configure):
            status = m.AckStatus.BAD_ARGUMENTS if message.reply_timeout_ms == 0 else m.AckStatus.OK
            if message.channel != 0:
                status = m.AckStatus.BAD_ARGUMENTS
            if status is m.AckStatus.OK:
                node.tx_power = message.tx_power
            self._reply(src, m.Ack(m.AmType.CONFIGURE, 0, status))
        elif isinstance(message, m.SetPassive):
            self._reply(src, m.Ack(m.AmType.SET_PASSIVE, message.round, m.AckStatus.OK))
        elif isinstance(message, m.SetActive):
            self._set_active(node, message)

    def _set_active(self, node: FakeNode, cmd: m.SetActive) -> None:
        src = node.node_id
        if cmd.round == 0 or cmd.polls == 0 or cmd.first > cmd.last:
            self._reply(src, m.Ack(m.AmType.SET_ACTIVE, cmd.round, m.AckStatus.BAD_ARGUMENTS))
            return
        self._reply(src, m.Ack(m.AmType.SET_ACTIVE, cmd.round, m.AckStatus.OK))
        if cmd == node.last_sweep and node.last_done is not None:
            self._reply(src, node.last_done)  # a resend after the sweep: the same ACTIVE_DONE again
            return
        node.last_sweep = cmd
        peers = [p for p in sorted(self.nodes) if cmd.first <= p <= cmd.last and p != src]
        exchanges = [
            m.Exchange(peer, seq, *self.rssi(src, peer, seq))
            for peer in peers
            if not self.nodes[peer].silent
            for seq in range(cmd.polls)
        ]
        batches = [exchanges[i : i + m.MAX_EXCHANGES_PER_REPORT] for i in range(0, len(exchanges), 3)]
        for report_seq, batch in enumerate(batches):
            self._reply(src, m.RssiReport(cmd.round, report_seq % 256, tuple(batch)))
        done = m.ActiveDone(cmd.round, len(peers) * cmd.polls, len(exchanges), len(batches))
        node.last_done = done
        self._reply(src, done)
