"""ArcosDriver against the simulated Pioneer over a real pty and over TCP (sped-up clock)."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import itertools
import logging
import math
import os
import socket
import struct
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

import pytest
import structlog
from structlog.testing import CapturingLogger

from drivers.arcos import protocol as p
from drivers.arcos.driver import ArcosDriver, ArcosSettings
from drivers.base import BaseState
from drivers.clock import FakeClock, MonotonicClock
from drivers.link import LinkState, SerialLink
from drivers.sim.body import Body
from drivers.sim.pioneer import PioneerSim, SessionState
from drivers.sim.serve import Faults, PtyServer, TcpServer

C = p.Command
SCALE = 5.0  # clock seconds per real second
# A stalled event loop (shared, loaded machine) looks SCALE times longer on the sped-up clock, so
# tests that are not about link loss get generous timeouts, and those that are run at FAULT_SCALE.
CALM_DRIVER = {"sip_timeout": 10.0}
CALM_SIM = {"watchdog": 20.0}
FAULT_SCALE = 2.0


async def until(pred: Callable[[], bool], real_timeout: float = 5.0) -> None:
    """Poll `pred` on real time (the I/O is real)."""
    end = time.monotonic() + real_timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.002)


def make_logger() -> tuple[Any, CapturingLogger]:
    cap = CapturingLogger()
    log = structlog.wrap_logger(cap, processors=[], wrapper_class=structlog.make_filtering_bound_logger(logging.DEBUG))
    return log, cap


@dataclass
class Rig:
    clock: MonotonicClock
    sim: PioneerSim
    server: PtyServer | TcpServer
    url: str
    driver: ArcosDriver
    log: CapturingLogger
    run_task: asyncio.Task[None]
    states: list[BaseState] = field(default_factory=list)
    cmd: list[float] = field(default_factory=lambda: [0.0, 0.0])

    def warnings(self, event: str) -> int:
        return sum(1 for c in self.log.calls if c.method_name == "warning" and c.kwargs.get("event") == event)

    async def ready(self) -> None:
        await until(lambda: self.driver.link_state is LinkState.READY and len(self.states) > 1)

    async def clock_sleep(self, dt: float) -> None:
        await self.clock.sleep(dt)

    async def settle(self) -> None:
        """Wait until two consecutive reports show the robot at rest."""
        n = len(self.states)
        await until(lambda: len(self.states) > n + 2 and all(s.v == 0 and s.omega == 0 for s in self.states[-2:]))


async def _start_server(sim: PioneerSim, transport: str, faults: Faults, port: int = 0) -> tuple[Any, str]:
    if transport == "pty":
        pty = PtyServer(sim.session, faults)
        return pty, await pty.start()
    tcp = TcpServer(sim.tcp_session, faults)
    bound = await tcp.start("127.0.0.1", port)
    return tcp, f"socket://127.0.0.1:{bound}"


@contextlib.asynccontextmanager
async def rig(
    transport: str,
    body: Body | None = None,
    sim_kw: dict[str, Any] | None = None,
    drv_kw: dict[str, Any] | None = None,
    faults: Faults | None = None,
    scale: float = SCALE,
) -> AsyncIterator[Rig]:
    clock = MonotonicClock(scale=scale)
    sim = PioneerSim(clock, body or Body(), **(sim_kw or {}))
    faults = faults or Faults()
    server, url = await _start_server(sim, transport, faults)
    sim_task = asyncio.create_task(sim.run())
    log, cap = make_logger()
    drv = ArcosDriver(ArcosSettings(port=url, **(drv_kw or {})), clock, logger=log)
    r = Rig(clock, sim, server, url, drv, cap, asyncio.create_task(drv.run()))

    def on_state(s: BaseState) -> None:
        r.states.append(s)
        drv.drive(r.cmd[0], r.cmd[1])  # the daemon's control loop does this on every SIP

    drv.subscribe(on_state)
    try:
        yield r
    finally:
        await drv.close()
        await asyncio.wait_for(r.run_task, 2.0)
        sim_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await sim_task
        await r.server.stop()


TRANSPORTS = ["pty", "tcp"]


@pytest.mark.parametrize("transport", TRANSPORTS)
async def test_handshake_config_and_limits(transport: str) -> None:
    async with rig(transport, drv_kw={**CALM_DRIVER, "max_v": 0.5}, sim_kw=CALM_SIM) as r:
        await r.ready()
        info = r.driver.info
        assert info is not None and info.config is not None
        assert (info.name, info.robot_class, info.subclass) == ("robotd-sim", "Pioneer", "p2dx")
        assert info.params.dist_conv == 0.84 and info.config.trans_vel_max == 750
        assert (info.trans_vel_max, info.rot_vel_max) == (500, 100)
        sim = r.sim
        assert [s.state for s in sim.sessions] == [SessionState.OPEN]
        # working limits echoed to the robot; motors not enabled by the driver
        assert (sim.trans_vel_max, sim.trans_accel, sim.trans_decel) == (500, 300, 300)
        assert (sim.rot_vel_max, sim.rot_accel, sim.rot_decel) == (100, 100, 100)
        assert not sim.motors_enabled and not r.states[-1].motors_enabled
        s0 = r.states[0]
        assert (s0.x, s0.y, s0.heading) == (0.0, 0.0, 0.0) and s0.battery_v == 12.5
        assert r.driver.counters.connects == 1 and r.driver.sip_period == 0.1
        await until(lambda: all(v is not None for v in r.states[-1].sonar))
        assert len(r.states[-1].sonar) == 16
        # each SIP brings 8 discs: the report names them (the others are older readings)
        new = [st.sonar_new for st in r.states[-4:]]
        assert all(n is not None and len(n) == 8 for n in new)
        assert set(new[-1] or ()) | set(new[-2] or ()) == set(range(16))


@pytest.mark.parametrize("transport", TRANSPORTS)
async def test_odometry_follows_commands(transport: str) -> None:
    async with rig(transport, drv_kw=CALM_DRIVER, sim_kw=CALM_SIM) as r:
        await r.ready()
        r.driver.enable_motors(True)
        await until(lambda: r.states[-1].motors_enabled)
        r.cmd[:] = [0.3, 0.0]
        await r.clock_sleep(2.0)
        assert r.states[-1].v == pytest.approx(0.3) and r.sim.body.v == pytest.approx(0.3)
        r.cmd[:] = [0.0, 0.5]
        await r.clock_sleep(2.0)
        assert r.states[-1].omega == pytest.approx(math.radians(29), abs=0.002)  # RVEL is whole deg/s
        r.cmd[:] = [0.2, -0.3]
        await r.clock_sleep(1.5)
        r.cmd[:] = [0.0, 0.0]
        await r.settle()
        s = r.states[-1]
        b = r.sim.body
        assert s.x == pytest.approx(b.odo_x, abs=0.002) and s.y == pytest.approx(b.odo_y, abs=0.002)
        assert s.heading == pytest.approx(b.odo_heading, abs=0.003)
        assert s.x > 0.4 and s.y > 0.1 and not s.stalled
        assert r.driver.counters.bad_packets == 0


async def test_15_bit_position_wrap_is_unwrapped() -> None:
    start = 27.3  # the 15-bit XPOS wraps at 32768 * 0.84 mm = 27.525 m on a p2dx
    async with rig("pty", body=Body(x=start), drv_kw=CALM_DRIVER, sim_kw=CALM_SIM) as r:
        await r.ready()
        r.driver.enable_motors(True)
        r.cmd[:] = [0.5, 0.0]
        await until(lambda: r.sim.body.odo_x > 27.7, real_timeout=10)
        r.cmd[:] = [0.0, 0.0]
        await r.settle()
        xs = [s.x for s in r.states]
        assert all(b >= a - 1e-9 for a, b in itertools.pairwise(xs))  # no jump back at the wrap
        assert r.states[-1].x == pytest.approx(r.sim.body.odo_x - start, abs=0.002)


async def test_sim_watchdog_link_loss_and_reconnect_over_pty() -> None:
    faults = Faults()
    async with rig("pty", faults=faults, scale=FAULT_SCALE) as r:
        await r.ready()
        r.driver.enable_motors(True)
        r.cmd[:] = [0.2, 0.0]
        await until(lambda: r.sim.body.v > 0.15)
        faults.unplugged = True  # the cable is pulled: nothing gets through either way
        t_cut = r.clock.now()
        await until(lambda: r.driver.link_state is LinkState.FAULT)
        assert 0.9 <= r.clock.now() - t_cut <= 1.8  # sip_timeout = 1 s
        last_rx = r.sim.sessions[0].last_rx  # the last packet that got through
        await until(lambda: r.sim.watchdog_stops == 1)
        (stop,) = [e for e in r.sim.events if e["event"] == "watchdog_stop"]
        assert 2.0 <= stop["t"] - last_rx <= 2.5  # the robot's own 2 s watchdog
        await until(lambda: r.sim.body.v == 0.0)
        x_before = r.states[-1].x
        n_before = len(r.states)
        faults.unplugged = False
        await until(lambda: r.driver.link_state is LinkState.READY, real_timeout=10)
        await until(lambda: len(r.states) > n_before + 2)
        c = r.driver.counters
        assert (c.link_losses, c.reconnects, c.connects) == (1, 1, 2)
        assert r.warnings("link lost") == 1  # logged once, however many retries
        # The robot was still open on its side: the driver saw SIPs, sent CLOSE and re-synced.
        assert [e["event"] for e in r.sim.events].count("closed") >= 1
        assert not r.sim.motors_enabled and not r.states[-1].motors_enabled  # never re-enabled by itself
        assert r.states[n_before].x == pytest.approx(x_before, abs=0.01)  # pose continues, no reset


async def test_link_loss_and_reconnect_over_tcp() -> None:
    async with rig("tcp", scale=FAULT_SCALE) as r:
        await r.ready()
        r.driver.enable_motors(True)
        r.cmd[:] = [0.2, 0.0]
        await until(lambda: r.sim.body.v > 0.1)
        tcp = r.server
        assert isinstance(tcp, TcpServer)
        port = tcp.port
        await tcp.stop()  # the simulator goes away
        await until(lambda: r.driver.link_state is LinkState.FAULT)
        assert not r.sim.motors_enabled and r.sim.body.v_cmd == 0.0  # dropped connection stops the robot
        await r.clock_sleep(1.0)  # a few refused reconnection attempts
        assert r.driver.counters.failed_attempts >= 1
        await tcp.start("127.0.0.1", port)
        await until(lambda: r.driver.link_state is LinkState.READY, real_timeout=10)
        n = len(r.states)
        await until(lambda: len(r.states) > n + 2)
        c = r.driver.counters
        assert (c.link_losses, c.reconnects) == (1, 1)
        assert r.warnings("link lost") == 1 and r.warnings("connect failed") == 0


@pytest.mark.parametrize("transport", TRANSPORTS)
async def test_clean_close_leaves_sim_stopped_disabled_in_sync(transport: str) -> None:
    async with rig(transport, drv_kw=CALM_DRIVER, sim_kw=CALM_SIM) as r:
        await r.ready()
        r.driver.enable_motors(True)
        r.cmd[:] = [0.3, 0.2]
        await until(lambda: r.sim.body.v > 0.2)
        t0 = time.monotonic()
        await r.driver.close()
        await r.driver.close()  # idempotent
        await asyncio.wait_for(r.run_task, 1.0)
        assert time.monotonic() - t0 < 0.5
        assert r.driver.link_state is LinkState.DISCONNECTED
        sim = r.sim
        await until(lambda: not sim.motors_enabled and "closed" in [e["event"] for e in sim.events])
        assert sim.body.v_cmd == 0.0 and sim.body.omega_cmd == 0.0
        if transport == "pty":
            assert [s.state for s in sim.sessions] == [SessionState.SYNC]
        else:
            await until(lambda: not sim.sessions)  # socket closed after CLOSE
        await until(lambda: sim.body.v == 0.0)
        names = [e["event"] for e in sim.events]
        assert names.index("motors_disabled") < names.index("closed") < names.index("stopped")


class RawHost:
    """A bare client on the real link (no driver): handshake by hand, then do what the test says."""

    def __init__(self, url: str) -> None:
        self.dec = p.ArcosDecoder()
        self.events: list[p.Event] = []
        self.link = SerialLink(url, 9600, self._on_data, lambda exc: None)

    def _on_data(self, data: bytes) -> None:
        self.dec.receive_data(data)
        self.events.extend(self.dec.events())

    async def open(self) -> None:
        await self.link.open()
        for n in (0, 1, 2):
            self.link.write(p.encode(n))
            await until(lambda n=n: any(isinstance(e, p.SyncReply) and e.n == n for e in self.events))  # type: ignore[misc]
        self.link.write(p.encode(C.OPEN, 1) + p.encode(C.ENABLE, 1))


@pytest.mark.parametrize("transport", TRANSPORTS)
async def test_sim_watchdog_stops_a_silent_client(transport: str) -> None:
    clock = FakeClock()  # real I/O, fake time: the watchdog timing below is exact
    sim = PioneerSim(clock, Body())
    server, url = await _start_server(sim, transport, Faults())
    task = asyncio.create_task(sim.run())
    await asyncio.sleep(0)
    host = RawHost(url)
    try:
        await host.open()  # the handshake needs no clock time
        host.link.write(p.encode(C.VEL, 300))
        session = sim.sessions[0]
        await until(lambda: session.commands == 6)  # SYNC0-2, OPEN, ENABLE, VEL
        await clock.advance(1.99, step=0.01)
        assert sim.body.v == pytest.approx(0.3) and sim.watchdog_stops == 0
        await clock.advance(0.03, step=0.01)  # silent for just over 2 s
        assert sim.watchdog_stops == 1 and sim.body.v_cmd == 0.0
        await clock.advance(1.5, step=0.01)
        assert sim.body.v == 0.0 and sim.motors_enabled  # the watchdog stops; it does not power down
        host.link.write(p.encode(C.VEL, 100))
        await until(lambda: session.commands == 7)
        await clock.advance(1.0, step=0.01)
        assert sim.body.v == pytest.approx(0.1)
    finally:
        host.link.close()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await server.stop()


async def test_noise_on_the_wire_is_survived() -> None:
    faults = Faults(garbage_len=12, seed=7)
    async with rig("pty", faults=faults, drv_kw=CALM_DRIVER, sim_kw=CALM_SIM) as r:
        await r.ready()
        faults.garbage_rate = 0.3  # both ways: SIPs and commands get corrupted now and then
        r.driver.enable_motors(True)
        r.cmd[:] = [0.25, 0.1]
        await until(lambda: r.sim.motors_enabled)
        await r.clock_sleep(2.0)
        r.cmd[:] = [0.0, 0.0]
        await r.settle()
        c = r.driver.counters
        assert c.dropped_bytes > 0 and c.bad_packets > 0 and c.link_losses == 0 and faults.injected > 5
        s, b = r.states[-1], r.sim.body
        assert s.x == pytest.approx(b.odo_x, abs=0.002) and s.heading == pytest.approx(b.odo_heading, abs=0.003)


async def test_close_over_tcp_drops_the_socket() -> None:
    clock = MonotonicClock(scale=5.0)
    sim = PioneerSim(clock, Body())
    server, url = await _start_server(sim, "tcp", Faults())
    task = asyncio.create_task(sim.run())
    lost: list[Exception | None] = []
    host = RawHost(url)
    host.link = SerialLink(url, 9600, host._on_data, lost.append)
    try:
        await host.open()
        await until(lambda: any(isinstance(e, p.Sip) for e in host.events))
        host.link.write(p.encode(C.CLOSE, 1) + p.encode(C.PULSE))
        await until(lambda: bool(lost))  # the server hung up, like MobileSim
        assert not sim.sessions and not sim.motors_enabled
        assert [e["event"] for e in sim.events][-2:] == ["closed", "disconnected"]
    finally:
        host.link.close()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await server.stop()


async def test_peer_reset_during_reconnects_leaks_no_socket() -> None:
    """A peer that resets every connection: each failed attempt must close its socket (no fd leak)."""
    resets = 0

    async def reset(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal resets
        await reader.read(64)  # the driver's SYNC0
        sock = writer.get_extra_info("socket")
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # close = RST
        resets += 1
        writer.close()

    server = await asyncio.start_server(reset, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    clock = MonotonicClock(scale=20.0)
    log, _ = make_logger()
    drv = ArcosDriver(ArcosSettings(port=f"socket://127.0.0.1:{port}", max_backoff=0.5), clock, logger=log)
    run = asyncio.create_task(drv.run())
    fds_before = len(os.listdir("/proc/self/fd"))
    try:
        await until(lambda: resets >= 4)
        await until(lambda: drv.counters.failed_attempts >= 4)
        gc.collect()  # an unclosed socket would raise ResourceWarning here (filterwarnings = error)
        assert len(os.listdir("/proc/self/fd")) <= fds_before + 2
    finally:
        await drv.close()
        await asyncio.wait_for(run, 2.0)
        server.close()
        await server.wait_closed()
