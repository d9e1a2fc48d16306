"""The discovery task looks again for sensors missing below the highest id, a bounded number of times."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from typing import Any

from snapd.config import DiscoverySettings
from snapd.domain import NodeInfo
from snapd.rounds.discovery import GAP_RETRIES, DiscoveryTask, missing_ids
from snapd.rounds.plan import KnownNode
from snapd.wire import messages as m
from snapd.wire.link import LinkEvent
from tests.fakes.harness import wait_until


def test_missing_ids_are_the_gaps_below_the_highest() -> None:
    assert missing_ids({1, 2, 3, 5}) == [4]
    assert missing_ids({2, 3, 4}) == [1]
    assert missing_ids({1, 2, 3}) == []
    assert missing_ids(set()) == []


class _Link:
    async def wait_up(self, timeout_s: float | None = None) -> None:
        del timeout_s

    def on_state(self, callback: Callable[[LinkEvent], None]) -> Callable[[], None]:
        del callback
        return lambda: None


class _Rotation:
    """Answers each discovery with the next set of ids (the last one for ever after)."""

    def __init__(self, answers: Sequence[set[int]]) -> None:
        self.answers = list(answers)
        self.calls = 0
        self.nodes: dict[int, KnownNode] = {}

    async def discover(self) -> dict[int, KnownNode]:
        ids = self.answers[min(self.calls, len(self.answers) - 1)]
        self.calls += 1
        for i in ids:
            ann = m.Announce(0, m.FW_VERSION, m.RssiKind.DBM, 3000, 0, 0)
            self.nodes[i] = KnownNode(id=i, announce=ann, last_seen=0.0)
        return dict(self.nodes)


async def _discover(answers: Sequence[set[int]], settle_calls: int) -> tuple[_Rotation, list[list[int]]]:
    rotation = _Rotation(answers)
    seen: list[list[int]] = []

    async def on_nodes(nodes: Sequence[NodeInfo]) -> None:
        seen.append(sorted(n.id for n in nodes))

    settings = DiscoverySettings(retry_min_s=0.001, retry_max_s=0.002)
    fake_rotation: Any = rotation
    fake_link: Any = _Link()
    task = DiscoveryTask(fake_rotation, fake_link, settings, lock=asyncio.Lock(), on_nodes=on_nodes)
    task.start()
    try:
        await wait_until(lambda: rotation.calls >= settle_calls)
        await asyncio.sleep(0.05)  # would it go on looking? (it must not)
    finally:
        await task.stop()
    return rotation, seen


async def test_a_lost_announce_is_looked_for_again() -> None:
    rotation, seen = await _discover([{1, 2, 3, 5}, {1, 2, 3, 4, 5}], settle_calls=2)
    assert rotation.calls == 2
    assert seen[-1] == [1, 2, 3, 4, 5]


async def test_a_sensor_that_never_answers_is_looked_for_a_bounded_number_of_times() -> None:
    rotation, _ = await _discover([{1, 2, 3, 5}], settle_calls=1 + GAP_RETRIES)
    assert rotation.calls == 1 + GAP_RETRIES
