"""B12Driver against the simulated MCP over a real pty, on a sped-up clock (spec §9 "Driver")."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

import pytest
import structlog
from structlog.testing import CapturingLogger

from drivers.b12.driver import B12Driver, B12Settings
from drivers.b12.protocol import Cmd, DeviceCommand, Units
from drivers.base import BaseState
from drivers.clock import MonotonicClock
from drivers.link import LinkState
from drivers.sim.b12 import AxisMode, B12Sim
from drivers.sim.body import Body, Environment, OpenFloor, RectRoom, wrap_angle
from drivers.sim.serve import Faults, PtyServer, TcpServer

SCALE = 4.0  # clock seconds per real second
TA_WORKED = 1024 / 14000  # [m/s^2] gives `TA 400` as in the worked exchange


async def until(pred: Callable[[], bool], real_timeout: float = 10.0) -> None:
    """Poll `pred` on real time (the pty I/O is real)."""
    end = time.monotonic() + real_timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.002)


@dataclass
class Rig:
    clock: MonotonicClock
    body: Body
    sim: B12Sim
    server: PtyServer
    driver: B12Driver
    cap: CapturingLogger
    run_task: asyncio.Task[None]
    states: list[BaseState] = field(default_factory=list)
    links: list[LinkState] = field(default_factory=list)
    events: list[dict[str, object]] = field(default_factory=list)
    cmd: tuple[float, float] = (0.0, 0.0)

    def sent(self) -> list[DeviceCommand]:
        return [c for _, c in self.sim.commands]

    def count(self, cmd: Cmd, arg: int | None = None) -> int:
        return sum(1 for c in self.sent() if c.cmd is cmd and (arg is None or c.arg == arg))

    def warnings(self, event: str) -> int:
        return sum(1 for c in self.cap.calls if c.method_name == "warning" and c.kwargs.get("event") == event)

    async def ready(self) -> None:
        await until(lambda: self.driver.link_state is LinkState.READY and len(self.states) > 1)

    async def sleep(self, dt: float) -> None:
        await self.clock.sleep(dt)

    async def settle(self) -> None:
        n = len(self.states)
        await until(lambda: len(self.states) > n + 2 and all(not (s.v or s.omega) for s in self.states[-2:]))

    def local_odometry(self, origin: tuple[float, float, float]) -> tuple[float, float, float]:
        """The body's odometry pose in the frame of `origin` (the driver's frame at its first report)."""
        b = self.body
        dx, dy = b.odo_x - origin[0], b.odo_y - origin[1]
        c, s = math.cos(origin[2]), math.sin(origin[2])
        return dx * c + dy * s, -dx * s + dy * c, wrap_angle(b.odo_heading - origin[2])


@pytest.fixture
async def rigs() -> AsyncIterator[Callable[..., Any]]:
    """Build rigs (sim on a pty + driver running); closes everything afterwards."""
    made: list[tuple[Rig, asyncio.Task[None]]] = []

    async def make(env: Environment | None = None, sign: int = 1, sim_sign: int | None = None, **settings: Any) -> Rig:
        clock = MonotonicClock(scale=SCALE)
        body = Body(x=1.0, y=-0.5, heading=0.6, radius=0.15, env=env or OpenFloor())
        events: list[dict[str, object]] = []
        sim_units = Units(rotate_sign=sign if sim_sign is None else sim_sign)
        sim = B12Sim(clock, body, Faults(), units=sim_units, on_event=events.append)
        server = PtyServer(sim.session, sim.faults)
        path = await server.start()
        sim_task = asyncio.create_task(sim.run())
        cap = CapturingLogger()
        log = structlog.wrap_logger(
            cap, processors=[], wrapper_class=structlog.make_filtering_bound_logger(logging.DEBUG)
        )
        kw: dict[str, Any] = {"trans_accel": TA_WORKED, "rotate_sign": sign, "max_omega": 1.0}
        kw.update(settings)
        driver = B12Driver(B12Settings(port=path, **kw), clock=clock, logger=log)
        rig = Rig(clock, body, sim, server, driver, cap, asyncio.create_task(driver.run()), events=events)
        driver.subscribe(rig.states.append)
        # The daemon's control loop: locked to the reports, it calls drive() on every one.
        driver.subscribe(lambda s: driver.drive(*rig.cmd))
        driver.on_link_state(rig.links.append)
        made.append((rig, sim_task))
        return rig

    yield make
    for r, sim_task in made:
        await r.driver.close()
        r.run_task.cancel()
        sim_task.cancel()
        await asyncio.gather(r.run_task, sim_task, return_exceptions=True)
        await r.server.stop()


async def test_init_sequence_then_ready_and_status_stream(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs()
    await r.ready()
    assert [(c.cmd, c.arg) for c in r.sent()[:10]] == [
        (Cmd.HD, None), (Cmd.JD, 1), (Cmd.TA, 0x400), (Cmd.RA, 0x100), (Cmd.TV, 0), (Cmd.RV, 0),
        (Cmd.SD, 0xA0A72), (Cmd.SP, 0x20), (Cmd.WD, 0xC0), (Cmd.BV, None),
    ]  # fmt: skip
    assert r.links[:2] == [LinkState.CONNECTING, LinkState.READY]
    assert r.driver.sip_period == 0.125
    await until(lambda: len(r.states) > 12)
    s = r.states[-1]
    assert (s.x, s.y, s.heading, s.v, s.omega) == (0.0, 0.0, 0.0, 0.0, 0.0)  # starts at 0 on connection
    assert s.battery_v == pytest.approx(24.0) and s.motors_enabled and not s.stalled
    periods = [b.t - a.t for a, b in zip(r.states[-10:], r.states[-9:], strict=False)]
    assert sum(periods) / len(periods) == pytest.approx(0.125, rel=0.2)
    assert r.driver.rejected == 0 and r.sim.unknown_commands == 0
    # The watchdog is refreshed every cycle: far more often than a third of 0.75 s.
    await r.sleep(1.0)
    wd = [t for t, c in r.sim.commands if c.cmd is Cmd.WD]
    assert max(b - a for a, b in zip(wd[-6:], wd[-5:], strict=False)) <= 0.25


async def test_drive_forward_odometry_in_si(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs(trans_accel=0.3)
    await r.ready()
    origin = (r.body.odo_x, r.body.odo_y, r.body.odo_heading)
    r.cmd = (0.2, 0.0)
    await r.sleep(3.0)
    moving = r.states[-1]
    assert moving.v == pytest.approx(0.2, abs=0.005) and moving.x > 0.3
    r.cmd = (0.0, 0.0)
    await r.settle()
    s = r.states[-1]
    ex, ey, eth = r.local_odometry(origin)
    assert ex > 0.4
    assert s.x == pytest.approx(ex, abs=0.03) and abs(s.y) < 0.02 and abs(s.heading) < 0.01
    assert abs(ey) < 1e-9 and abs(eth) < 1e-9
    # drive() is called every cycle (8 Hz) but resends only what changed, plus the whole set-point
    # once per resend_period (1 s): about 3 s of driving is 3-4 sends, not 24.
    assert 1 <= r.count(Cmd.TV, 2800) <= 5 and 1 <= r.count(Cmd.T_FWD) <= 5 and r.count(Cmd.TH) >= 2


@pytest.mark.parametrize("sign", [1, -1])
async def test_positive_omega_turns_counter_clockwise(rigs: Callable[..., Any], sign: int) -> None:
    r: Rig = await rigs(sign=sign)
    await r.ready()
    origin = (r.body.odo_x, r.body.odo_y, r.body.odo_heading)
    r.cmd = (0.0, 0.5)
    await r.sleep(2.0)
    assert r.states[-1].omega == pytest.approx(0.5, abs=0.02)
    r.cmd = (0.0, 0.0)
    await r.settle()
    _, _, eth = r.local_odometry(origin)
    assert eth > 0.7  # the body really turned counter-clockwise in the world
    assert r.states[-1].heading == pytest.approx(eth, abs=0.02)
    # R+ is clockwise on a normal base; a base that turns backwards needs R+ for +omega.
    assert 1 <= r.count(Cmd.R_NEG if sign == 1 else Cmd.R_POS) <= 4  # refreshed once per second
    assert r.count(Cmd.R_POS if sign == 1 else Cmd.R_NEG) == 0


async def test_mismatched_rotate_sign_reads_backwards(rigs: Callable[..., Any]) -> None:
    """The flag matters: a base that turns backwards driven with the default sign turns clockwise."""
    r: Rig = await rigs(sign=1, sim_sign=-1)
    await r.ready()
    origin = (r.body.odo_x, r.body.odo_y, r.body.odo_heading)
    r.cmd = (0.0, 0.5)
    await r.sleep(1.5)
    r.cmd = (0.0, 0.0)
    await r.settle()
    _, _, eth = r.local_odometry(origin)
    assert eth < -0.3 and r.states[-1].heading == pytest.approx(-eth, abs=0.02)


async def test_arc_odometry_matches_body(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs(trans_accel=0.3)
    await r.ready()
    origin = (r.body.odo_x, r.body.odo_y, r.body.odo_heading)
    r.cmd = (0.25, 0.6)
    await r.sleep(3.0)
    r.cmd = (0.0, 0.0)
    await r.settle()
    s = r.states[-1]
    ex, ey, eth = r.local_odometry(origin)
    assert ey > 0.2 and eth > 1.0  # a left turn
    assert s.x == pytest.approx(ex, abs=0.03) and s.y == pytest.approx(ey, abs=0.03)
    assert s.heading == pytest.approx(eth, abs=0.01)


async def test_watchdog_fires_when_host_goes_silent(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs()
    await r.ready()
    r.cmd = (0.15, 0.3)
    await until(lambda: r.sim.trans.vel > 1000)
    r.run_task.cancel()  # the host hangs: no more WD refreshes, port still open
    await asyncio.gather(r.run_task, return_exceptions=True)
    await until(lambda: r.sim.watchdog_fired == 1)
    t_last_wd = max(t for t, c in r.sim.commands if c.cmd is Cmd.WD)
    t_fired = next(e for e in r.events if e["event"] == "watchdog")["t"]
    assert isinstance(t_fired, float) and 0.74 <= t_fired - t_last_wd <= 0.75 + 0.15  # WD C0 = 0.75 s
    assert r.sim.trans.mode is AxisMode.LIMP and r.sim.rot.mode is AxisMode.LIMP
    await r.sleep(0.1)
    assert r.body.v == 0.0 and r.body.omega == 0.0


async def test_link_loss_detected_ki_and_reconnect(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs()
    await r.ready()
    r.cmd = (0.2, 0.0)
    await r.sleep(1.5)
    x_before = r.states[-1].x
    r.sim.faults.mute = True  # the base stops talking; it still hears us
    t0 = r.clock.now()
    await until(lambda: r.driver.link_state is LinkState.FAULT)
    assert r.clock.now() - t0 < 0.9  # > 3 missed periods of 0.125 s, plus one driver cycle
    await until(lambda: r.count(Cmd.KI) >= 1)
    assert r.sim.trans.mode is AxisMode.LIMP  # the KI attempt reached the base
    await r.sleep(2.0)  # a few failed handshakes while muted
    r.sim.faults.mute = False
    await until(lambda: r.driver.link_state is LinkState.READY)
    assert r.driver.reconnects == 1
    assert r.warnings("b12 link lost") == 1 and r.warnings("b12 connect failed") <= 1
    n_fault = r.links.count(LinkState.FAULT)
    assert r.links[:3] == [LinkState.CONNECTING, LinkState.READY, LinkState.FAULT] and n_fault >= 2
    # Odometry continues across the reconnect (the MCP kept integrating; the body has stopped).
    await until(lambda: r.states[-1].t > r.clock.now() - 0.2)
    assert r.states[-1].x >= x_before and r.states[-1].x < x_before + 0.2
    # After a link loss the motors stay limp until enabled again.
    assert not r.states[-1].motors_enabled and not r.driver.motors_enabled
    n_tplus = r.count(Cmd.T_FWD)
    await r.sleep(0.5)
    assert r.count(Cmd.T_FWD) == n_tplus
    r.driver.enable_motors(True)
    await until(lambda: r.count(Cmd.T_FWD) == n_tplus + 1)
    await until(lambda: r.states[-1].v > 0.05 and r.states[-1].motors_enabled)


async def test_unplugged_port_logs_once_and_backs_off(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs(reconnect_initial=0.25, reconnect_max=1.0)
    await r.ready()
    r.sim.faults.unplugged = True
    await until(lambda: r.driver.link_state is LinkState.FAULT)
    await r.sleep(6.0)
    attempts = r.count(Cmd.HD)  # zero: nothing reaches an unplugged base
    assert attempts == 1
    opens = r.links.count(LinkState.CONNECTING)
    # Backoff 0.25, 0.5, 1, 1, ... plus a handshake (1 s) each: a handful, not dozens.
    assert 3 <= opens <= 8
    assert r.warnings("b12 link lost") == 1 and r.warnings("b12 connect failed") == 0  # logged once
    r.sim.faults.unplugged = False
    await until(lambda: r.driver.link_state is LinkState.READY)


async def test_first_connection_to_a_silent_base_warns_once(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs(reconnect_initial=0.25, reconnect_max=0.5)
    r.sim.faults.mute = True
    await r.sleep(4.0)
    assert LinkState.READY not in r.links and r.links.count(LinkState.CONNECTING) >= 3
    assert r.links.count(LinkState.DISCONNECTED) >= 2  # never ready: failures are not FAULT
    assert r.warnings("b12 connect failed") == 1
    r.sim.faults.mute = False
    await r.ready()
    assert r.driver.motors_enabled and r.driver.reconnects == 0


async def test_enable_motors_false_is_ki_true_repowers_on_motion(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs()
    await r.ready()
    r.cmd = (0.1, 0.0)
    await until(lambda: r.states[-1].v > 0.05)
    r.driver.enable_motors(False)
    await until(lambda: r.sim.trans.mode is AxisMode.LIMP and r.sim.rot.mode is AxisMode.LIMP)
    await until(lambda: not r.states[-1].motors_enabled and r.states[-1].v == 0.0)
    n = len(r.sent())
    await r.sleep(0.5)
    assert {c.cmd for c in r.sent()[n:]} <= {Cmd.WD, Cmd.BV}  # drive() is ignored while limp
    r.driver.stop()  # a stop on a limp base keeps it limp
    await until(lambda: r.count(Cmd.KI) == 2)
    assert r.sim.trans.mode is AxisMode.LIMP
    r.driver.enable_motors(True)
    await until(lambda: r.sim.trans.mode is AxisMode.CONTINUOUS)
    await until(lambda: r.states[-1].motors_enabled and r.states[-1].v > 0.05)


async def test_stop_halts_and_stall_is_reported(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs(env=RectRoom(-1.0, -2.0, 1.5, 2.0), trans_accel=0.3)
    await r.ready()
    r.cmd = (0.3, 0.0)  # heading 0.6 rad from (1, -0.5): the wall at x = 1.5 is ~0.4 m ahead
    await until(lambda: r.states[-1].stalled, real_timeout=10.0)
    assert r.body.x <= 1.35 + 1e-9
    r.cmd = (0.0, 0.0)
    r.driver.stop()
    await until(lambda: not r.states[-1].stalled and r.states[-1].v == 0.0)
    # halted (a refreshed TH may have just re-entered HALT at zero speed) and not driving
    assert r.sim.trans.mode in (AxisMode.IDLE, AxisMode.HALT) and r.sim.trans.vel == 0.0


async def test_clean_close(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs()
    await r.ready()
    r.cmd = (0.1, 0.2)
    await until(lambda: r.states[-1].v > 0.05)
    t = time.monotonic()
    await r.driver.close()
    assert time.monotonic() - t < 0.6
    tail = [(c.cmd, c.arg) for c in r.sent()[-5:]]
    assert tail[:4] == [(Cmd.TH, None), (Cmd.RH, None), (Cmd.SP, 0), (Cmd.WD, 0)] and tail[4][0] is Cmd.UM
    assert r.driver.link_state is LinkState.DISCONNECTED and r.run_task.done()
    await r.driver.close()  # idempotent
    n = r.sim.reports_sent
    await r.sleep(2.0)
    assert r.sim.reports_sent == n and r.sim.watchdog_fired == 0
    assert r.body.v == 0.0 and r.body.omega == 0.0


async def test_close_is_bounded_when_the_base_is_silent(rigs: Callable[..., Any]) -> None:
    r: Rig = await rigs()
    await r.ready()
    r.sim.faults.mute = True
    t = time.monotonic()
    await r.driver.close()
    assert time.monotonic() - t < 1.2
    assert r.count(Cmd.WD, 0) == 1 and r.run_task.done()


async def test_tcp_port_closed_under_us_reconnects() -> None:
    """Over `socket://` (TcpServer, a session per connection) a dropped connection is `on_lost`."""
    clock = MonotonicClock(scale=SCALE)
    sim = B12Sim(clock, Body())
    server = TcpServer(sim.session, sim.faults)
    port = await server.start()
    sim_task = asyncio.create_task(sim.run())
    settings = B12Settings(port=f"socket://127.0.0.1:{port}", reconnect_initial=0.25)
    driver = B12Driver(settings, clock=clock)
    links: list[LinkState] = []
    driver.on_link_state(links.append)
    run = asyncio.create_task(driver.run())
    try:
        await until(lambda: driver.link_state is LinkState.READY)
        server.drop_connections()
        await until(lambda: LinkState.FAULT in links)
        await until(lambda: driver.link_state is LinkState.READY and server.connections == 2)
        assert driver.reconnects == 1 and sum(1 for _, c in sim.commands if c.cmd is Cmd.HD) == 2
    finally:
        await driver.close()
        run.cancel()
        sim_task.cancel()
        await asyncio.gather(run, sim_task, return_exceptions=True)
        await server.stop()
    assert driver.link_state is LinkState.DISCONNECTED
