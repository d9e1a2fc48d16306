"""The SNAP's commands and their answers, over a ``SerialLink``.

``RelayClient`` is the one place where a command is sent and its answers awaited under a timeout.
A waiter is registered before the command is written (an answer can overtake the relay's serial
ACK) and removed however the wait ends: answered, timed out, cancelled, or the link failed.
Unsolicited messages (RSSI_REPORT, ACTIVE_DONE, ANNOUNCE) go to subscribers as (src, message).
Packets of another AM group and unknown AM types are counted and ignored; a payload that does not
decode is counted and logged naming the message.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
from collections.abc import Callable, Collection
from dataclasses import dataclass, field

from snapd.errors import SnapdError
from snapd.wire import frames
from snapd.wire import messages as m
from snapd.wire.link import LinkDown, LinkError, LinkEvent, LinkState, SerialLink

log = logging.getLogger(__name__)

Match = Callable[[int, m.Message], bool]
"""Does (src, message) answer the command being waited on?"""

_UNSOLICITED = (m.RssiReport, m.ActiveDone, m.Announce)
_STATUSES = frozenset(int(s) for s in m.AckStatus)


class AnswerTimeout(SnapdError):
    """No (or not every) expected answer arrived in time; the message names what was awaited."""


@dataclass(frozen=True, slots=True)
class Answer:
    """One answer to a command: who sent it, and what."""

    src: int
    message: m.Message


@dataclass(eq=False)
class _Waiter:
    match: Match
    enough: Callable[[list[Answer]], bool]
    """Whether the answers so far end the wait early."""
    answers: list[Answer] = field(default_factory=list)
    done: asyncio.Event = field(default_factory=asyncio.Event)
    failure: LinkDown | None = None

    def offer(self, answer: Answer) -> bool:
        if self.done.is_set() or not self.match(answer.src, answer.message):
            return False
        self.answers.append(answer)
        if self.enough(self.answers):
            self.done.set()
        return True


class RelayClient:
    """The SNAP's side of the protocol: commands, their answers, and subscriptions."""

    def __init__(
        self,
        link: SerialLink,
        *,
        group: int = frames.DEFAULT_GROUP,
        answer_timeout_s: float = 1.0,
        broadcast_window_s: float = 0.5,
        passive_on_up: bool = True,
        rng: random.Random | None = None,
    ) -> None:
        self.link = link
        self.group = group
        self.answer_timeout_s = answer_timeout_s
        self.broadcast_window_s = broadcast_window_s
        self.passive_on_up = passive_on_up
        self._rng = rng if rng is not None else random.Random()
        self._waiters: set[_Waiter] = set()
        self._subscribers: list[Callable[[int, m.Message], None]] = []
        self._unhook: list[Callable[[], None]] = []
        self._tasks: set[asyncio.Task[None]] = set()
        self._opened = asyncio.Event()
        """Clear from a link-up until its SET_PASSIVE(0) is written: other commands wait for it."""
        self._opened.set()
        self._counts: dict[str, int] = dict.fromkeys(
            (
                "foreign_group",
                "unknown_am_type",
                "bad_payload",
                "unsolicited",
                "answers",
                "unmatched",
                "answer_timeouts",
                "subscriber_errors",
                "passive_on_up_failures",
            ),
            0,
        )

    # -- lifecycle and subscriptions ------------------------------------------------------------

    async def start(self) -> None:
        """Listen to the link (which the caller starts and stops)."""
        if not self._unhook:
            self._unhook = [self.link.subscribe(self._on_packet), self.link.on_state(self._on_link)]
            if self.passive_on_up and self.link.state is LinkState.UP:
                self._spawn_passive_all()

    async def stop(self) -> None:
        """Stop listening; cancels and awaits the client's own tasks."""
        for unhook in self._unhook:
            unhook()
        self._unhook = []
        tasks = list(self._tasks)
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def subscribe(self, callback: Callable[[int, m.Message], None]) -> Callable[[], None]:
        """Unsolicited messages (RSSI_REPORT, ACTIVE_DONE, ANNOUNCE) as (src, message).

        Returns the unsubscribe function. Callbacks run on the link's reader: they must not block.
        """
        self._subscribers.append(callback)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._subscribers.remove(callback)

        return remove

    @property
    def pending_waiters(self) -> int:
        return len(self._waiters)

    def counters(self) -> dict[str, int]:
        """The link's counters and the client's own (drops by reason, answers, timeouts)."""
        return {**self.link.counters(), **self._counts}

    # -- the one place where commands are sent and answers awaited ------------------------------

    async def request(self, dest: int, message: m.Message, match: Match, *, timeout_s: float) -> Answer:
        """Send ``message`` to ``dest``; return the first answer ``match`` accepts.

        ``timeout_s`` runs from when the relay acknowledged the frame. Raises AnswerTimeout,
        LinkDown (also when the link goes down during the wait) or NotAcknowledged.
        """
        answers = await self._exchange(dest, message, match, timeout_s, enough=bool)
        if not answers:
            self._counts["answer_timeouts"] += 1
            raise AnswerTimeout(f"no answer to {_name(message)} from {_node(dest)} within {timeout_s} s")
        return answers[0]

    async def collect(
        self,
        dest: int,
        message: m.Message,
        match: Match,
        *,
        window_s: float,
        expected: Collection[int] | None = None,
    ) -> list[Answer]:
        """Send ``message``; return every answer ``match`` accepts within ``window_s`` (maybe none).

        With ``expected``, the window closes early once each of those sources has answered.
        Raises LinkDown (also when the link goes down during the window) or NotAcknowledged.
        """
        if expected is None:
            return await self._exchange(dest, message, match, window_s, enough=_never)
        wanted = frozenset(expected)

        def everyone(answers: list[Answer]) -> bool:
            return wanted <= {a.src for a in answers}

        return await self._exchange(dest, message, match, window_s, enough=everyone)

    async def _exchange(
        self,
        dest: int,
        message: m.Message,
        match: Match,
        wait_s: float,
        *,
        enough: Callable[[list[Answer]], bool],
        opening: bool = False,
    ) -> list[Answer]:
        if not opening:
            # A command written before the link-up's SET_PASSIVE(0) would be undone by it.
            await self._opened.wait()
        waiter = _Waiter(match, enough)
        self._waiters.add(waiter)  # before the write: an answer may overtake the relay's ACK
        try:
            packet = m.to_packet(message, dest=dest, src=frames.SNAP_ADDRESS, group=self.group)
            try:
                await self.link.send(packet)
            finally:
                if opening:
                    self._opened.set()
            if not enough(waiter.answers):  # (an empty ``expected`` needs no wait at all)
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(wait_s):
                        await waiter.done.wait()
            if waiter.failure is not None:
                raise waiter.failure
            return list(waiter.answers)
        finally:
            self._waiters.discard(waiter)

    # -- the commands a round uses --------------------------------------------------------------

    async def discover(
        self, *, window_s: float = 2.0, backoff_ms: int = 1000, dest: int = frames.BROADCAST
    ) -> dict[int, m.Announce]:
        """DISCOVER, then every ANNOUNCE echoing its nonce within ``window_s``, by src (deduplicated)."""
        nonce = self._rng.randrange(1 << 16)

        def match(src: int, msg: m.Message) -> bool:
            return isinstance(msg, m.Announce) and msg.nonce == nonce

        answers = await self.collect(dest, m.Discover(nonce, backoff_ms), match, window_s=window_s)
        found = {a.src: a.message for a in answers if isinstance(a.message, m.Announce)}
        return dict(sorted(found.items()))

    async def configure(
        self,
        config: m.Configure,
        *,
        dest: int = frames.BROADCAST,
        window_s: float | None = None,
        expected: Collection[int] | None = None,
    ) -> dict[int, m.AckStatus]:
        """CONFIGURE; the ACK status of every node that answered.

        Broadcast: the ACKs within ``window_s`` (default ``broadcast_window_s``), ending early once
        every node in ``expected`` answered. One node: its ACK within ``window_s`` (default
        ``answer_timeout_s``), or AnswerTimeout.
        """
        return await self._acked(dest, config, round_id=0, wait_s=window_s, expected=expected)

    async def set_active(
        self, node: int, command: m.SetActive, *, timeout_s: float | None = None
    ) -> m.AckStatus:
        """SET_ACTIVE to ``node``; its ACK status.

        An RSSI_REPORT or ACTIVE_DONE of that round from that node counts as OK (it shows the
        command arrived and its ACK was lost). Raises AnswerTimeout, LinkDown or NotAcknowledged.
        """

        def match(src: int, msg: m.Message) -> bool:
            if src != node or getattr(msg, "round", None) != command.round:
                return False
            if isinstance(msg, m.Ack):
                return msg.acked_type == m.AmType.SET_ACTIVE
            return isinstance(msg, (m.RssiReport, m.ActiveDone))

        wait_s = timeout_s if timeout_s is not None else self.answer_timeout_s
        answer = await self.request(node, command, match, timeout_s=wait_s)
        if isinstance(answer.message, m.Ack):
            return m.AckStatus(answer.message.status)
        return m.AckStatus.OK

    async def set_passive(
        self,
        round_id: int = 0,
        *,
        dest: int = frames.BROADCAST,
        timeout_s: float | None = None,
        expected: Collection[int] | None = None,
    ) -> dict[int, m.AckStatus]:
        """SET_PASSIVE(round_id) (0: any round); the ACK status of every node that answered.

        Broadcast: the ACKs within ``timeout_s`` (default ``broadcast_window_s``), ending early
        once every node in ``expected`` answered. One node: its ACK within ``timeout_s`` (default
        ``answer_timeout_s``), or AnswerTimeout.
        """
        command = m.SetPassive(round_id)
        return await self._acked(dest, command, round_id=round_id, wait_s=timeout_s, expected=expected)

    async def _acked(
        self,
        dest: int,
        command: m.Configure | m.SetPassive,
        *,
        round_id: int,
        wait_s: float | None,
        expected: Collection[int] | None,
    ) -> dict[int, m.AckStatus]:
        acked_type = command.AM_TYPE
        broadcast = dest == frames.BROADCAST

        def match(src: int, msg: m.Message) -> bool:
            return (
                isinstance(msg, m.Ack)
                and msg.acked_type == acked_type
                and msg.round == round_id
                and (broadcast or src == dest)
            )

        if broadcast:
            window = wait_s if wait_s is not None else self.broadcast_window_s
            answers = await self.collect(dest, command, match, window_s=window, expected=expected)
        else:
            timeout = wait_s if wait_s is not None else self.answer_timeout_s
            answers = [await self.request(dest, command, match, timeout_s=timeout)]
        return {a.src: m.AckStatus(a.message.status) for a in answers if isinstance(a.message, m.Ack)}

    # -- receiving ------------------------------------------------------------------------------

    def _on_packet(self, packet: frames.AmPacket) -> None:
        if packet.group != self.group:
            self._counts["foreign_group"] += 1
            return
        try:
            message = m.from_packet(packet)
        except m.UnknownAmType:
            self._counts["unknown_am_type"] += 1
            log.debug("ignored AM type 0x%02x from node %d", packet.am_type, packet.src)
            return
        except m.MessageError as err:
            self._counts["bad_payload"] += 1
            log.warning("dropped a message from node %d: %s", packet.src, err)
            return
        if isinstance(message, m.Ack) and message.status not in _STATUSES:
            self._counts["bad_payload"] += 1
            log.warning("dropped a message from node %d: ACK: unknown status %d", packet.src, message.status)
            return
        answer = Answer(packet.src, message)
        matched = False
        for waiter in list(self._waiters):
            matched = waiter.offer(answer) or matched
        if matched:
            self._counts["answers"] += 1
        if isinstance(message, _UNSOLICITED):
            self._counts["unsolicited"] += 1
            for callback in list(self._subscribers):
                try:
                    callback(packet.src, message)
                except Exception:  # a faulty subscriber must not stall the link
                    self._counts["subscriber_errors"] += 1
                    log.exception("subscriber %r failed", callback)
        elif not matched:
            # A late ACK (its wait had ended) or a command echoed by a mote: nothing waits for it.
            self._counts["unmatched"] += 1
            log.debug("unmatched %s from node %d", message, packet.src)

    def _on_link(self, event: LinkEvent) -> None:
        if event.state is LinkState.DOWN:
            self._opened.set()  # nothing to wait for: commands now fail with LinkDown
            # Answers cannot arrive over a dead link: end every wait now, not at its timeout.
            for waiter in self._waiters:
                waiter.failure = LinkDown(f"link went down while waiting for answers ({event.reason})")
                waiter.done.set()
        elif self.passive_on_up:
            self._spawn_passive_all()

    def _spawn_passive_all(self) -> None:
        self._opened.clear()
        task = asyncio.get_running_loop().create_task(self._passive_all(), name="SET_PASSIVE(0) on link-up")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        task.add_done_callback(lambda _: self._opened.set())  # however it ends, even cancelled unstarted

    async def _passive_all(self) -> None:
        """docs/protocol.md section 7, step 0: no sweep left over from before this open keeps running."""

        def match(src: int, msg: m.Message) -> bool:
            return isinstance(msg, m.Ack) and msg.acked_type == m.AmType.SET_PASSIVE and msg.round == 0

        command = m.SetPassive(0)
        try:
            answers = await self._exchange(
                frames.BROADCAST, command, match, self.broadcast_window_s, enough=_never, opening=True
            )
        except LinkError as err:
            self._counts["passive_on_up_failures"] += 1
            log.warning("SET_PASSIVE(0) after link-up failed: %s", err)
            return
        log.info("SET_PASSIVE(0) after link-up: %d node(s) answered", len({a.src for a in answers}))


def _never(answers: list[Answer]) -> bool:
    return False


def _name(message: m.Message) -> str:
    return message.AM_TYPE.name


def _node(dest: int) -> str:
    return "any node (broadcast)" if dest == frames.BROADCAST else f"node {dest}"
