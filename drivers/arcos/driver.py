"""asyncio driver for ActivMedia Pioneer 2/3 bases over ARCOS (serial, pty or MobileSim TCP).

Life cycle per connection: open the port -> SYNC0/1/2 (per-step timeout, restart from SYNC0 on a
wrong reply, CLOSE + restart if SIPs arrive: the robot is still open from an earlier session) ->
OPEN -> CONFIG (<= 1 s for the CONFIGpac, else the subclass table) -> SETV/SETA/SETRV/SETRA and
SONAR -> READY. While READY every SIP is decoded on the loop thread, turned into SI odometry and
published at once, so a subscriber that calls `drive()` gets its command out in the same loop
iteration. No SIP for `sip_timeout` = link lost -> FAULT, reconnect with capped backoff.
Motors are never enabled by the driver itself; `enable_motors(True)` does that.
"""

from __future__ import annotations

import asyncio
import collections
import enum
import math
from dataclasses import dataclass
from typing import Any

import structlog

from drivers.arcos import protocol as p
from drivers.arcos.params import RobotParams, params_for
from drivers.base import BaseDriver, BaseState
from drivers.clock import Clock
from drivers.link import LinkError, LinkState, SerialLink

C = p.Command
_PULSE = p.encode(C.PULSE)
ENABLE_RETRY = 0.3  # [s] 3 SIP cycles without the motors flag following ENABLE: send it again
ENABLE_TRIES = 4  # then give up and warn (e-stop pressed, motor power off...)
DEFAULT_WATCHDOG = 2.0  # [s] the robot stops after this long without a client packet (spec §4.3)
LATE_WAKE = 0.25  # [s] a supervisor wake-up this late means our own process stalled, not the robot


@dataclass(frozen=True, slots=True)
class ArcosSettings:
    """Configuration of one ARCOS base (SI units)."""

    port: str  # /dev/ttyS0, /dev/pts/N, socket://host:8101
    baud: int = 9600  # ARCOS power-up rate
    subclass: str | None = None  # overrides the SYNC2 subclass for the conversion factors
    sip_timeout: float = 1.0  # [s] no SIP this long = link lost (10 SIP cycles; ARIA waits 8 s)
    pulse_period: float = 0.5  # [s] keep-alive, well inside the robot's 2 s watchdog
    resend_period: float = 0.4  # [s] VEL/RVEL re-sent this often even when unchanged
    max_backoff: float = 5.0  # [s] reconnect backoff cap
    min_backoff: float = 0.25  # [s] first reconnect delay
    max_v: float = 0.75  # [m/s] drive() clamps to this (and to the robot's TransVelTop)
    max_omega: float = math.radians(100)  # [rad/s]
    accel: float = 0.3  # [m/s^2] sent as SETA +
    decel: float = 0.3  # [m/s^2] sent as SETA -
    rot_accel: float = math.radians(100)  # [rad/s^2] SETRA +
    rot_decel: float = math.radians(100)  # [rad/s^2] SETRA -
    sync_timeout: float = 1.0  # [s] per SYNC reply, as ARIA
    sync_attempts: int = 6  # SYNC steps without progress before giving up this attempt
    config_timeout: float = 1.0  # [s] wait for the CONFIGpac, as ARIA
    sonar: bool = True  # send SONAR 1 (else SONAR 0)

    def __post_init__(self) -> None:
        positive = ("sip_timeout", "pulse_period", "resend_period", "max_backoff", "min_backoff", "max_v",
                    "max_omega", "accel", "decel", "rot_accel", "rot_decel", "sync_timeout")  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"ArcosSettings.{name} must be > 0, got {getattr(self, name)!r}")
        if self.sync_attempts < 1:
            raise ValueError("ArcosSettings.sync_attempts must be >= 1")


@dataclass(frozen=True, slots=True)
class ArcosInfo:
    """What the robot said about itself at the last handshake."""

    name: str
    robot_class: str
    subclass: str  # as reported in SYNC2
    params: RobotParams  # conversion factors in use (settings.subclass wins)
    config: p.ConfigPac | None  # None: no CONFIGpac within config_timeout
    trans_vel_max: int  # working limits sent with SETV/SETRV [mm/s, deg/s]
    rot_vel_max: int


@dataclass(frozen=True, slots=True)
class ArcosCounters:
    sips: int
    bad_packets: int
    dropped_bytes: int
    connects: int  # successful handshakes
    reconnects: int  # successful handshakes after a link loss
    link_losses: int
    failed_attempts: int
    packets_sent: int


class _Phase(enum.Enum):
    IDLE = "idle"
    SYNC = "sync"
    OPEN = "open"  # SIPs are decoded into odometry (published only once READY)


class HandshakeError(LinkError):
    """The robot did not complete SYNC0/1/2."""


def _unwrap15(d: int) -> int:
    """ARIA's 15-bit position wrap: a jump of more than 0x1000 units is a wrap-around."""
    if d > 0x1000:
        return d - 0x8000
    if d < -0x1000:
        return d + 0x8000
    return d


def _wrap(a: float) -> float:
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


def _clamp(v: float, limit: float) -> float:
    if not math.isfinite(v):
        return 0.0  # a NaN set-point must never become full speed
    return max(-limit, min(limit, v))


class ArcosDriver(BaseDriver):
    """A Pioneer base behind ARCOS; run `run()` as a task, then `drive()` from the SIP callback."""

    kind = "arcos"

    def __init__(self, settings: ArcosSettings, clock: Clock, logger: Any = None) -> None:
        super().__init__()
        self.settings = settings
        self._clock = clock
        self._log = (logger if logger is not None else structlog.get_logger()).bind(device="arcos", port=settings.port)
        self._link: SerialLink | None = None
        self._decoder = p.ArcosDecoder()
        self._phase = _Phase.IDLE
        self._ready = False
        self._closing = False
        self._lost_reason: str | None = None
        self._kick: asyncio.Future[None] | None = None
        self._hs_events: collections.deque[p.Event] = collections.deque(maxlen=32)
        self._info: ArcosInfo | None = None
        self._params: RobotParams | None = None
        self._sip_period = 0.1
        # odometry [m, rad]; continuous across reconnections
        self._raw_xy: tuple[int, int] | None = None
        self._rot = 0.0  # our heading minus the controller's THPOS heading
        self._x = self._y = self._heading = 0.0
        self._sonar: list[float | None] = []
        # commands
        self._v_lim = settings.max_v
        self._w_lim = settings.max_omega
        self._sent_cmd: tuple[int, int] | None = None
        self._sent_cmd_t = -math.inf
        self._repeat = False
        self._last_tx = -math.inf
        self._last_sip_t = -math.inf
        self._enable_pending: bool | None = None
        self._motors_goal: bool | None = None  # ENABLE sent, not yet confirmed by a SIP
        self._motors_tries = 0
        self._motors_t = -math.inf
        # counters
        self._sips = 0
        self._bad_base = 0
        self._dropped_base = 0
        self._connects = 0
        self._reconnects = 0
        self._link_losses = 0
        self._failed = 0
        self._sent = 0

    # ------------------------------------------------------------------ public API

    @property
    def info(self) -> ArcosInfo | None:
        return self._info

    @property
    def counters(self) -> ArcosCounters:
        d = self._decoder
        return ArcosCounters(
            sips=self._sips,
            bad_packets=self._bad_base + d.bad_packets,
            dropped_bytes=self._dropped_base + d.dropped_bytes,
            connects=self._connects,
            reconnects=self._reconnects,
            link_losses=self._link_losses,
            failed_attempts=self._failed,
            packets_sent=self._sent,
        )

    @property
    def sip_period(self) -> float:
        return self._sip_period

    @property
    def coast_time(self) -> float:
        """The robot's watchdog [s] from its CONFIGpac; the spec's default 2 s without one (§4.3)."""
        cfg = self._info.config if self._info is not None else None
        return cfg.watchdog / 1000.0 if cfg is not None and cfg.watchdog > 0 else DEFAULT_WATCHDOG

    @property
    def sonar_poses(self) -> list[tuple[float, float, float]]:
        """Robot-frame pose (x [m], y [m], heading [rad]) of each sonar disc; [] before a handshake.

        BaseState.sonar is indexed like this list; the control loop vetoes motion toward short ranges.
        """
        return self._info.params.sonar_poses() if self._info is not None else []

    def drive(self, v: float, omega: float) -> None:
        """Velocity set-point [m/s, rad/s]: VEL+RVEL when changed or every resend_period, else PULSE."""
        if not self._ready:
            return
        s = self.settings
        now = self._clock.now()
        cmd = (round(_clamp(v, self._v_lim) * 1000.0), round(math.degrees(_clamp(omega, self._w_lim))))
        # drive() is called once per SIP, so "due" gets half a SIP cycle of slack: otherwise jitter
        # turns a 0.4 s resend period into 0.5 s and races the PULSE timer.
        due = now - self._sent_cmd_t >= s.resend_period - 0.5 * self._sip_period
        changed = cmd != self._sent_cmd
        if changed or due or self._repeat:
            # ARCOS never acknowledges: a new set-point goes out twice (now and next cycle), so
            # one lost packet costs a SIP cycle rather than a whole resend period.
            self._repeat = changed
            self._send(p.encode(C.VEL, cmd[0]) + p.encode(C.RVEL, cmd[1]), 2)
            self._sent_cmd, self._sent_cmd_t = cmd, now
        elif now - self._last_tx >= s.pulse_period:
            self._send(_PULSE)

    def stop(self) -> None:
        """VEL 0 + RVEL 0 (as ARIA's stop()); motors stay enabled. Repeated on the next drive()."""
        if self._phase is not _Phase.OPEN:
            return
        self._send(p.encode(C.VEL, 0) + p.encode(C.RVEL, 0), 2)
        self._sent_cmd, self._sent_cmd_t = (0, 0), self._clock.now()
        self._repeat = True

    def enable_motors(self, on: bool) -> None:
        """ENABLE 1/0, re-sent until the SIPs confirm it (ARCOS never acknowledges a command).

        Asked before READY, it is sent once the link is READY (not again after a link loss).
        """
        if self._ready:
            self._enable_pending = None
            self._motors_goal, self._motors_tries = on, 0
            self._send_enable()
        else:
            self._enable_pending = on

    def _send_enable(self) -> None:
        self._motors_tries += 1
        self._motors_t = self._clock.now()
        self._send(p.encode(C.ENABLE, 1 if self._motors_goal else 0))

    def _check_motors(self, enabled: bool, now: float) -> None:
        goal = self._motors_goal
        if goal is None:
            return
        if enabled == goal:
            self._motors_goal = None
        elif now - self._motors_t >= ENABLE_RETRY:
            if self._motors_tries < ENABLE_TRIES:
                self._send_enable()
            else:
                self._motors_goal = None
                self._log.warning("motors did not follow ENABLE", wanted=goal, tries=self._motors_tries)

    async def close(self) -> None:
        """VEL 0, RVEL 0, ENABLE 0, CLOSE, close the port; idempotent, returns at once."""
        if self._closing and self._link is None:
            return
        self._closing = True
        self._shutdown_link(polite=True)
        self._set_link_state(LinkState.DISCONNECTED)
        self._wake()
        await asyncio.sleep(0)

    async def run(self) -> None:
        """Connect, supervise, reconnect with capped exponential backoff until closed/cancelled."""
        s = self.settings
        backoff = s.min_backoff
        was_ready = False
        failures = 0
        try:
            while not self._closing:
                try:
                    await self._connect()
                    if was_ready:
                        self._reconnects += 1
                    self._log.info("link ready", state="ready", name=self._info.name if self._info else "",
                                   reconnects=self._reconnects)  # fmt: skip
                    was_ready = True
                    failures = 0
                    backoff = s.min_backoff
                    await self._supervise()
                except LinkError as exc:
                    if self._closing:
                        break
                    lost = self._ready
                    self._shutdown_link(polite=False)
                    if lost:
                        self._link_losses += 1
                        self._set_link_state(LinkState.FAULT)
                        self._log.warning("link lost", state="fault", reason=str(exc))
                    else:
                        self._failed += 1
                        failures += 1
                        level = self._log.warning if failures == 1 and not was_ready else self._log.debug
                        level("connect failed", reason=str(exc), retry_in=backoff)
                if self._closing:
                    break
                await self._sleep(backoff)
                backoff = min(backoff * 2, s.max_backoff)
        finally:
            self._shutdown_link(polite=True)

    # ------------------------------------------------------------------ connection

    def _wake(self) -> None:
        k = self._kick
        if k is not None and not k.done():
            k.set_result(None)

    async def _sleep(self, dt: float) -> None:
        """Sleep `dt` clock seconds, returning early on close/loss/event."""
        if dt <= 0:
            await asyncio.sleep(0)
            return
        self._kick = kick = asyncio.get_running_loop().create_future()
        sleeper = asyncio.ensure_future(self._clock.sleep(dt))
        try:
            await asyncio.wait((kick, sleeper), return_when=asyncio.FIRST_COMPLETED)
        finally:
            sleeper.cancel()
            if not kick.done():
                kick.cancel()

    def _check(self) -> None:
        if self._closing:
            raise LinkError("closing")
        if self._lost_reason is not None:
            raise LinkError(self._lost_reason)

    def _fail(self, reason: str) -> None:
        if self._lost_reason is None:
            self._lost_reason = reason
        self._wake()

    def _on_link_lost(self, exc: Exception | None) -> None:
        self._fail(f"port lost: {exc}" if exc else "port closed by peer")

    def _send(self, data: bytes, packets: int = 1) -> None:
        link = self._link
        if link is None or not link.is_open:
            return
        try:
            link.write(data)
        except LinkError as exc:
            self._fail(str(exc))
            return
        self._sent += packets
        self._last_tx = self._clock.now()

    async def _connect(self) -> None:
        s = self.settings
        self._lost_reason = None
        self._hs_events.clear()
        if self.link_state is not LinkState.FAULT:
            self._set_link_state(LinkState.CONNECTING)
        self._bad_base += self._decoder.bad_packets
        self._dropped_base += self._decoder.dropped_bytes
        self._decoder = p.ArcosDecoder()
        link = SerialLink(s.port, s.baud, self._on_data, self._on_link_lost)
        await link.open()
        self._link = link
        self._phase = _Phase.SYNC
        reply = await self._handshake()
        sub = s.subclass or reply.subclass
        try:
            params = params_for(sub)
        except ValueError:
            self._send(p.encode(C.CLOSE))  # refuse the robot, as ARIA does
            self._shutdown_link(polite=True)
            raise
        self._params = params
        self._raw_xy = None
        self._phase = _Phase.OPEN
        self._last_sip_t = self._clock.now()
        self._send(p.encode(C.OPEN))
        self._hs_events.clear()
        self._send(p.encode(C.CONFIG, 1))
        cfg = await self._await_config(s.config_timeout)
        if cfg is None:
            self._log.info("no CONFIGpac; using subclass table", subclass=params.subclass)
        trans_top = cfg.trans_vel_top if cfg and cfg.trans_vel_top > 0 else params.max_vel
        rot_top = cfg.rot_vel_top if cfg and cfg.rot_vel_top > 0 else params.max_rvel
        v_max = max(1, min(round(s.max_v * 1000), int(trans_top)))
        w_max = max(1, min(round(math.degrees(s.max_omega)), int(rot_top)))
        self._v_lim, self._w_lim = v_max / 1000.0, math.radians(w_max)
        acc_top = cfg.trans_acc_top if cfg and cfg.trans_acc_top > 0 else 0xFFFF
        racc_top = cfg.rot_acc_top if cfg and cfg.rot_acc_top > 0 else 0xFFFF

        def acc(a: float, top: int) -> int:
            return max(1, min(round(a), top))

        self._send(
            p.encode(C.SETV, v_max)
            + p.encode(C.SETA, acc(s.accel * 1000, acc_top))
            + p.encode(C.SETA, -acc(s.decel * 1000, acc_top))
            + p.encode(C.SETRV, w_max)
            + p.encode(C.SETRA, acc(math.degrees(s.rot_accel), racc_top))
            + p.encode(C.SETRA, -acc(math.degrees(s.rot_decel), racc_top))
            + p.encode(C.SONAR, 1 if s.sonar else 0),
            7,
        )
        if cfg is not None and cfg.sip_cycle > 0:
            self._sip_period = cfg.sip_cycle / 1000.0
        self._info = ArcosInfo(reply.name, reply.robot_class, reply.subclass, params, cfg, v_max, w_max)
        self._sonar = [None] * len(params.sonar)
        self._sent_cmd, self._sent_cmd_t, self._repeat = None, -math.inf, False
        self._motors_goal = None
        self._check()
        self._ready = True
        self._connects += 1
        self._set_link_state(LinkState.READY)
        if self._enable_pending is not None:
            self.enable_motors(self._enable_pending)

    async def _next_event(self, wait: float) -> p.Event | None:
        deadline = self._clock.now() + wait
        while True:
            if self._hs_events:
                return self._hs_events.popleft()
            self._check()
            remaining = deadline - self._clock.now()
            if remaining <= 0:
                return None
            await self._sleep(remaining)

    async def _handshake(self) -> p.SyncReply:
        s = self.settings
        step = 0
        misses = 0
        while misses < s.sync_attempts:
            self._hs_events.clear()
            self._send(p.encode(step))
            deadline = self._clock.now() + s.sync_timeout
            ev: p.Event | None = None
            while True:
                ev = await self._next_event(deadline - self._clock.now())
                if ev is None or isinstance(ev, p.Sip | p.SyncReply):
                    break  # other packets during sync are ignored
            if isinstance(ev, p.SyncReply) and ev.n == step:
                if step == 2:
                    return ev
                step += 1
                continue
            misses += 1
            if isinstance(ev, p.Sip):
                # Still open from an earlier session: close it and start over (as ARIA).
                self._log.debug("SIPs during sync; sending CLOSE")
                self._send(p.encode(C.CLOSE))
                await self._sleep_quiet(min(0.3, s.sync_timeout))
            step = 0
        raise HandshakeError(f"no SYNC handshake after {misses} attempts")

    async def _sleep_quiet(self, dt: float) -> None:
        end = self._clock.now() + dt
        while (left := end - self._clock.now()) > 0:
            self._check()
            await self._sleep(left)
        self._hs_events.clear()

    async def _await_config(self, wait: float) -> p.ConfigPac | None:
        deadline = self._clock.now() + wait
        while (ev := await self._next_event(deadline - self._clock.now())) is not None:
            if isinstance(ev, p.ConfigPac):
                return ev
        return None

    async def _supervise(self) -> None:
        s = self.settings
        wake = self._clock.now()
        while True:
            self._check()
            now = self._clock.now()
            late = now - wake
            if late > LATE_WAKE and now - self._last_sip_t >= s.sip_timeout:
                # We ourselves were stalled (an overloaded host): SIPs may be waiting unread in the
                # port. Let the reader run before judging the link.
                await asyncio.sleep(0)
                wake = self._clock.now()
                continue
            if now - self._last_sip_t >= s.sip_timeout:
                raise LinkError(f"no SIP for {s.sip_timeout:g} s")
            if now - self._last_tx >= s.pulse_period:
                self._send(_PULSE)
            wake = min(self._last_sip_t + s.sip_timeout, self._last_tx + s.pulse_period)
            await self._sleep(wake - now)

    def _shutdown_link(self, polite: bool) -> None:
        """Stop the robot (and, if polite, disable motors and CLOSE), then close the port."""
        link = self._link
        was_open = self._phase is _Phase.OPEN
        self._ready = False
        self._phase = _Phase.IDLE
        if link is None:
            return
        if link.is_open and was_open:
            stop = p.encode(C.VEL, 0) + p.encode(C.RVEL, 0)
            if polite:
                stop += p.encode(C.ENABLE, 0) + p.encode(C.CLOSE)
            self._send(stop, 4 if polite else 2)
        self._link = None
        link.close()

    # ------------------------------------------------------------------ receive path

    def _on_data(self, data: bytes) -> None:
        dec = self._decoder
        dec.receive_data(data)
        while (ev := dec.next_event()) is not None:
            if isinstance(ev, p.Sip):
                self._sips += 1
                if self._phase is _Phase.OPEN:
                    self._on_sip(ev)
                    continue
            elif isinstance(ev, p.Reset):
                if self._phase is _Phase.OPEN:
                    self._fail("controller reset")
                continue
            if self._phase is not _Phase.IDLE:
                self._hs_events.append(ev)
                self._wake()

    def _on_sip(self, sip: p.Sip) -> None:
        f = self._params
        if f is None:
            return
        now = self._clock.now()
        self._last_sip_t = now
        x15, y15 = sip.xpos & 0x7FFF, sip.ypos & 0x7FFF
        th_ctrl = sip.thpos * f.angle_conv
        if self._raw_xy is None:
            # First SIP of a connection: its pose is the reference (ARIA: origin 0,0,0);
            # after a reconnection our pose continues from where it was.
            self._rot = self._heading - th_ctrl
        else:
            k = f.dist_conv / 1000.0
            dx = _unwrap15(x15 - self._raw_xy[0]) * k
            dy = _unwrap15(y15 - self._raw_xy[1]) * k
            c, s = math.cos(self._rot), math.sin(self._rot)
            self._x += c * dx - s * dy
            self._y += s * dx + c * dy
        self._raw_xy = (x15, y15)
        self._heading = _wrap(th_ctrl + self._rot)
        for disc, rng in sip.sonar:
            if disc >= len(self._sonar):
                self._sonar.extend([None] * (disc + 1 - len(self._sonar)))
            self._sonar[disc] = rng * f.range_conv / 1000.0
        if not self._ready:
            return
        lv, rv = sip.l_vel * f.vel_conv, sip.r_vel * f.vel_conv
        # ARCOS reports ROTVEL; P2OS does not, then it is (R - L) / 2 x DiffConvFactor (as ARIA).
        omega = math.radians(sip.rot_vel / 10.0) if sip.rot_vel is not None else (rv - lv) / 2.0 * f.diff_conv
        battery = (sip.battery_x10 if sip.battery_x10 is not None else sip.battery) / 10.0
        state = BaseState(
            t=now,
            x=self._x,
            y=self._y,
            heading=self._heading,
            v=(lv + rv) / 2000.0,
            omega=omega,
            battery_v=battery,
            motors_enabled=sip.motors_enabled,
            stalled=sip.left_stall or sip.right_stall,
            bumpers=sip.stall_bumpers & ~(p.STALL_LEFT | p.STALL_RIGHT),
            sonar=tuple(self._sonar),
            sonar_new=tuple(disc for disc, _ in sip.sonar),
            estop=sip.estop,
        )
        self._check_motors(sip.motors_enabled, now)
        try:
            self._publish(state)
        except Exception:
            self._log.exception("state subscriber failed")
