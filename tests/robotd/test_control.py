"""The control loop's safety logic, driven report by report on a fake clock."""

from __future__ import annotations

import math
from typing import Any

from drivers.base import BaseDriver, BaseState
from drivers.clock import FakeClock
from drivers.link import LinkState
from robotd.control import ControlLoop, arc_contact
from robotd.motion import Move


class RecordingBase(BaseDriver):
    """A base that records what the loop commands (the loop's logic is under test, not a link)."""

    @property
    def sonar_poses(self) -> list[tuple[float, float, float]]:
        return [(0.1, 0.0, 0.0), (-0.1, 0.0, math.pi)]  # one front, one rear

    def __init__(self) -> None:
        super().__init__()
        self.drives: list[tuple[float, float]] = []
        self.stops = 0
        self.enabled: list[bool] = []

    async def run(self) -> None:  # pragma: no cover - not used
        pass

    def drive(self, v: float, omega: float) -> None:
        self.drives.append((v, omega))

    def stop(self) -> None:
        self.stops += 1

    def enable_motors(self, on: bool) -> None:
        self.enabled.append(on)

    async def close(self) -> None:  # pragma: no cover
        pass

    def report(self, clock: FakeClock, **kw: object) -> None:
        fields: dict[str, object] = {
            "t": clock.now(),
            "x": 0.0,
            "y": 0.0,
            "heading": 0.0,
            "v": 0.0,
            "omega": 0.0,
            "battery_v": 12.5,
            "motors_enabled": True,
            "stalled": False,
            "sonar": (5.0, 5.0),
        }
        fields.update(kw)
        self._publish(BaseState(**fields))  # type: ignore[arg-type]


def make() -> tuple[RecordingBase, FakeClock, ControlLoop, list[tuple[str, dict[str, object]]]]:
    base, clock = RecordingBase(), FakeClock()
    events: list[tuple[str, dict[str, object]]] = []
    ctl = ControlLoop(
        base,
        clock,
        cmd_timeout=0.6,
        stop_distance=0.3,
        max_v=0.5,
        max_omega=1.0,
        on_event=lambda k, d: events.append((k, d)),
    )
    base._set_link_state(LinkState.READY)
    return base, clock, ctl, events


def tick(base: RecordingBase, clock: FakeClock, n: int = 1, **kw: object) -> None:
    for _ in range(n):
        clock._now += 0.1
        base.report(clock, **kw)


def braking(base: RecordingBase, clock: FakeClock, **kw: Any) -> ControlLoop:
    """A loop that brakes at 0.3 m/s^2 on a ready base."""
    ctl = ControlLoop(base, clock, cmd_timeout=0.6, stop_distance=0.3, max_v=0.5, max_omega=1.0, decel=0.3, **kw)
    base._set_link_state(LinkState.READY)
    return ctl


def test_velocity_command_sent_then_zeroed_after_timeout() -> None:
    base, clock, ctl, _ = make()
    ctl.set_velocity(0.2, 0.1)
    tick(base, clock, 5)
    assert base.drives[-1] == (0.2, 0.1)
    tick(base, clock, 2)  # 0.7 s after the command: older than cmd_timeout
    assert base.drives[-1] == (0.0, 0.0)
    assert ctl.state.mode == "manual"


def test_commands_clamped_to_limits() -> None:
    base, clock, ctl, _ = make()
    ctl.set_velocity(3.0, -5.0)
    tick(base, clock)
    assert base.drives[-1] == (0.5, -1.0)


def test_front_sonar_vetoes_forward_not_reverse_or_turning() -> None:
    base, clock, ctl, events = make()
    ctl.set_velocity(0.3, 0.2)
    tick(base, clock, sonar=(0.2, 5.0))
    assert base.drives[-1] == (0.0, 0.2)
    assert ("veto", {"reason": "sonar"}) in events
    ctl.set_velocity(-0.2, 0.0)
    tick(base, clock, sonar=(0.2, 5.0))
    assert base.drives[-1] == (-0.2, 0.0)
    tick(base, clock, sonar=(5.0, 0.1))
    assert base.drives[-1] == (0.0, 0.0)  # rear sonar now too close for reversing


def test_stall_allows_only_slow_backing_off() -> None:
    base, clock, ctl, events = make()
    ctl.set_velocity(0.3, 0.0)
    tick(base, clock, stalled=True)
    assert base.drives[-1] == (0.0, 0.0)
    ctl.set_velocity(-0.2, 0.0)
    tick(base, clock, stalled=True)
    assert base.drives[-1] == (-0.1, 0.0)
    assert [k for k, _ in events].count("stall") == 1


def test_a_move_into_a_contact_ends_blocked_by_the_stall() -> None:
    # the flag drops as soon as the wheels stop (a B12 reports a servo in torque limit only while
    # it pushes): forward stays vetoed for the rest of the move, which ends blocked, not stale
    base, clock, ctl, events = make()
    ctl.set_mode("auto")
    ctl.set_move(Move(x=2.0, y=0.0, deadline=clock.now() + 60.0))
    tick(base, clock, 2)
    assert base.drives[-1][0] > 0
    for k in range(12):
        tick(base, clock, stalled=k % 2 == 0)
        assert base.drives[-1][0] <= 0.0
    assert ctl.state.move is None and ctl.state.move_blocked and ctl.state.blocked_by == "stall"
    assert not any(k == "stale_plan" for k, _ in events)
    ctl.set_move(Move(x=0.0, y=2.0))  # a new move may try again
    tick(base, clock, 2)
    assert not ctl.state.contact and base.drives[-1] != (0.0, 0.0)


def test_link_loss_falls_back_to_idle_and_needs_a_command_to_reenable() -> None:
    base, clock, ctl, _ = make()
    ctl.set_velocity(0.2, 0.0)
    assert ctl.state.motors_wanted
    base._set_link_state(LinkState.FAULT)
    assert ctl.state.mode == "idle" and not ctl.state.motors_wanted
    base.enabled.clear()
    base._set_link_state(LinkState.READY)
    assert base.enabled == []  # not re-enabled by itself
    tick(base, clock)
    assert base.drives[-1] == (0.0, 0.0)
    ctl.set_mode("manual")
    assert base.enabled == [True]


def test_stale_move_stops_the_robot() -> None:
    base, clock, ctl, events = make()
    ctl.set_mode("auto")
    ctl.set_move(Move(x=2.0, y=0.0, deadline=clock.now() + 0.35))
    tick(base, clock, 3)
    assert base.drives[-1][0] > 0
    tick(base, clock, 1)
    assert base.drives[-1] == (0.0, 0.0)
    assert any(k == "stale_plan" for k, _ in events)


def test_move_reaches_target_and_finishes() -> None:
    base, clock, ctl, _ = make()
    ctl.set_mode("auto")
    ctl.set_move(Move(x=0.5, y=0.0))
    x = 0.0
    for _ in range(100):
        clock._now += 0.1
        base.report(clock, x=x)
        x += base.drives[-1][0] * 0.1
        if ctl.state.move is None:
            break
    assert ctl.state.move_done
    assert abs(x - 0.5) < 0.05


def test_paused_autonomy_does_not_move() -> None:
    base, clock, ctl, events = make()
    ctl.set_mode("explore")
    ctl.set_move(Move(x=1.0, y=0.0))
    ctl.pause("camera lost")
    tick(base, clock, 3)
    assert base.drives[-1] == (0.0, 0.0)
    assert ("paused", {"reason": "camera lost"}) in events


def test_move_held_by_the_sonar_ends_blocked_instead_of_waiting_to_go_stale() -> None:
    base, clock, ctl, events = make()
    ctl.set_mode("auto")
    ctl.set_move(Move(x=2.0, y=0.0, deadline=clock.now() + 60.0))
    tick(base, clock, 5, sonar=(0.2, 5.0))  # 0.5 s held: still the same move
    assert ctl.state.move is not None and base.drives[-1] == (0.0, 0.0)
    tick(base, clock, 7, sonar=(0.2, 5.0))
    assert ctl.state.move is None and ctl.state.move_done and ctl.state.move_blocked
    assert [k for k, _ in events].count("move_blocked") == 1
    assert not any(k == "stale_plan" for k, _ in events)
    ctl.set_move(Move(x=0.0, y=2.0))  # a new move clears the flag
    assert not ctl.state.move_blocked


def test_a_brief_veto_does_not_end_the_move() -> None:
    base, clock, ctl, events = make()
    ctl.set_mode("auto")
    ctl.set_move(Move(x=2.0, y=0.0))
    tick(base, clock, 5, sonar=(0.2, 5.0))
    tick(base, clock, 1)  # the echo went away (a person stepped through)
    tick(base, clock, 8, sonar=(0.2, 5.0))
    assert ctl.state.move is not None and base.drives[-1] == (0.0, 0.0)
    assert not any(k == "move_blocked" for k, _ in events)


def test_braking_room_limits_speed_but_a_standing_robot_may_creep_up() -> None:
    base, clock = RecordingBase(), FakeClock()
    ctl = braking(base, clock)
    ctl.set_velocity(0.4, 0.0)
    tick(base, clock, sonar=(0.6, 5.0), v=0.4)  # 0.3 m of room at 0.4 m/s: braking limits the speed
    assert 0.0 < base.drives[-1][0] < 0.4
    # Standing 5 cm outside the stop distance: it may creep closer (the old latency term used the
    # commanded speed and parked the robot here without a veto, until the move went stale).
    tick(base, clock, sonar=(0.35, 5.0), v=0.0)
    assert 0.05 < base.drives[-1][0] < 0.2
    tick(base, clock, sonar=(0.29, 5.0), v=0.1)
    assert base.drives[-1][0] == 0.0


class CoastingBase(RecordingBase):
    """A base whose own watchdog stops it only 2 s after the last command (a Pioneer)."""

    @property
    def coast_time(self) -> float:
        return 2.0


def test_near_an_echo_the_speed_still_stops_in_the_room_if_the_link_dies_now() -> None:
    base, clock = CoastingBase(), FakeClock()
    ctl = braking(base, clock)
    for echo in (2.0, 1.2, 0.8, 0.5, 0.4):
        ctl.set_velocity(0.4, 0.0)
        tick(base, clock, sonar=(echo, 5.0), v=0.0)
        v = base.drives[-1][0]
        # coasting 2 s on the last command, then braking at 0.3 m/s^2: stopped before stop_distance
        assert 0.0 < v <= 0.4 and v * 2.0 + v * v / 0.6 <= echo - 0.3 + 1e-9, (echo, v)
    assert base.drives[-1][0] < 0.05  # 10 cm of room: a crawl
    # Without the guard (control.coast_guard false) only braking counts: much faster at 1.2 m.
    base = CoastingBase()
    fast = braking(base, clock, coast_guard=False)
    fast.set_velocity(0.4, 0.0)
    tick(base, clock, sonar=(1.2, 5.0), v=0.0)
    assert base.drives[-1][0] == 0.4


def test_the_coast_guard_creeps_on_to_the_stop_distance_and_the_move_ends_blocked_there() -> None:
    base, clock = CoastingBase(), FakeClock()
    events: list[tuple[str, dict[str, object]]] = []
    ctl = braking(base, clock, on_event=lambda k, d: events.append((k, d)))
    ctl.set_mode("auto")
    ctl.set_move(Move(x=2.0, y=0.0))
    tick(base, clock, 12, sonar=(0.31, 5.0), v=0.0)  # 1 cm of room: the guard allows less than a crawl
    assert base.drives[-1][0] == 0.02 and not any(k == "move_blocked" for k, _ in events)  # it crawls on
    tick(base, clock, 12, sonar=(0.29, 5.0), v=0.0)
    assert base.drives[-1][0] == 0.0
    assert ("move_blocked", {"reason": "sonar", "target": (2.0, 0.0)}) in events


class SideDiscBase(CoastingBase):
    """A coasting base with a third disc facing 45 deg left of the heading (a Pioneer's ring has two)."""

    @property
    def sonar_poses(self) -> list[tuple[float, float, float]]:
        return [*super().sonar_poses, (0.1, 0.1, math.pi / 4)]


def test_the_coast_guard_follows_the_arc_the_base_would_coast_on() -> None:
    # Soak (CI, stop 30): the base coasting on an arc for its 2 s watchdog while the link was down
    # ran into the pillar that only a side disc heard; the guard looked straight ahead only.
    base, clock = SideDiscBase(), FakeClock()
    ctl = braking(base, clock)
    echo = (5.0, 5.0, 0.5)  # 0.5 m out on the 45 deg disc: 0.45 m left of the centre line
    for omega, limited in ((0.4, True), (-0.4, False), (0.0, False)):
        ctl.set_velocity(0.25, omega)
        tick(base, clock, sonar=echo, v=0.0)
        v, w = base.drives[-1]
        if not limited:  # turning away or straight on: nothing on the way, full speed
            assert (v, w) == (0.25, omega)
            continue
        # turning left into it: slower on the same arc (omega scaled with v), so that coasting 2 s
        # on it, then braking at 0.3 m/s^2, stops short of the echo
        assert 0.0 < v < 0.25 and abs(w / v - omega / 0.25) < 1e-9, (v, w)
        path = arc_contact(0.1 + 0.5 * math.sqrt(0.5), 0.1 + 0.5 * math.sqrt(0.5), v, w, ctl.radius + 0.05)
        assert v * 2.0 + v * v / 0.6 <= path + 1e-9, (v, path)
    # without the guard only the straight corridor counts, and nothing is in it
    base = SideDiscBase()
    free = braking(base, clock, coast_guard=False)
    free.set_velocity(0.25, 0.4)
    tick(base, clock, sonar=echo, v=0.0)
    assert base.drives[-1][0] == 0.25


def test_arc_contact_is_where_the_body_first_comes_within_reach() -> None:
    half, r = 0.31, 0.25 / 0.4  # a left turn of radius 0.625 m
    assert arc_contact(1.0, 0.0, 0.3, 0.0, half) == 1.0 - half  # straight on: the body's front edge
    assert math.isinf(arc_contact(1.0, 0.4, 0.3, 0.0, half))  # beside the straight corridor
    assert arc_contact(-1.0, 0.0, -0.3, 0.0, half) == 1.0 - half  # reversing
    # a quarter turn round: the centre drives the arc less the chord its reach spans
    quarter = arc_contact(r, r, 0.25, 0.4, half)
    assert abs(quarter - r * (math.pi / 2 - 2 * math.asin(half / (2 * r)))) < 1e-9
    assert math.isinf(arc_contact(r, -r, 0.25, 0.4, half))  # on the right of a left turn
    assert arc_contact(r, -r, 0.25, -0.4, half) == quarter  # ... which a right turn reaches
    assert math.isinf(arc_contact(0.0, 0.3, 0.25, 0.4, half))  # within reach beside it, turning clear
    assert arc_contact(0.2, 0.2, 0.25, 0.4, half) == 0.0  # within reach and closing in
