"""RWI B12 base driver: `BaseDriver` over the MCP ASCII protocol (shared/specs/b12.md §9, "Driver").

Connection (§9 steps 1-2): open the port, send `\\r\\r`, wait 100 ms and drop whatever came in,
then `HD` (its echo is tolerated), `JD 1`, `TA`, `RA`, `TV 0`, `RV 0`, `SD A0A72`, `SP 20`, `WD C0`
(and a `BV` battery query). The link is READY at the first complete status report.

Every status report (period 125 ms; the daemon's control loop locks to them) is turned into a
`BaseState` and published. The driver's own cycle, one per status period, refreshes the watchdog
(`WD`, never later than a third of its timeout), asks for the battery every few seconds and
declares the link lost when more than 3 periods pass without a complete report: it then sends
`KI` (best effort), reports FAULT and reconnects with capped exponential backoff. After a link
loss or a watchdog expiry the motors stay limp until `enable_motors(True)`.

Odometry frame: x forward and y left of the robot at the first report, heading counter-clockwise.
The MCP reports a compass frame instead: BPY (north) = forward at its heading 0, BPX (east) to the
right, TPH clockwise; so at heading 0, (x, y, θ) = (ΔBPY, -ΔBPX, -ΔTPH) in metres/radians (as
Carmen does), rotated by the heading the base had at the first report. `rotate_sign = -1` (a base
that turns backwards) mirrors the whole MCP frame. BPX/BPY (16 bits, 256 counts a unit) and TPH
(mod counts/rev) are unwrapped between reports; after a reconnect the pose continues, unless the
MCP's clock went backwards (it was restarted), in which case odometry is re-anchored at the last
pose.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass
from typing import Any

import structlog

from drivers.b12.protocol import (
    DEFAULT_MASK,
    POS_UNIT_COUNTS,
    AsyncEvent,
    AsyncKind,
    Cmd,
    HostDecoder,
    HostEvent,
    Phase,
    QueryReply,
    ReportLost,
    StatusItem,
    StatusReport,
    Units,
    Unknown,
    UserMessage,
    encode,
    flags_negative,
    flags_phase,
    ticks,
)
from drivers.base import BaseDriver, BaseState
from drivers.clock import Clock, MonotonicClock
from drivers.link import LinkError, LinkState, SerialLink

CONNECT_SETTLE = 0.1  # [s] after "\r\r", then input is flushed (§9 step 1)
LOST_AFTER_MISSED = 3  # more missed report periods than this = link lost (§9 step 5)
LOSS_JITTER = 0.5  # [periods] extra slack on that deadline for scheduling jitter
FIRST_REPORT_PERIODS = 8  # the first report must arrive within this many periods of `SP`
CLOSE_TIMEOUT = 0.5  # [s] wall time for each bounded wait in close(): shutdown must not hang
_NEEDED = (
    StatusItem.CLK, StatusItem.BPX, StatusItem.BPY, StatusItem.TPH,
    StatusItem.TVE, StatusItem.TSF, StatusItem.RVE, StatusItem.RSF,
)  # fmt: skip


@dataclass(frozen=True, slots=True)
class B12Settings:
    """Configuration of one B12 [SI units unless noted]."""

    port: str
    baud: int = 19200
    # Placeholder from the 2001 B12 programs (spec §4: low confidence); measure it on a real base.
    trans_counts_per_cm: float = 140.0
    rot_counts_per_rev: int = 1024
    # +1: `R+` turns clockwise (the documented sense); -1 for bases that turn backwards.
    rotate_sign: int = 1
    trans_accel: float = 0.3  # [m/s^2] -> TA
    rot_accel: float = math.pi / 2  # [rad/s^2] -> RA (0x100 counts/s^2)
    max_v: float = 0.5  # [m/s] commands are clamped to this
    max_omega: float = math.radians(60)  # [rad/s]
    status_period: float = 0.125  # [s] -> SP (0x20)
    watchdog: float = 0.75  # [s] -> WD (0xC0); motors limp when not refreshed in time
    battery_period: float = 5.0  # [s] between BV queries
    # [s] Departure from spec §9 step 3 ("resend only what changed"): the whole set-point is also
    # re-sent this often, so one command lost to line noise cannot leave the base parked or moving.
    resend_period: float = 1.0
    reconnect_initial: float = 0.5  # [s] first reconnect delay, doubled per failure ...
    reconnect_max: float = 8.0  # [s] ... up to this

    def __post_init__(self) -> None:
        if not 1 <= ticks(self.status_period) <= 0xFFFF:
            raise ValueError(f"status_period: {self.status_period} s is not 1..65535 ticks of 1/256 s")
        if self.status_period > 0.25 or self.status_period > self.watchdog / 3:
            # The watchdog is refreshed once per period (§9 step 4).
            raise ValueError("status_period must be <= 0.25 s and <= watchdog / 3")
        if not 1 <= ticks(self.watchdog) <= 0xFFFF:
            raise ValueError(f"watchdog: {self.watchdog} s is not 1..65535 ticks of 1/256 s")
        for name in ("trans_accel", "rot_accel", "max_v", "max_omega", "battery_period", "resend_period"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if not 0 < self.reconnect_initial <= self.reconnect_max:
            raise ValueError("reconnect_initial must be > 0 and <= reconnect_max")
        Units(self.trans_counts_per_cm, self.rot_counts_per_rev, self.rotate_sign)  # validates

    @property
    def units(self) -> Units:
        return Units(self.trans_counts_per_cm, self.rot_counts_per_rev, self.rotate_sign)


class Odometry:
    """MCP (BPX, BPY, TPH) -> continuous SI pose in the frame of the first report (pure)."""

    def __init__(self, units: Units) -> None:
        self.units = units
        self._raw: tuple[int, int, int] | None = None
        self._east = self._north = self._dh = 0  # unwrapped since the reference [units, counts]
        self._h0 = 0  # raw TPH at the reference
        self._base = (0.0, 0.0, 0.0)  # pose at the reference
        self.pose = (0.0, 0.0, 0.0)

    def reanchor(self) -> None:
        """Take the next report as a new reference that continues the current pose."""
        self._base = self.pose
        self._raw = None

    def update(self, bpx: int, bpy: int, tph: int) -> tuple[float, float, float]:
        u = self.units
        n = u.rot_counts_per_rev
        if self._raw is None:
            self._east = self._north = self._dh = 0
            self._h0 = tph
        else:
            px, py, ph = self._raw
            self._east += _wrap(bpx - px, 1 << 16)
            self._north += _wrap(bpy - py, 1 << 16)
            self._dh += _wrap(tph - ph, n)
        self._raw = (bpx, bpy, tph)
        fwd, left = u.mcp_to_local(self._east * POS_UNIT_COUNTS, self._north * POS_UNIT_COUNTS)
        phi0 = u.radians(self._h0)  # the robot's heading at the reference, in the MCP-zero frame
        c0, s0 = math.cos(phi0), math.sin(phi0)
        xr, yr = fwd * c0 + left * s0, -fwd * s0 + left * c0
        bx, by, bth = self._base
        cb, sb = math.cos(bth), math.sin(bth)
        self.pose = (
            bx + xr * cb - yr * sb,
            by + xr * sb + yr * cb,
            _wrap_angle(bth + u.radians(self._dh)),
        )
        return self.pose


def _wrap_angle(a: float) -> float:
    """Angle into (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


def _wrap(d: int, modulus: int) -> int:
    """Signed difference of two counters modulo `modulus`, in [-modulus/2, modulus/2)."""
    return (d + modulus // 2) % modulus - modulus // 2


@dataclass
class _Sent:
    """What the base was last told, so that `drive()` resends only what changed (as Xavier)."""

    tv: int | None = None
    tdir: str | None = None  # "+", "-", "H"
    rv: int | None = None
    rdir: str | None = None


_TDIR = {"+": Cmd.T_FWD, "-": Cmd.T_REV, "H": Cmd.TH}
_RDIR = {"+": Cmd.R_POS, "-": Cmd.R_NEG, "H": Cmd.RH}


class B12Driver(BaseDriver):
    """An RWI B12 on a serial port (or `socket://`), reconnecting until closed."""

    kind = "b12"

    def __init__(self, settings: B12Settings, clock: Clock | None = None, logger: Any = None) -> None:
        super().__init__()
        self.settings = settings
        self.units = settings.units
        self._clock: Clock = clock or MonotonicClock()
        log = logger if logger is not None else structlog.get_logger("robotd.b12")
        self._log: Any = log.bind(device="b12", port=settings.port)
        self._link: SerialLink | None = None
        self._decoder = HostDecoder(DEFAULT_MASK)
        self._discard = False
        self._lost = False
        self._closed = False
        self._wake = asyncio.Event()
        self._run_task: asyncio.Task[None] | None = None
        self._first_report: asyncio.Future[None] | None = None
        self._last_report_t = -math.inf
        self._last_clk: int | None = None
        self._check_restart = False
        self._odo = Odometry(self.units)
        self._battery_v = 0.0
        self._enabled = True  # the MCP powers up with both axes powered
        self._sent = _Sent()
        self._sent_t = -math.inf  # when the whole set-point last went out [clock s]
        self._um_seq = 0
        self._um_waiters: dict[int, asyncio.Future[None]] = {}
        self._ever_ready = False
        self.bumpers = 0
        self.reports = 0
        self.lost_reports = 0
        self.reconnects = 0
        self.watchdog_events = 0
        self.rejected = 0  # `?` answers: the base did not understand a command

    @property
    def sip_period(self) -> float:
        return self.settings.status_period

    @property
    def coast_time(self) -> float:
        return self.settings.watchdog  # the motors go limp when it is not refreshed

    @property
    def motors_enabled(self) -> bool:
        return self._enabled

    # ---- lifecycle

    async def run(self) -> None:
        """Connect, supervise and reconnect with capped backoff until `close()`.

        Cancellation leaves the port open on purpose, so that `close()` can still send the
        safe stop; always call `close()`.
        """
        self._run_task = asyncio.current_task()
        s = self.settings
        backoff = s.reconnect_initial
        failures = 0
        while not self._closed:
            try:
                await self._connect()
                if self._closed:
                    return
                failures, backoff = 0, s.reconnect_initial
                await self._supervise()
            except LinkError as exc:
                if self._closed:
                    return
                self._drop_link(str(exc), first=failures == 0)
                failures += 1
                await self._sleep(backoff)
                backoff = min(backoff * 2, s.reconnect_max)

    async def _connect(self) -> None:
        s = self.settings
        self._wake.clear()
        self._lost = False
        link = SerialLink(s.port, s.baud, self._on_data, self._on_lost)
        await link.open()
        if self._closed:  # close() ran while the port was opening and never saw this link
            link.close()
            return
        self._link = link
        self._set_link_state(LinkState.CONNECTING)
        self._discard = True
        link.write(b"\r\r")
        await self._clock.sleep(CONNECT_SETTLE)
        self._discard = False
        self._decoder = HostDecoder(DEFAULT_MASK)
        self._sent = _Sent()
        self._check_restart = True
        self._first_report = asyncio.get_running_loop().create_future()
        for cmd, arg in self._init_sequence():
            self._write(cmd, arg)
        self._write(Cmd.BV)
        self._sent.tv, self._sent.rv = 0, 0
        ok = await self._wait(self._first_report, FIRST_REPORT_PERIODS * s.status_period)
        if self._closed:
            return
        if self._lost:
            raise LinkError(f"{s.port}: port closed during handshake")
        if not ok:
            raise LinkError(f"{s.port}: no status report after initialisation")
        if self._ever_ready:
            self.reconnects += 1
            self._log.info("b12 link recovered")
        else:
            self._log.info("b12 link ready")
        self._ever_ready = True
        self._set_link_state(LinkState.READY)

    def _init_sequence(self) -> list[tuple[Cmd, int | None]]:
        s, u = self.settings, self.units
        return [
            (Cmd.HD, None),
            (Cmd.JD, 1),
            (Cmd.TA, _clamp16(u.trans_counts(s.trans_accel), lo=1)),
            (Cmd.RA, _clamp16(abs(u.rot_counts(s.rot_accel)), lo=1)),
            (Cmd.TV, 0),
            (Cmd.RV, 0),
            (Cmd.SD, DEFAULT_MASK),
            (Cmd.SP, ticks(s.status_period)),
            (Cmd.WD, ticks(s.watchdog)),
        ]

    async def _supervise(self) -> None:
        """The driver's control cycle: link deadline, watchdog refresh, battery query."""
        s, clock = self.settings, self._clock
        period = s.status_period
        deadline = (LOST_AFTER_MISSED + 1 + LOSS_JITTER) * period
        next_t = clock.now() + period
        next_bv = clock.now() + s.battery_period
        while not self._closed:
            await self._sleep(next_t - clock.now())
            if self._closed:
                return
            if self._lost or self._link is None or not self._link.is_open:
                raise LinkError(f"{s.port}: port closed")
            now = clock.now()
            late = now - next_t
            next_t = max(next_t + period, now + period / 2)
            # A tick woken more than a period late means this process was stalled, not the
            # base: let queued input be read before judging the link.
            if late < period and now - self._last_report_t > deadline:
                raise LinkError(f"{s.port}: no status report for {now - self._last_report_t:.2f} s")
            self._write(Cmd.WD, ticks(s.watchdog))
            if now >= next_bv:
                self._write(Cmd.BV)
                next_bv = now + s.battery_period

    def _drop_link(self, reason: str, first: bool) -> None:
        """After a link error: KI (best effort), close, FAULT; motors stay limp until enabled."""
        was_ready = self.link_state is LinkState.READY
        link, self._link = self._link, None
        if link is not None and link.is_open:
            try:
                link.write(encode(Cmd.KI))
            except LinkError:
                pass
            link.close()
        if was_ready or self._ever_ready:
            self._enabled = False
        self._sent = _Sent()
        self._first_report = None
        for fut in self._um_waiters.values():
            if not fut.done():
                fut.cancel()
        self._um_waiters.clear()
        if not self._closed:
            self._wake.clear()  # a lost port woke us; the backoff sleep must not be cut short
        if was_ready:
            self._log.warning("b12 link lost", reason=reason)
        elif first:
            self._log.warning("b12 connect failed", reason=reason)
        else:
            self._log.debug("b12 connect failed", reason=reason)
        self._set_link_state(LinkState.FAULT if self._ever_ready else LinkState.DISCONNECTED)

    async def close(self) -> None:
        """TH, RH, SP 0, WD 0, then close the port; idempotent and bounded in wall time."""
        if self._closed:
            return
        self._closed = True
        self._wake.set()
        link = self._link
        if link is not None and link.is_open:
            for cmd, arg in ((Cmd.TH, None), (Cmd.RH, None), (Cmd.SP, 0), (Cmd.WD, 0)):
                self._write(cmd, arg)
            fut = self._send_um()
            if fut is not None:
                # Wall time, whatever the clock: shutdown must finish even on a frozen FakeClock.
                done, _ = await asyncio.wait({fut}, timeout=CLOSE_TIMEOUT)
                if not done:
                    self._log.debug("b12 close: no UM confirmation")
            link.close()
        self._link = None
        self._set_link_state(LinkState.DISCONNECTED)
        task = self._run_task
        if task is not None and task is not asyncio.current_task() and not task.done():
            await asyncio.wait({task}, timeout=CLOSE_TIMEOUT)
        self._log.info("b12 closed")

    # ---- commands

    def drive(self, v: float, omega: float) -> None:
        """v [m/s] forward, omega [rad/s] counter-clockwise; resends only what changed."""
        if not self._enabled or self.link_state is not LinkState.READY:
            return
        s, u = self.settings, self.units
        now = self._clock.now()
        if now - self._sent_t >= s.resend_period:
            self._sent = _Sent()  # forget what was sent: everything goes out again
            self._sent_t = now
        sent = self._sent
        v = _clamp(v, s.max_v)
        omega = _clamp(omega, s.max_omega)
        tv = _clamp16(abs(u.trans_counts(v)))
        tdir = "H" if tv == 0 else "+" if v > 0 else "-"
        if tdir != "H" and tv != sent.tv:
            self._write(Cmd.TV, tv)
            sent.tv = tv
        if tdir != sent.tdir:
            self._write(_TDIR[tdir])
            sent.tdir = tdir
        rate = u.rot_counts(omega)  # MCP counts/s, positive = R+
        rv = _clamp16(abs(rate))
        rdir = "H" if rv == 0 else "+" if rate > 0 else "-"
        if rdir != "H" and rv != sent.rv:
            self._write(Cmd.RV, rv)
            sent.rv = rv
        if rdir != sent.rdir:
            self._write(_RDIR[rdir])
            sent.rdir = rdir

    def stop(self) -> None:
        """TH + RH (decelerate, motors stay powered); a limp base is sent KI again instead."""
        if not self._enabled:
            self._write(Cmd.KI)
            return
        self._write(Cmd.TH)
        self._write(Cmd.RH)
        self._sent.tdir = self._sent.rdir = "H"

    def enable_motors(self, on: bool) -> None:
        """False: KI (both axes limp at once). True: the next motion command re-powers them."""
        if not on:
            self._write(Cmd.KI)
        self._enabled = on
        self._sent.tdir = self._sent.rdir = None  # re-powering needs a motion command

    async def sync(self, within: float = 1.0) -> bool:
        """Send `UM` and wait up to `within` clock seconds for its echo: all earlier commands consumed.

        (Clock time, so not `asyncio.timeout`, which runs on loop time.)
        """
        fut = self._send_um()
        return fut is not None and await self._wait(fut, within)

    # ---- input

    def _on_data(self, data: bytes) -> None:
        if self._discard:
            return
        for ev in self._decoder.feed(data):
            self._handle(ev)

    def _on_lost(self, exc: Exception | None) -> None:
        self._lost = True
        self._wake.set()

    def _handle(self, ev: HostEvent) -> None:
        if isinstance(ev, StatusReport):
            self._on_report(ev)
        elif isinstance(ev, ReportLost):
            self.lost_reports += 1
            self._log.debug("b12 status report lost", reason=ev.reason)
        elif isinstance(ev, QueryReply):
            if ev.mnemonic is Cmd.BV:
                self._battery_v = ev.value * 0.1
        elif isinstance(ev, UserMessage):
            fut = self._um_waiters.pop(ev.value, None)
            if fut is not None and not fut.done():
                fut.set_result(None)
        elif isinstance(ev, AsyncEvent):
            self._on_async(ev)
        elif isinstance(ev, Unknown):
            self.rejected += 1
            self._log.warning("b12 rejected a command")

    def _on_async(self, ev: AsyncEvent) -> None:
        if ev.kind is AsyncKind.WDT:
            self.watchdog_events += 1
            self._enabled = False
            self._sent.tdir = self._sent.rdir = None
            self._log.warning("b12 watchdog expired: motors limp until enabled")
        elif ev.kind is AsyncKind.BS:
            self.bumpers = ev.arg or 0
        else:
            self._log.warning("b12 event", text=ev.text)

    def _on_report(self, rep: StatusReport) -> None:
        vals = [rep.get(i) for i in _NEEDED]
        if any(v is None for v in vals):
            return
        clk, bpx, bpy, tph, tve, tsf, rve, rsf = (int(v or 0) for v in vals)
        if self._check_restart:
            self._check_restart = False
            if self._last_clk is not None and clk < self._last_clk:
                self._odo.reanchor()  # the MCP restarted: its odometry began again at 0x8000
        self._last_clk = clk
        x, y, heading = self._odo.update(bpx, bpy, tph)
        u = self.units
        v = u.metres(-tve if flags_negative(tsf) else tve)
        omega = u.radians(-rve if flags_negative(rsf) else rve)
        limp = flags_phase(tsf) is Phase.LIMP and flags_phase(rsf) is Phase.LIMP
        now = self._clock.now()
        self._last_report_t = now
        self.reports += 1
        if self._first_report is not None and not self._first_report.done():
            self._first_report.set_result(None)
        self._publish(
            BaseState(
                t=now,
                x=x,
                y=y,
                heading=heading,
                v=v,
                omega=omega,
                battery_v=self._battery_v,
                motors_enabled=self._enabled and not limp,
                stalled=flags_phase(tsf) is Phase.TORQUE,
                bumpers=self.bumpers,
            )
        )

    # ---- helpers

    def _write(self, cmd: Cmd, arg: int | None = None) -> bool:
        link = self._link
        if link is None or not link.is_open:
            return False
        try:
            link.write(encode(cmd, arg))
        except LinkError:
            return False
        return True

    def _send_um(self) -> asyncio.Future[None] | None:
        self._um_seq = self._um_seq % 255 + 1
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        if not self._write(Cmd.UM, self._um_seq):
            return None
        self._um_waiters[self._um_seq] = fut
        return fut

    async def _sleep(self, dt: float) -> None:
        """Sleep on the clock, woken early by close() or a lost port."""
        if self._wake.is_set():
            return
        sleeper = asyncio.ensure_future(self._clock.sleep(dt))
        waker = asyncio.ensure_future(self._wake.wait())
        try:
            await asyncio.wait({sleeper, waker}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            sleeper.cancel()
            waker.cancel()

    async def _wait(self, fut: asyncio.Future[None], within: float) -> bool:
        """Wait for `fut` at most `within` clock seconds (or until woken); True if it completed."""
        sleeper = asyncio.ensure_future(self._sleep(within))
        try:
            await asyncio.wait({fut, sleeper}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            sleeper.cancel()
        return fut.done() and not fut.cancelled()


def _clamp(x: float, limit: float) -> float:
    if not math.isfinite(x):
        return 0.0
    return max(-limit, min(limit, x))


def _clamp16(x: float, lo: int = 0) -> int:
    return max(lo, min(0xFFFF, round(x)))
