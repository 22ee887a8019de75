"""The control loop, locked to the base's status cycle.

On every status report (SIP): update odometry, enforce safety (stall, sonar stop distance,
stale command or plan, link state), send the current motion command, publish pose and status.
It runs synchronously in the driver's data callback, so the command goes out in the same loop
iteration the report arrived in, and it never waits on mapping or planning.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from drivers.base import BaseDriver, BaseState
from drivers.clock import Clock
from drivers.link import LinkState
from robotd.commands import Mode
from robotd.motion import Move, follow
from robotd.stats import Window

CORRIDOR_MARGIN = 0.05  # [m] beyond the robot's radius on each side of the swept path
# [s] a range is up to this old when the command it limits takes effect: a disc is read every
# other SIP (8 of 16 per 100 ms) and the command goes out with the next one.
SONAR_LATENCY = 0.3
# [s] an autonomous move the sonar holds at a standstill this long is over ("blocked"): the next
# cycle looks again (with the echo as an obstacle point) instead of waiting for the move to go stale.
BLOCKED_AFTER = 1.0
# [m/s] the coast guard never asks for less than this short of stop_distance: the allowed speed falls
# toward zero there, and the robot would creep on ever slower, never vetoed, its move neither ending
# nor counting as blocked. Coasting at it for a 2 s watchdog takes 4 cm of the stop distance, not more.
CREEP_MIN = 0.02


@dataclass(frozen=True, slots=True)
class CorridorEcho:
    """A sonar echo inside the corridor the robot sweeps [m, robot frame]."""

    ahead: float  # from its disc, along the heading (what the veto compares with stop_distance)
    x: float  # the echo's position from the robot centre
    y: float


def corridor_echoes(sonar: Sequence[float | None], poses: Sequence[tuple[float, float, float]], half: float,
                    front: bool = True) -> list[CorridorEcho]:  # fmt: skip
    """Echoes in front of (behind) the robot within `half` of its centre line."""
    out = []
    for i, r in enumerate(sonar):
        if r is None or i >= len(poses) or r <= 0:
            continue
        sx, sy, a = poses[i]
        ca = math.cos(a)
        if (ca <= 0.05) if front else (ca >= -0.05):
            continue
        ey = sy + r * math.sin(a)
        if abs(ey) <= half:
            out.append(CorridorEcho(abs(r * ca), sx + r * ca, ey))
    return out


def arc_contact(ex: float, ey: float, v: float, omega: float, half: float) -> float:
    """Path length [m] the robot's centre drives at (v, omega) until it comes within `half` of the
    point (ex, ey) [m, robot frame]; inf if it passes clear within half a turn. 0 when the point is
    within `half` already and the path closes in on it."""
    if v == 0.0:
        return math.inf
    if v < 0.0:  # reversing: mirror front and back (the turn centre stays where it is)
        ex = -ex
    r = abs(v) / omega if abs(omega) > 1e-9 else math.inf
    if math.isinf(r) or abs(r) > 1e3:  # straight
        if abs(ey) > half or ex + half <= 0.0:
            return math.inf
        return max(0.0, ex - math.sqrt(half * half - ey * ey))
    if r < 0.0:  # a right turn: mirror left and right
        ey, r = -ey, -r
    d = math.hypot(ex, ey - r)  # from the turn centre (0, r)
    if abs(d - r) > half:
        return math.inf
    phi = math.atan2(ex, r - ey) % math.tau  # where the point lies round the turn from the robot
    if ex * ex + ey * ey <= half * half:
        return 0.0 if 0.0 < phi < math.pi else math.inf  # already this near: only closing in counts
    if d < 1e-9:
        return math.inf
    cos_gap = (r * r + d * d - half * half) / (2.0 * r * d)
    theta = phi - math.acos(max(-1.0, min(1.0, cos_gap)))  # the turn at first contact
    return r * theta if 0.0 <= theta <= math.pi else math.inf


def arc_free(sonar: Sequence[float | None], poses: Sequence[tuple[float, float, float]], half: float, v: float,
             omega: float) -> float:  # fmt: skip
    """Path length [m] the robot can drive at (v, omega) before it comes within `half` of an echo
    heard by any disc (a turn can take the robot into what a side disc hears)."""
    free = math.inf
    for i, r in enumerate(sonar):
        if r is None or i >= len(poses) or r <= 0:
            continue
        sx, sy, a = poses[i]
        free = min(free, arc_contact(sx + r * math.cos(a), sy + r * math.sin(a), v, omega, half))
    return free


def braking_speed(room: float, decel: float, coast: float = 0.0) -> float:
    """The highest speed [m/s] that still stops within `room` [m]: after coasting `coast` [s] at that
    speed (the base's watchdog, when the link dies now) and braking at `decel` [m/s^2]:
    v * coast + v^2 / (2 decel) <= room."""
    if room <= 0.0:
        return 0.0
    return decel * (math.sqrt(coast * coast + 2.0 * room / decel) - coast)


@dataclass
class ControlState:
    mode: Mode = "idle"
    vel: tuple[float, float] = (0.0, 0.0)  # last manual command [m/s, rad/s]
    vel_t: float = -math.inf  # when it arrived [s]
    move: Move | None = None
    move_done: bool = False
    veto: str = ""  # why the last command was reduced, "" if not
    blocked_since: float = math.inf  # when the sonar began holding the current move still [s]
    move_blocked: bool = False  # the last move ended because the sonar (or a contact) held it still
    blocked_by: str = ""  # ... which: "sonar" or "stall"
    contact: bool = False  # the base stalled against something during this autonomous move (see _safe)
    motors_wanted: bool = False
    cycles: int = 0
    last_tick: float = -math.inf
    commanded: tuple[float, float] = (0.0, 0.0)
    paused: str = ""  # why autonomy is paused (camera lost, ...), "" if not
    events: list[dict[str, Any]] = field(default_factory=list)


class ControlLoop:
    """Turns status reports and commands into safe velocity commands."""

    def __init__(
        self,
        base: BaseDriver,
        clock: Clock,
        *,
        cmd_timeout: float,
        stop_distance: float,
        max_v: float,
        max_omega: float,
        decel: float | None = None,
        on_cycle: Callable[[BaseState, ControlState], None] | None = None,
        radius: float = 0.26,
        on_event: Callable[[str, dict[str, Any]], None] | None = None,
        coast_guard: bool = True,
    ) -> None:
        self.base = base
        self.clock = clock
        self.cmd_timeout = cmd_timeout
        self.radius = radius  # [m] half-width of the corridor the sonar veto guards
        self.stop_distance = stop_distance
        self.max_v = max_v
        self.max_omega = max_omega
        self.decel = decel  # [m/s^2] the base's braking: speed is limited so it can stop in the room left
        # ... even when the link dies now and the base coasts on until its watchdog stops it
        self.coast_guard = coast_guard
        self.state = ControlState()
        self.period = Window()
        self.compute = Window()
        self._on_cycle = on_cycle
        self._on_event = on_event or (lambda kind, data: None)
        self._was_stalled = False
        base.subscribe(self.on_report)
        base.on_link_state(self._on_link)

    # --- commands (loop thread) -------------------------------------------------------------
    def set_velocity(self, v: float, omega: float) -> None:
        s = self.state
        if s.mode in ("auto", "explore") or s.mode == "idle":
            self.set_mode("manual", reason="velocity command")
        s.vel, s.vel_t = (v, omega), self.clock.now()

    def stop(self, reason: str = "stop command") -> None:
        s = self.state
        s.vel, s.vel_t = (0.0, 0.0), -math.inf
        s.move = None
        if s.mode != "idle":
            self.set_mode("idle", reason=reason)
        self.base.stop()

    def set_mode(self, mode: Mode, reason: str = "command") -> None:
        s = self.state
        if mode == s.mode:
            return
        old, s.mode = s.mode, mode
        s.move = None
        s.vel, s.vel_t = (0.0, 0.0), -math.inf
        if mode != "idle" and not s.motors_wanted:
            self.enable_motors(True)
        self._on_event("mode", {"from": old, "to": mode, "reason": reason})

    def enable_motors(self, on: bool) -> None:
        self.state.motors_wanted = on
        if self.base.link_state is LinkState.READY:
            self.base.enable_motors(on)

    def set_move(self, move: Move | None) -> None:
        """Hand over an autonomous move (DRIVE); None cancels."""
        self.state.move = move
        self.state.move_done = move is None
        self.state.move_blocked = False
        self.state.blocked_since = math.inf
        self.state.contact = False

    def pause(self, reason: str) -> None:
        """Pause autonomy (camera lost, ...): autonomous moves stop until resume()."""
        if self.state.paused != reason:
            self.state.paused = reason
            self.state.move = None
            self._on_event("paused", {"reason": reason})

    def resume(self) -> None:
        if self.state.paused:
            self._on_event("resumed", {"reason": self.state.paused})
            self.state.paused = ""

    # --- the cycle --------------------------------------------------------------------------
    def on_report(self, st: BaseState) -> None:
        now = self.clock.now()
        s = self.state
        if s.last_tick > -math.inf:
            self.period.add(now - s.last_tick)
        s.last_tick = now
        s.cycles += 1
        want_v, want_w = self._desired(st, now)
        v, w = self._safe(st, want_v, want_w)
        self._check_blocked(now, want_v, v)
        s.commanded = (v, w)
        self.base.drive(v, w)
        self.compute.add(self.clock.now() - now)
        if self._on_cycle is not None:
            self._on_cycle(st, s)

    def _desired(self, st: BaseState, now: float) -> tuple[float, float]:
        s = self.state
        if s.mode == "manual":
            if now - s.vel_t <= self.cmd_timeout:
                return s.vel
            return 0.0, 0.0
        if s.mode in ("auto", "explore") and s.move is not None and not s.paused:
            if now > s.move.deadline:
                self._on_event("stale_plan", {"age": now - s.move.deadline})
                s.move, s.move_done = None, True
                return 0.0, 0.0
            v, w, done = follow(s.move, st.x, st.y, st.heading)
            if done:
                s.move, s.move_done = None, True
            return v, w
        return 0.0, 0.0

    def _safe(self, st: BaseState, v: float, w: float) -> tuple[float, float]:
        s = self.state
        veto = ""
        v = max(-self.max_v, min(self.max_v, v))
        w = max(-self.max_omega, min(self.max_omega, w))
        if st.stalled and not self._was_stalled:
            self._on_event("stall", {"x": st.x, "y": st.y})
        self._was_stalled = st.stalled
        s.contact = s.contact or (st.stalled and s.move is not None)
        if (st.stalled or (s.contact and s.move is not None)) and v != 0.0:
            # Contact: only backing away from it, slowly; for an autonomous move, until the next
            # move (the stall flag drops as soon as the wheels stop, and would let the same push
            # start again). Teleop is the operator's: the veto lasts as long as the flag.
            veto = "stall"
            v = min(0.0, v) * 0.5
        # free distance on the side the robot would drive to (one pass over the discs per report)
        free = self._front_min(st) if v > 0 else self._rear_min(st) if v < 0 else math.inf
        if free < self.stop_distance:
            veto = veto or "sonar"
            v = 0.0
        if self.decel and v != 0.0:
            # Not only a veto at stop_distance: from speed the robot needs room to brake before it.
            room = free - self.stop_distance
            lag = abs(st.v) * SONAR_LATENCY  # the speed the base has now (a standing robot may creep on)
            coast = self.base.coast_time if self.coast_guard else 0.0
            if math.isfinite(room):
                v_room = braking_speed(room - lag, self.decel, coast)
                v = math.copysign(min(abs(v), max(v_room, CREEP_MIN)), v)
            if coast and w != 0.0:
                v, w = self._coast_arc(st, v, w, lag, coast)
                veto = veto or ("sonar" if v == 0.0 else "")
        if veto != s.veto:
            if veto:
                self._on_event("veto", {"reason": veto})
            s.veto = veto
        return v, w

    def _coast_arc(self, st: BaseState, v: float, w: float, lag: float, coast: float) -> tuple[float, float]:
        """If the link dies now the base coasts on along the arc it was given, not straight ahead:
        it must stop short of what lies on that arc (an echo a side disc hears). Slower, it keeps
        the arc's curvature (omega scaled with v), so the path it drives is the one checked."""
        path = arc_free(st.sonar, self._sonar_poses(), self.radius + CORRIDOR_MARGIN, v, w)
        if not math.isfinite(path):
            return v, w
        if path <= 0.0:  # within reach of it and closing in: no further along this arc
            return 0.0, w
        slow = max(braking_speed(path - lag, self.decel or 0.0, coast), CREEP_MIN)
        if slow >= abs(v):
            return v, w
        return math.copysign(slow, v), w * slow / abs(v)

    def _check_blocked(self, now: float, want_v: float, v: float) -> None:
        s = self.state
        if s.move is None or want_v <= 0.02 or v > 0.0:
            s.blocked_since = math.inf
            return
        s.blocked_since = min(s.blocked_since, now)
        if now - s.blocked_since >= BLOCKED_AFTER:
            target = (round(s.move.x, 3), round(s.move.y, 3))
            s.move, s.move_done, s.move_blocked, s.blocked_since = None, True, True, math.inf
            s.blocked_by = "stall" if s.contact else "sonar"
            self._on_event("move_blocked", {"reason": s.blocked_by, "target": target})

    def _sonar_poses(self) -> Sequence[tuple[float, float, float]]:
        """Disc poses (x, y, heading) [m, m, rad] of the connected base (BaseDriver.sonar_poses)."""
        return self.base.sonar_poses

    def _sonar_min(self, st: BaseState, front: bool) -> float:
        """Free distance [m] ahead (behind) along the robot's own path: the nearest echo that lies in
        the corridor the robot sweeps (half-width = radius + margin), measured from its disc along
        the heading.

        An echo off to the side (a wall passed at 0.3 m, a door frame) does not stop the robot; one
        in its path does, even when a side disc hears it.
        """
        hits = corridor_echoes(st.sonar, self._sonar_poses(), self.radius + CORRIDOR_MARGIN, front)
        return min((h.ahead for h in hits), default=math.inf)

    def _front_min(self, st: BaseState) -> float:
        return self._sonar_min(st, True)

    def _rear_min(self, st: BaseState) -> float:
        return self._sonar_min(st, False)

    def _on_link(self, state: LinkState) -> None:
        s = self.state
        if state is LinkState.FAULT:
            s.vel, s.vel_t, s.move = (0.0, 0.0), -math.inf, None
            if s.mode != "idle":
                self.set_mode("idle", reason="base link lost")
            s.motors_wanted = False  # re-enabled only on command after a loss
        elif state is LinkState.READY and s.motors_wanted:
            self.base.enable_motors(True)
