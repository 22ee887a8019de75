"""ArcosDriver corner cases against a hand-scripted robot on a real pty, plus keep-alive cadence."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import pytest
import structlog
from structlog.testing import CapturingLogger

from drivers.arcos import protocol as p
from drivers.arcos.driver import ArcosDriver, ArcosSettings
from drivers.arcos.params import UnknownRobotError
from drivers.clock import FakeClock, MonotonicClock
from drivers.link import LinkState
from drivers.sim.body import Body
from drivers.sim.pioneer import PioneerSim
from drivers.sim.serve import PtyServer


async def until(pred: Callable[[], bool], real_timeout: float = 5.0) -> None:
    """Poll `pred` on real time (the I/O is real)."""
    end = time.monotonic() + real_timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.002)


def make_logger() -> tuple[Any, CapturingLogger]:
    cap = CapturingLogger()
    wrapper = structlog.make_filtering_bound_logger(logging.DEBUG)
    return structlog.wrap_logger(cap, processors=[], wrapper_class=wrapper), cap


C = p.Command
SCALE = 10.0


class Scripted:
    """A minimal robot: answers the handshake as configured, logs every command with its time."""

    def __init__(
        self,
        send: Callable[[bytes], None],
        clock: MonotonicClock,
        subclass: str = "p2dx",
        config: bool = True,
        wrong_sync1_once: bool = False,
        start_open: bool = False,
        ignore_enables: int = 0,
    ) -> None:
        self._send, self.clock = send, clock
        self.subclass, self.config, self.wrong_once = subclass, config, wrong_sync1_once
        self.dec = p.CommandDecoder()
        self.log: list[tuple[float, p.CommandPacket]] = []
        self.synced = False
        self.open = start_open
        self.ignore_enables = ignore_enables  # lost ENABLE commands (-1: motors never enable)
        self.motors = False
        self.logs = CapturingLogger()  # the driver's log, set by the fixture

    def receive(self, data: bytes) -> None:
        self.dec.receive_data(data)
        for cmd in self.dec.events():
            self.log.append((self.clock.now(), cmd))
            self._handle(cmd)

    def _handle(self, cmd: p.CommandPacket) -> None:
        c = cmd.cmd
        if self.open:
            if c == C.CLOSE:
                self.open = self.synced = False
            elif c == C.ENABLE and isinstance(cmd.arg, int):
                if self.ignore_enables:
                    self.ignore_enables -= self.ignore_enables > 0
                else:
                    self.motors = bool(cmd.arg)
            elif c == C.CONFIG and self.config:
                cfg = p.ConfigPac("Pioneer", self.subclass, trans_vel_top=400, rot_vel_top=50, n_fields=8)
                self._send(p.encode_config(cfg))
            return
        if c == 1 and self.synced:
            self.open = True
        elif c == 1 and self.wrong_once:
            self.wrong_once = False
            self._send(p.encode_sync_reply(0))  # wrong reply id
        elif c in (0, 1):
            self._send(p.encode_sync_reply(c))
        elif c == 2:
            self._send(p.encode_sync2_reply("scripted", "Pioneer", self.subclass))
            self.synced = True

    def close(self) -> None:
        pass

    def sip(self) -> None:
        if self.open:
            self._send(p.encode_sip(p.Sip(0x32, 0, 0, 0, 0, 0, 120, 0, 0, int(self.motors), 0)))

    def ids(self) -> list[int]:
        return [c.cmd for _, c in self.log]

    def args(self, cmd: int) -> list[Any]:
        return [c.arg for _, c in self.log if c.cmd == cmd]


@contextlib.asynccontextmanager
async def scripted(**kw: Any) -> AsyncIterator[tuple[Scripted, ArcosDriver, asyncio.Task[None]]]:
    clock = MonotonicClock(scale=SCALE)
    drv_kw = kw.pop("drv_kw", {})
    robots: list[Scripted] = []

    def factory(send: Callable[[bytes], None]) -> Scripted:
        robots.append(Scripted(send, clock, **kw))
        return robots[-1]

    server = PtyServer(factory)
    path = await server.start()

    async def sips() -> None:
        while True:
            await clock.sleep(0.1)
            robots[0].sip()

    sip_task = asyncio.create_task(sips())
    log, cap = make_logger()
    robots[0].logs = cap
    drv = ArcosDriver(ArcosSettings(port=path, **drv_kw), clock, logger=log)
    run = asyncio.create_task(drv.run())
    try:
        yield robots[0], drv, run
    finally:
        await drv.close()
        if not run.done():
            await asyncio.wait_for(run, 2.0)
        sip_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await sip_task
        await server.stop()


def ready(drv: ArcosDriver) -> Callable[[], bool]:
    return lambda: drv.link_state is LinkState.READY


async def configured(robot: Scripted, drv: ArcosDriver) -> None:
    """READY, and the robot has read the whole start-up sequence (SONAR is its last command)."""
    await until(ready(drv))
    await until(lambda: C.SONAR in robot.ids())


async def test_wrong_sync_reply_restarts_from_sync0() -> None:
    async with scripted(wrong_sync1_once=True) as (robot, drv, _):
        await configured(robot, drv)
        assert robot.ids()[:6] == [0, 1, 0, 1, 2, C.OPEN]
        info = drv.info
        assert info is not None and info.name == "scripted"


async def test_robot_still_open_gets_close_then_resync() -> None:
    async with scripted(start_open=True) as (robot, drv, _):
        await configured(robot, drv)
        ids = robot.ids()
        # SYNC0 is a PULSE to an open robot; SIPs keep coming, so the driver sends CLOSE and starts over
        assert ids[: ids.index(C.CLOSE) + 5] == [*[0] * ids.index(C.CLOSE), C.CLOSE, 0, 1, 2, C.OPEN]


async def test_short_config_limits_and_no_config_fallback() -> None:
    async with scripted() as (robot, drv, _):
        await configured(robot, drv)
        info = drv.info
        assert info is not None and info.config is not None and info.config.n_fields == 8
        assert robot.args(C.SETV) == [400] and robot.args(C.SETRV) == [50]  # capped by the Top values
        assert robot.args(C.SETA) == [300, -300] and robot.args(C.SETRA) == [100, -100]
        assert robot.args(C.SONAR) == [1] and C.ENABLE not in robot.ids()
    async with scripted(config=False, drv_kw={"max_v": 3.0, "max_omega": 10.0}) as (robot, drv, _):
        await configured(robot, drv)
        info = drv.info
        assert info is not None and info.config is None
        t_config = next(t for t, c in robot.log if c.cmd == C.CONFIG)
        t_setv = next(t for t, c in robot.log if c.cmd == C.SETV)
        assert t_setv - t_config >= 1.0  # waited the full CONFIGpac timeout
        assert robot.args(C.SETV) == [2200] and robot.args(C.SETRV) == [500]  # the p2dx table's maxima
        drv.drive(10.0, -20.0)
        await until(lambda: C.VEL in robot.ids())
        assert robot.args(C.VEL) == [2200] and robot.args(C.RVEL) == [-500]


async def test_unknown_subclass_is_a_clear_error_and_override_works() -> None:
    async with scripted(subclass="hovercraft") as (robot, _drv, run):
        with pytest.raises(UnknownRobotError, match="hovercraft"):
            await asyncio.wait_for(run, 3.0)
        await until(lambda: robot.ids() == [0, 1, 2, C.CLOSE])  # SYNC2 answered, then refused with CLOSE
    async with scripted(subclass="hovercraft", drv_kw={"subclass": "p3dx"}) as (_robot, drv, _):
        await until(ready(drv))
        info = drv.info
        assert info is not None and info.subclass == "hovercraft" and info.params.dist_conv == 0.485


async def test_reset_packet_is_a_link_loss() -> None:
    async with scripted() as (robot, drv, _):
        await until(ready(drv))
        robot._send(p.encode_reset())
        await until(lambda: drv.link_state is LinkState.FAULT)
        await until(ready(drv))
        assert drv.counters.link_losses == 1 and drv.counters.reconnects == 1


async def test_drive_clamps_and_guards_nan_enable_before_ready() -> None:
    async with scripted(drv_kw={"max_v": 0.5, "max_omega": math.radians(30)}) as (robot, drv, _):
        drv.enable_motors(True)  # asked before READY: sent once READY
        await until(ready(drv))
        await until(lambda: C.ENABLE in robot.ids())
        assert robot.args(C.ENABLE) == [1]
        drv.drive(2.0, -1.0)
        drv.drive(float("nan"), float("inf"))
        drv.stop()
        await until(lambda: len(robot.args(C.VEL)) == 3)
        assert robot.args(C.VEL) == [400, 0, 0] and robot.args(C.RVEL) == [-30, 0, 0]


def test_settings_validation() -> None:
    with pytest.raises(ValueError, match="sip_timeout"):
        ArcosSettings(port="/dev/null", sip_timeout=0)
    with pytest.raises(ValueError, match="sync_attempts"):
        ArcosSettings(port="/dev/null", sync_attempts=0)


@pytest.mark.parametrize("driving", [True, False])
async def test_keepalive_cadence(driving: bool) -> None:
    """VEL+RVEL re-sent every 0.4 s when the set-point is unchanged, else PULSE every 0.5 s.

    Real pty I/O, fake time: the clock moves one SIP cycle at a time and the test waits (real
    time) until both ends have handled everything, so the timings below are exact.
    """
    clock = FakeClock()
    sim = PioneerSim(clock, Body(), watchdog=5.0)
    rx: list[tuple[float, int]] = []

    def factory(send: Callable[[bytes], None]) -> Any:
        s = sim.session(send)
        inner = s.receive
        dec = p.CommandDecoder()  # one for the stream: a pty read may end inside a packet

        def receive(data: bytes) -> None:
            dec.receive_data(data)
            rx.extend((clock.now(), c.cmd) for c in dec.events())
            inner(data)

        s.receive = receive  # type: ignore[method-assign]
        return s

    server = PtyServer(factory)
    path = await server.start()
    sim_task = asyncio.create_task(sim.run())
    await asyncio.sleep(0)
    log, _ = make_logger()
    drv = ArcosDriver(ArcosSettings(port=path), clock, logger=log)
    states: list[object] = []

    def on_state(st: object) -> None:
        states.append(st)
        if driving:
            drv.drive(0.1, 0.0)

    drv.subscribe(on_state)
    run = asyncio.create_task(drv.run())
    try:
        await until(ready(drv))  # the handshake needs no clock time: replies wake the driver
        session = sim.sessions[0]
        for _ in range(30):
            await clock.advance(0.1 + 1e-9)
            await until(lambda: len(states) == sim.sips_sent)
            await until(lambda: session.commands == drv.counters.packets_sent)
        window = [(t, c) for t, c in rx if t > 0.05]
        cmds = {c for _, c in window}
        if driving:
            vel_t = [t for t, c in window if c == C.VEL]
            assert C.PULSE not in cmds
            # a new set-point goes out twice (first two SIPs), then again every 0.4 s
            assert [round(b - a, 6) for a, b in itertools.pairwise(vel_t)] == [0.1] + [0.4] * (len(vel_t) - 2)
            assert len(vel_t) == 9
        else:
            pulse_t = [t for t, c in window if c == C.PULSE]
            assert cmds == {C.PULSE}
            assert all(0.49 <= b - a <= 0.51 for a, b in itertools.pairwise(pulse_t))
            # none missing to the window's end (3.0 s); the first comes within a pulse period, its
            # phase (0.50 or 0.51) set by when the handshake's last packet went out
            assert pulse_t[0] <= 0.56 and len(pulse_t) == int((3.0 - pulse_t[0]) / 0.5 + 1e-6) + 1
    finally:
        await drv.close()
        await asyncio.wait_for(run, 2.0)
        sim_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await sim_task
        await server.stop()


async def test_cancelled_run_still_stops_the_robot() -> None:
    async with scripted() as (robot, drv, run):
        await configured(robot, drv)
        drv.enable_motors(True)
        drv.drive(0.2, 0.0)
        run.cancel()
        with pytest.raises(asyncio.CancelledError):
            await run  # cancellation is never swallowed
        await until(lambda: (C.ENABLE, 0) in [(c.cmd, c.arg) for _, c in robot.log])
        await until(lambda: robot.ids()[-1] == C.CLOSE)
        tail = [(c.cmd, c.arg) for _, c in robot.log][-4:]
        assert tail == [(C.VEL, 0), (C.RVEL, 0), (C.ENABLE, 0), (C.CLOSE, None)]


async def test_enable_resent_until_the_sips_confirm_it() -> None:
    async with scripted(ignore_enables=2) as (robot, drv, _):
        await configured(robot, drv)
        drv.enable_motors(True)
        await until(lambda: robot.motors)
        assert robot.args(C.ENABLE) == [1, 1, 1]  # two were lost
        await until(lambda: drv.last_state is not None and drv.last_state.motors_enabled)
        drv.enable_motors(False)
        await until(lambda: not robot.motors)
        assert robot.args(C.ENABLE) == [1, 1, 1, 0]


async def test_enable_gives_up_and_warns_when_motors_stay_off() -> None:
    async with scripted(ignore_enables=-1) as (robot, drv, _):  # e.g. the STOP button is pressed
        await configured(robot, drv)
        drv.enable_motors(True)
        await until(lambda: len(robot.args(C.ENABLE)) == 4)
        await until(lambda: any(c.kwargs.get("event") == "motors did not follow ENABLE" for c in robot.logs.calls))
        await drv._clock.sleep(1.0)
        assert robot.args(C.ENABLE) == [1, 1, 1, 1] and not robot.motors  # no fifth try
