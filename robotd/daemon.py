"""The daemon: one TaskGroup owns every task; signals stop the robot safely and exit 0.

Start-up: simulated devices (if any port is sim://), base, pan-tilt, camera, Zenoh, the control
loop and the look-think-drive cycle. Shutdown (SIGTERM/SIGINT): zero velocity, motors off,
CLOSE, final status, exit within `SHUTDOWN_GRACE`; a second signal exits at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import time
from collections.abc import Callable
from typing import Any

import zenoh

from drivers.base import BaseDriver, BaseState
from drivers.clock import Clock, MonotonicClock
from drivers.link import LinkState
from robotd import __version__, payloads
from robotd.bus import Bus, dumps
from robotd.commands import (
    CommandError,
    GoalCmd,
    Limits,
    ModeCmd,
    MotorsCmd,
    PtuCmd,
    StopCmd,
    VelCmd,
    parse_command,
    source_of,
)
from robotd.config import Config, ConfigError
from robotd.configload import to_dict
from robotd.control import ControlLoop, ControlState
from robotd.cycle import Cycle, load_state, save_state
from robotd.devices import Devices, open_devices
from robotd.logs import get_logger
from robotd.methods import make_methods, make_planner
from robotd.persist import StateError, StateStore
from robotd.sdnotify import Notifier

SHUTDOWN_GRACE = 1.5  # [s] for stopping the robot and closing every link; the unit allows 2 s in all
BASE_CLOSE_GRACE = 1.0  # [s] of it for the base: stop, motors off, CLOSE
STATUS_PERIOD = 0.1  # [s] state/status is sent with the SIPs but at most this often
PATH_PERIOD = 1.0  # [s] map/path is sent at most this often (when the robot moved)
# Test-only: with ROBOTD_DEBUG_HANG_ON_SIGUSR1=1, SIGUSR1 blocks the loop thread for
# ROBOTD_DEBUG_HANG_SECONDS (default 3600) to prove the systemd watchdog restarts a hung daemon.
DEBUG_HANG_ENV = "ROBOTD_DEBUG_HANG_ON_SIGUSR1"
MAX_NESTING = 8  # commands are flat JSON objects; more brackets than this is an attack or a bug
NOTE_QUIET = 1.0  # [s] repeats of a refusal/clamp of one command within this are counted, not each sent


def _jpeg_job(image: Any, width: int) -> Callable[[], bytes]:
    return lambda: payloads.jpeg(image, width)


class Daemon:
    def __init__(self, cfg: Config, clock: Clock | None = None, notifier: Notifier | None = None) -> None:
        self.cfg = cfg
        self.clock = clock or MonotonicClock(cfg.sim.time_scale if cfg.uses_sim else 1.0)
        self.notifier = notifier or Notifier()
        self.log = get_logger("robotd", robot=cfg.robot.name)
        self.stop_event = asyncio.Event()
        self.bus = Bus(cfg.zenoh, cfg.robot.name)
        self.devices: Devices | None = None
        self.control: ControlLoop | None = None
        self.cycle: Cycle | None = None
        self.on_ready: Callable[[Daemon], None] | None = None  # eval and tests hook in here
        self.goal: tuple[float, float] | None = None
        self.events_sent = 0
        self._last_status = -math.inf
        self._signals = 0
        self._started = time.time()
        self.trail = payloads.Trail()  # map/path: the recent odometry path
        self._trail_sent = -math.inf
        self._base_ready_at = -math.inf  # [clock s] when the base link last became READY
        self._camera_ok_at = -math.inf  # [clock s] when the camera last became ok
        self._notes: dict[tuple[str, str], tuple[float, int]] = {}  # (kind, command) -> (sent at, suppressed)
        self._limits: tuple[object, Config, Limits] | None = None

    # --- events -------------------------------------------------------------------------------
    def event(self, kind: str, data: dict[str, Any] | None = None, level: str = "info") -> None:
        """Log once and publish on robotd/<robot>/events."""
        data = data or {}
        getattr(self.log, level)(kind, **data)
        payload = {"schema": 1, "t": round(self.clock.now(), 4), "wall": time.time(), **data, "kind": kind}
        try:
            self.bus.put("events", dumps(payload))
            self.events_sent += 1
        except Exception as exc:
            self.log.debug("event_publish_failed", error=repr(exc))

    # --- commands -----------------------------------------------------------------------------
    def limits(self) -> Limits:
        ptu = self.devices.ptu if self.devices else None
        lim = getattr(ptu, "limits", None) if ptu is not None else None
        cached = self._limits
        if cached is not None and cached[0] is lim and cached[1] is self.cfg:
            return cached[2]  # per command, so kept until the unit reports new limits
        pan = tilt = None
        if lim is not None:
            pan, tilt = (lim.pan.min, lim.pan.max), (lim.tilt.min, lim.tilt.max)
        out = Limits(self.cfg.base.max_v, self.cfg.base.max_omega, pan, tilt)
        self._limits = (lim, self.cfg, out)
        return out

    def _note(self, kind: str, data: dict[str, Any], level: str = "warning") -> None:
        """An event about one command, rate-limited: a flood of bad commands must not flood the log."""
        key = (kind, str(data.get("command", ""))[:64])
        now = time.monotonic()
        sent, suppressed = self._notes.get(key, (-math.inf, 0))
        if now - sent < NOTE_QUIET:
            self._notes[key] = (sent, suppressed + 1)
            return
        if len(self._notes) > 64:  # command names come from the network: keep the table small
            self._notes = {k: v for k, v in self._notes.items() if now - v[0] < NOTE_QUIET}
        self._notes[key] = (now, 0)
        self.event(kind, {**data, "suppressed": suppressed} if suppressed else data, level)

    def _refuse(self, name: str, reason: str) -> None:
        self._note("command_refused", {"command": name, "reason": reason})

    def on_command(self, key: str, payload: bytes) -> None:
        name = key.removeprefix("cmd/")
        allowed = self.cfg.zenoh.allowed_sources
        if payload.count(b"[") + payload.count(b"{") > MAX_NESTING:  # C-speed; json.loads would recurse
            self._refuse(name, "nested too deeply")
            return
        try:
            if allowed and source_of(payload) not in allowed:
                self._refuse(name, "source not allowed")
                return
            cmd = parse_command(name, payload, self.limits())
        except CommandError as exc:
            self._refuse(name, str(exc))
            return
        except (RecursionError, ValueError, TypeError) as exc:  # e.g. "[[[[..." nested past the parser's depth
            self._refuse(name, f"unparseable: {type(exc).__name__}")
            return
        ctl, dev = self.control, self.devices
        if ctl is None or dev is None:
            return
        moves = isinstance(cmd, VelCmd) or (isinstance(cmd, ModeCmd) and cmd.mode != "idle")
        if (moves or (isinstance(cmd, MotorsCmd) and cmd.enable)) and dev.base.link_state is not LinkState.READY:
            # Not queued for later: after a link loss motors come back only on a command sent then.
            self._refuse(name, f"base link {dev.base.link_state.value}")
            return
        if isinstance(cmd, VelCmd):
            if cmd.clamped:
                self._note("command_clamped", {"command": name, "v": cmd.v, "omega": cmd.omega}, "info")
            ctl.set_velocity(cmd.v, cmd.omega)
        elif isinstance(cmd, StopCmd):
            ctl.stop("stop command")
        elif isinstance(cmd, ModeCmd):
            if cmd.mode == "auto" and self.goal is None and not self.cfg.planning.detect_goal:
                self._refuse(name, "auto mode needs a goal (cmd/goal)")
                return
            cyc = self.cycle
            if cmd.mode in ("auto", "explore") and (
                cyc is None or dev.camera is None or not cyc.methods or cyc.planner is None
            ):
                self._refuse(name, f"{cmd.mode} needs a camera, mapping.methods and a planner")
                return
            ctl.set_mode(cmd.mode)
        elif isinstance(cmd, GoalCmd):
            self.goal = (cmd.x, cmd.y)
            if self.cycle is not None:
                self.cycle.set_goal(cmd.x, cmd.y)
            self.event("goal", {"x": cmd.x, "y": cmd.y})
        elif isinstance(cmd, MotorsCmd):
            ctl.enable_motors(cmd.enable)
            self.event("motors", {"enable": cmd.enable})
        elif isinstance(cmd, PtuCmd):
            self._spawn_ptu_move(cmd.pan, cmd.tilt)

    def _spawn_ptu_move(self, pan: float, tilt: float) -> None:
        ptu = self.devices.ptu if self.devices else None
        if ptu is None:
            return

        async def move() -> None:
            try:
                await ptu.move_to(pan, tilt, wait=False)
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                self.event("ptu_error", {"error": str(exc)}, "warning")

        task = asyncio.get_running_loop().create_task(move(), name="ptu-move")
        self._bg.add(task)
        task.add_done_callback(self._bg.discard)

    # --- per cycle ----------------------------------------------------------------------------
    def on_cycle(self, st: BaseState, cs: ControlState) -> None:
        self.bus.put_json("state/pose", payloads.pose(st))
        now = self.clock.now()
        if now - self._last_status >= STATUS_PERIOD * 0.9:
            self._last_status = now
            status = self.status(st, cs)
            data = dumps(status)
            self.bus.put("state/status", data)
            self.bus.set_snapshot("status", data)
            ptu = self.devices.ptu if self.devices else None
            if ptu is not None:
                self.bus.put_json("state/ptu", payloads.ptu(ptu.state, ptu.limits))
        self.trail.add(st.t, st.x, st.y, st.heading)
        if self.trail.dirty and now - self._trail_sent >= PATH_PERIOD:
            self._trail_sent = now
            self.bus.put_heavy("map/path", self._path_payload)

    def _path_payload(self) -> bytes:
        """Heavy-publisher thread: encode the path once for the put and the queryable."""
        data = self.trail.payload()
        self.bus.set_snapshot("map/path", data)
        return data

    def status(self, st: BaseState | None = None, cs: ControlState | None = None) -> dict[str, Any]:
        dev = self.devices
        base = dev.base if dev else None
        st = st or (base.last_state if base else None)
        cs = cs or (self.control.state if self.control else None)
        links: dict[str, str] = {}
        if dev is not None:
            links["base"] = dev.base.link_state.value
            if dev.ptu is not None:
                links["ptu"] = dev.ptu.state.link_state.value
            if dev.camera is not None:
                links["camera"] = dev.camera_state
        ctl = self.control
        return {
            "schema": 1,
            "t": round(self.clock.now(), 4),
            "robot": self.cfg.robot.name,
            "version": __version__,
            "mode": cs.mode if cs else "idle",
            "links": links,
            "battery_v": round(st.battery_v, 2) if st else None,
            "motors_enabled": st.motors_enabled if st else False,
            "stalled": st.stalled if st else False,
            "estop": st.estop if st else False,
            "sonar": [None if r is None else round(r, 3) for r in st.sonar] if st else [],
            "commanded": {"v": round(cs.commanded[0], 4), "omega": round(cs.commanded[1], 4)} if cs else None,
            "veto": cs.veto if cs else "",
            "paused": cs.paused if cs else "",
            "goal": list(self.cycle.goal) if self.cycle and self.cycle.goal else None,
            "cycle": {
                "period_ms": ctl.period.summary() if ctl else {},
                "compute_ms": ctl.compute.summary() if ctl else {},
                "count": cs.cycles if cs else 0,
            },
            "uptime_s": round(time.time() - self._started, 1),
        }

    # --- tasks --------------------------------------------------------------------------------
    async def _watchdog(self) -> None:
        period = self.notifier.watchdog_period()
        if period is None:
            return
        grace = self.cfg.control.watchdog_grace + self.cfg.control.sip_timeout
        withheld = False
        while True:
            await asyncio.sleep(period)
            ctl, dev = self.control, self.devices
            since = 0.0
            if ctl is not None and dev is not None and dev.base.link_state is LinkState.READY:
                # The loop thread runs (we are here); with the base READY the control loop must
                # have ticked recently too. A base that is away does not stop the feeding: a
                # restart would not bring it back, the reconnect loop does.
                since = self.clock.now() - max(ctl.state.last_tick, self._base_ready_at)
            if since <= grace * self.clock.scale:
                self.notifier.watchdog()
                if withheld:
                    withheld = False
                    self.event("watchdog_fed", {})
            elif not withheld:
                withheld = True
                self.event("watchdog_withheld", {"since_tick": round(since, 3)}, "error")

    async def _thumbnails(self) -> None:
        dev = self.devices
        if dev is None or dev.camera is None:
            return
        cam = self.cfg.camera
        while True:
            await self.clock.sleep(cam.thumbnail_period)
            frame = dev.camera.latest()
            if frame is None:
                continue
            self.bus.put_heavy("camera/jpeg", _jpeg_job(frame.image, cam.thumbnail_width))

    def _install_signals(self) -> None:
        loop = asyncio.get_running_loop()

        def handler(signame: str) -> None:
            self._signals += 1
            if self._signals > 1:
                self.log.warning("forced_exit", signal=signame)
                os._exit(1)
            self.log.info("shutdown_requested", signal=signame)
            self.stop_event.set()

        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, handler, sig.name)
        if os.environ.get(DEBUG_HANG_ENV) == "1":
            loop.add_signal_handler(signal.SIGUSR1, self._debug_hang)

    def _debug_hang(self) -> None:
        """Test-only (see DEBUG_HANG_ENV): block the loop thread, as a hung control loop would."""
        seconds = float(os.environ.get("ROBOTD_DEBUG_HANG_SECONDS", "3600"))
        self.log.warning("debug_hang", seconds=seconds)
        time.sleep(seconds)

    def _remove_signals(self) -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1):
            loop.remove_signal_handler(sig)

    async def run(self) -> int:
        self._bg: set[asyncio.Task[Any]] = set()
        self._install_signals()
        cfg = self.cfg
        self.log.info("starting", version=__version__, config=cfg.source, pid=os.getpid())
        try:
            self.devices = await open_devices(cfg, self.clock, self.event)
            try:
                await self.bus.open(self.on_command)
            except zenoh.ZError as exc:  # a bad native config file, an endpoint in use, ...
                key = "zenoh.config_file" if cfg.zenoh.config_file else "zenoh.listen"
                raise ConfigError(f"{cfg.source}: {key}: cannot open the Zenoh session: {exc}") from exc
            self.bus.serve("config", json.dumps(to_dict(cfg)).encode())
            self.bus.serve("version", dumps({"schema": 1, "version": __version__}))
            self.bus.serve("status", dumps(self.status()))
            self.bus.serve("map/grid")  # snapshot set by the cycle when it encodes a grid
            self.bus.serve("map/path", self.trail.payload())
            # the latest of each, so a client that just subscribed (`robotd map save`) need not
            # wait for the next publish, nor miss one that went out before its subscription did
            for key in ("plan", *(f"map/{kind}/{m}" for m in cfg.mapping.methods for kind in ("features", "navpoly"))):
                self.bus.serve(key)
            self.control = self._make_control(self.devices.base)
            self.cycle = Cycle(cfg, self.clock, self.devices, self.control, self.bus, make_methods(cfg),
                               make_planner(cfg), self.event)  # fmt: skip
            self.cycle.goal = self.goal
            self._restore()
            self._watch_camera()
            if self.on_ready is not None:
                self.on_ready(self)
            async with asyncio.TaskGroup() as tg:
                stop_waiter = tg.create_task(self.stop_event.wait(), name="stop-wait")
                tasks = [
                    tg.create_task(self.devices.run(), name="devices"),
                    tg.create_task(self._watchdog(), name="watchdog"),
                    tg.create_task(self._thumbnails(), name="thumbnails"),
                    tg.create_task(self.cycle.run(), name="cycle"),
                    tg.create_task(self._save_periodically(), name="save"),
                    tg.create_task(self._camera_watch(), name="camera-watch"),
                ]
                self.notifier.ready(f"robot {cfg.robot.name} running")
                self.event("started", {"version": __version__, "config": cfg.source})
                await stop_waiter
                for t in tasks:
                    t.cancel()
        finally:
            await self._shutdown()
            self._remove_signals()
        return 0

    def _restore(self) -> None:
        store = StateStore(self.cfg.state_path())
        store.clean_temporaries()
        try:
            if self.cycle is not None and load_state(self.cycle, store):
                self.goal = self.cycle.goal
                self.event("state_restored", {"dir": str(store.root), "methods": sorted(self.cycle.latest)})
        except StateError as exc:
            self.event("state_unreadable", {"error": str(exc)}, "warning")

    def _save(self) -> None:
        if self.cycle is None or (not self.cycle.latest and not len(self.cycle.obstacles)):
            return
        try:
            save_state(self.cycle, StateStore(self.cfg.state_path()))
        except OSError as exc:
            self.event("state_save_failed", {"error": str(exc)}, "warning")

    async def _save_periodically(self) -> None:
        saved_at = -1
        while True:
            await self.clock.sleep(self.cfg.robot.save_period)
            if self.cycle is not None and self.cycle.cycles != saved_at:
                saved_at = self.cycle.cycles
                await asyncio.to_thread(self._save)

    def _watch_camera(self) -> None:
        """A lost or stalled camera pauses the autonomous modes until frames come back."""
        dev, ctl = self.devices, self.control
        if dev is None or ctl is None or dev.camera is None:
            return

        def on_state(state: Any) -> None:
            if state.value == "ok":
                self._camera_ok_at = self.clock.now()
            self._check_camera()

        dev.camera.on_state(on_state)
        if dev.camera.state.value != "ok":
            ctl.pause("camera not open yet")

    def _camera_problem(self) -> str:
        """Why the camera cannot feed autonomy ("" if it can): not ok, or no new frame for lost_after."""
        cam = self.devices.camera if self.devices else None
        if cam is None:
            return ""
        if cam.state.value != "ok":
            return f"camera {cam.state.value}"
        frame = cam.latest()
        last = max(frame.t if frame is not None else -math.inf, self._camera_ok_at)
        # Frames come as fast as the machine renders or captures them, not at simulated speed:
        # judge staleness in real seconds when the sim clock is scaled.
        if (self.clock.now() - last) / self.clock.scale > self.cfg.camera.lost_after:
            return "camera stalled"
        return ""

    def _check_camera(self) -> None:
        ctl = self.control
        if ctl is None:
            return
        problem = self._camera_problem()
        if problem:
            ctl.pause(problem)
        elif ctl.state.paused.startswith("camera"):
            ctl.resume()

    async def _camera_watch(self) -> None:
        if self.devices is None or self.devices.camera is None:
            return
        while True:
            await self.clock.sleep(min(0.25, self.cfg.camera.lost_after / 4))
            self._check_camera()

    def _make_control(self, base: BaseDriver) -> ControlLoop:
        ctl = ControlLoop(
            base,
            self.clock,
            cmd_timeout=self.cfg.control.cmd_timeout,
            stop_distance=self.cfg.control.stop_distance,
            max_v=self.cfg.base.max_v,
            max_omega=self.cfg.base.max_omega,
            decel=self.cfg.base.accel,  # the drivers brake at the configured acceleration
            on_cycle=self.on_cycle,
            radius=self.cfg.robot.radius,
            on_event=lambda kind, data: self.event(kind, data),
            coast_guard=self.cfg.control.coast_guard,
        )
        if self.cfg.base.enable_motors_on_start:
            ctl.state.motors_wanted = True

        reported: list[LinkState] = []

        def on_link(state: LinkState) -> None:
            ready = state is LinkState.READY
            if ready:
                self._base_ready_at = self.clock.now()
            # Once lost, some drivers go CONNECTING -> FAULT on every retry: report the loss once
            # and then only its recovery.
            if reported and reported[-1] is LinkState.FAULT and state in (LinkState.CONNECTING, LinkState.FAULT):
                return
            reported[:] = [state]
            self.event("link", {"device": "base", "state": state.value}, "info" if ready else "warning")

        base.on_link_state(on_link)
        return ctl

    async def _shutdown(self) -> None:
        """Stop the robot first (bounded), then save, close the other devices and Zenoh: <= 2 s."""
        self.notifier.stopping()
        for t in list(self._bg):
            t.cancel()
        if self.control is not None:
            self.control.state.move = None
        dev = self.devices
        deadline = asyncio.get_running_loop().time() + SHUTDOWN_GRACE
        if dev is not None:
            with contextlib.suppress(TimeoutError, Exception):
                async with asyncio.timeout(BASE_CLOSE_GRACE):
                    await dev.base.close()  # zero velocity, motors off, CLOSE
        with contextlib.suppress(Exception):
            self._save()
        if dev is not None:
            with contextlib.suppress(TimeoutError, Exception):
                async with asyncio.timeout_at(deadline):
                    await dev.close()
        with contextlib.suppress(Exception):
            final = self.status()
            final["mode"] = "stopped"
            self.bus.put_json("state/status", final)
            self.event("stopped", {})
        with contextlib.suppress(TimeoutError, Exception):
            async with asyncio.timeout(0.4):
                await self.bus.close()
        self.log.info("stopped")
