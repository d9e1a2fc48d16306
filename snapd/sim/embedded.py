"""The simulated network behind a pseudo-terminal (or a TCP port), inside the caller's event loop.

``EmbeddedSimulator`` is what ``snapd run`` uses for a ``sim://SCENARIO`` serial URL and what
tests drive: the host opens ``device_path`` (a stable symlink to the pty's slave, like
/dev/serial/by-id/...) with pyserial like any tty. ``unplug()`` closes the master, as pulling the
USB cable would; ``plug()`` makes a new pty and re-points the symlink, as udev would.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import shutil
import tempfile
import tty
from collections.abc import Coroutine
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Self
from urllib.parse import parse_qsl, urlsplit

from snapd.errors import ConfigError, SnapdError, UsageError
from snapd.estimator import Calibration
from snapd.sim.faults import Unplug
from snapd.sim.network import SimNetwork
from snapd.sim.scenario import Scenario, load_scenario
from snapd.sim.timing import SimClock
from snapd.sim.uart import RelayUart
from snapd.wire import AmPacket

log = logging.getLogger(__name__)

LINK_NAME = "snapd-sim-relay"


@dataclass(frozen=True, slots=True)
class SimUrl:
    """A parsed ``sim://SCENARIO?time_scale=..&seed=..&baudrate=..`` URL."""

    scenario: str
    seed: int | None = None
    time_scale: float | None = None
    baudrate: int | None = None


def parse_sim_url(url: str) -> SimUrl:
    """Parse a ``sim://`` URL; raises ConfigError naming the URL and the bad part."""
    parts = urlsplit(url)
    if parts.scheme != "sim":
        raise ConfigError(f"serial URL {url!r}: not a sim:// URL")
    name = (parts.netloc + parts.path).strip("/") or "paper-exp1"
    values: dict[str, str] = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key not in ("seed", "time_scale", "baudrate"):
            raise ConfigError(f"serial URL {url!r}: unknown option {key!r} (seed, time_scale, baudrate)")
        values[key] = value
    try:
        seed = int(values["seed"]) if "seed" in values else None
        scale = float(values["time_scale"]) if "time_scale" in values else None
        baud = int(values["baudrate"]) if "baudrate" in values else None
    except ValueError as err:
        raise ConfigError(f"serial URL {url!r}: {err}") from None
    if scale is not None and not 0.0 < scale <= 1e6:
        raise ConfigError(f"serial URL {url!r}: time_scale must be in (0, 1e6], not {scale}")
    if baud is not None and baud <= 0:
        raise ConfigError(f"serial URL {url!r}: baudrate must be positive, not {baud}")
    return SimUrl(scenario=name, seed=seed, time_scale=scale, baudrate=baud)


def resolve_scenario(
    scenario: str | Path | Scenario, *, seed: int | None, time_scale: float | None, baudrate: int | None
) -> tuple[Scenario, int, float, int]:
    """The scenario and its effective seed, time scale and baud rate (arguments win over the URL)."""
    if isinstance(scenario, str) and scenario.startswith("sim:"):
        url = parse_sim_url(scenario)
        seed = url.seed if seed is None else seed
        time_scale = url.time_scale if time_scale is None else time_scale
        baudrate = url.baudrate if baudrate is None else baudrate
        scenario = url.scenario
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if sc.offline:
        raise UsageError(
            f"scenario {sc.name!r} is offline only (too large for the single-hop protocol): "
            "use 'snapd sim SCENARIO --measurements OUT.csv'"
        )
    return (
        sc,
        sc.seed if seed is None else seed,
        sc.time_scale if time_scale is None else time_scale,
        sc.baudrate if baudrate is None else baudrate,
    )


class SimCore:
    """The network and the relay's UART, wired together, without any port."""

    def __init__(self, scenario: Scenario, *, seed: int, time_scale: float, baudrate: int) -> None:
        self.scenario = scenario
        self.clock = SimClock(time_scale)
        self.uart = RelayUart(
            self.clock,
            baudrate,
            self._deliver,
            faults=scenario.faults,
            queue_limit=scenario.timing.uplink_queue,
            seed=seed + 1,
        )
        self.network = SimNetwork(scenario, self.clock, self.uart.send, seed=seed)
        self.uart.start()

    def _deliver(self, packet: AmPacket) -> None:
        self.network.from_host(packet)

    def counters(self) -> dict[str, int]:
        return {**self.network.counters(), **self.uart.counters()}

    async def close(self) -> None:
        await self.network.close()
        await self.uart.close()


class _PtyPort:
    """Non-blocking writes to a pty master; waits while the slave's input buffer is full."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False

    async def write(self, data: bytes) -> None:
        loop = asyncio.get_running_loop()
        view = memoryview(data)
        while view:
            if self._closed:
                raise OSError(errno.EIO, "the simulated relay was unplugged")
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                self._waiter = loop.create_future()
                loop.add_writer(self.fd, self._ready)
                try:
                    await self._waiter
                finally:
                    self._waiter = None
                    if not self._closed:
                        loop.remove_writer(self.fd)
                continue
            view = view[n:]

    def _ready(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def close(self) -> None:
        """Before the fd is closed: a write waiting for room fails instead of waiting forever."""
        if self._closed:
            return
        self._closed = True
        with contextlib.suppress(ValueError, OSError):
            asyncio.get_running_loop().remove_writer(self.fd)
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_exception(OSError(errno.EIO, "the simulated relay was unplugged"))


class EmbeddedSimulator:
    """A simulated relay and its sensors on the master side of a pty, in the current loop."""

    def __init__(self, core: SimCore, link_dir: Path, own_dir: bool) -> None:
        self.core = core
        self.scenario = core.scenario
        self.network = core.network
        self.baudrate = core.uart.baudrate
        self._link_dir = link_dir
        self._own_dir = own_dir
        self.device_path = str(link_dir / LINK_NAME)
        self._master: int | None = None
        self._slave: int | None = None
        self._port: _PtyPort | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._closed = False

    @classmethod
    async def start(
        cls,
        scenario: str | Path | Scenario,
        *,
        seed: int | None = None,
        time_scale: float | None = None,
        baudrate: int | None = None,
        link_dir: str | Path | None = None,
    ) -> EmbeddedSimulator:
        sc, seed_, scale, baud = resolve_scenario(
            scenario, seed=seed, time_scale=time_scale, baudrate=baudrate
        )
        own = link_dir is None
        directory = Path(tempfile.mkdtemp(prefix="snapd-sim-")) if link_dir is None else Path(link_dir)
        directory.mkdir(parents=True, exist_ok=True)
        sim = cls(SimCore(sc, seed=seed_, time_scale=scale, baudrate=baud), directory, own)
        await sim.plug()
        for f in sc.faults:
            if isinstance(f, Unplug):
                sim._own(sim._scheduled_unplug(f))
        log.info("simulated network %r (%d sensors) on %s", sc.name, len(sc.nodes), sim.device_path)
        return sim

    @property
    def calibration(self) -> Calibration:
        return self.scenario.calibration

    @property
    def time_scale(self) -> float:
        """Simulated seconds per wall second."""
        return self.core.clock.time_scale

    @property
    def plugged(self) -> bool:
        return self._master is not None

    def now(self) -> float:
        return self.core.clock.now()

    def truth(self) -> dict[int, tuple[float, float]]:
        return self.scenario.truth(self.now())

    def counters(self) -> dict[str, int]:
        return self.core.counters()

    def unplug(self) -> None:
        """Close the master (the host sees EIO/EOF) and remove the symlink, as udev would."""
        if self._master is None:
            return
        asyncio.get_running_loop().remove_reader(self._master)
        self.core.uart.detach()
        if self._port is not None:
            self._port.close()
            self._port = None
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.device_path)
        self.core.network.counts["unplugs"] += 1

    async def plug(self) -> None:
        """A new pty pair, the symlink pointed at its slave."""
        if self._closed:
            raise SnapdError("the simulator is closed")
        if self._master is not None:
            return
        master, slave = os.openpty()
        # Raw at once, before the host opens it: no echo, no line discipline on the bytes.
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = self.device_path + ".new"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.device_path)
        # We keep our own slave fd open so that the master never reads EIO while the host
        # closes and reopens the port.
        self._master, self._slave = master, slave
        asyncio.get_running_loop().add_reader(master, self._on_readable)
        self._port = _PtyPort(master)
        self.core.uart.attach(self._port)

    def _on_readable(self) -> None:
        if self._master is None:
            return
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError as err:
            if err.errno != errno.EIO:
                log.warning("simulated relay: pty read failed: %s", err)
            return
        if data:
            self.core.uart.feed(data)

    def _own(self, coro: Coroutine[Any, Any, None]) -> None:
        task = asyncio.get_running_loop().create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _scheduled_unplug(self, fault: Unplug) -> None:
        await self.core.clock.sleep_until(fault.at_s)
        self.unplug()
        await self.core.clock.sleep(fault.for_s)
        await self.plug()

    async def close(self) -> None:
        """Stop every task; remove the pty and the symlink (and the temp dir if ours)."""
        if self._closed:
            return
        self._closed = True
        for t in list(self._tasks):
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self.unplug()
        await self.core.close()
        if self._own_dir:
            shutil.rmtree(self._link_dir, ignore_errors=True)

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()


class _StreamPort:
    def __init__(self, writer: asyncio.StreamWriter) -> None:
        self.writer = writer

    async def write(self, data: bytes) -> None:
        self.writer.write(data)
        await self.writer.drain()


class TcpSimulator:
    """The simulated network on a TCP port, like ser2net: one client at a time."""

    def __init__(self, core: SimCore) -> None:
        self.core = core
        self.scenario = core.scenario
        self.network = core.network
        self._server: asyncio.Server | None = None
        self._client: asyncio.StreamWriter | None = None
        self._handlers: set[asyncio.Task[None]] = set()
        self.port = 0

    @classmethod
    async def start(
        cls,
        scenario: str | Path | Scenario,
        host: str,
        port: int,
        *,
        seed: int | None = None,
        time_scale: float | None = None,
        baudrate: int | None = None,
    ) -> TcpSimulator:
        sc, seed_, scale, baud = resolve_scenario(
            scenario, seed=seed, time_scale=time_scale, baudrate=baudrate
        )
        sim = cls(SimCore(sc, seed=seed_, time_scale=scale, baudrate=baud))
        try:
            sim._server = await asyncio.start_server(sim._serve, host, port)
        except OSError as err:
            await sim.core.close()
            raise SnapdError(f"cannot listen on {host}:{port}: {err.strerror or err}") from None
        sim.port = sim._server.sockets[0].getsockname()[1]
        return sim

    def truth(self) -> dict[int, tuple[float, float]]:
        return self.scenario.truth(self.core.clock.now())

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._handlers.add(task)
        try:
            if self._client is not None:
                # ser2net refuses a second client of a busy port.
                writer.close()
                return
            self._client = writer
            self.core.uart.attach(_StreamPort(writer))
            while data := await reader.read(4096):
                self.core.uart.feed(data)
        except (ConnectionError, OSError):
            pass
        finally:
            if self._client is writer:
                self._client = None
                self.core.uart.detach()
            writer.close()
            if task is not None:
                self._handlers.discard(task)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            if self._client is not None:
                self._client.close()
            for t in list(self._handlers):
                t.cancel()
            await asyncio.gather(*self._handlers, return_exceptions=True)
            await self._server.wait_closed()
            self._server = None
        await self.core.close()


async def serve_tcp(
    scenario: str | Path | Scenario,
    host: str,
    port: int,
    *,
    seed: int | None = None,
    time_scale: float | None = None,
    baudrate: int | None = None,
) -> TcpSimulator:
    """Serve the simulated network on ``host:port`` (port 0: any free port, see ``.port``)."""
    return await TcpSimulator.start(scenario, host, port, seed=seed, time_scale=time_scale, baudrate=baudrate)
