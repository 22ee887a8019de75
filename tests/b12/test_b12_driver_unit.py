"""B12Driver without I/O: command diffing, report -> BaseState, odometry unwrap, settings."""

from __future__ import annotations

import math
from typing import Any

import pytest

from drivers.b12.driver import B12Driver, B12Settings, Odometry
from drivers.b12.protocol import (
    AsyncEvent,
    AsyncKind,
    Cmd,
    Phase,
    QueryReply,
    StatusItem,
    StatusReport,
    Units,
    axis_flags,
)
from drivers.base import BaseState
from drivers.clock import FakeClock
from drivers.link import LinkState

M_PER_UNIT = 256 / 14000  # one BPX/BPY unit at 140 counts/cm


class FakeLink:
    is_open = True

    def __init__(self) -> None:
        self.lines: list[str] = []

    def write(self, data: bytes) -> None:
        self.lines += [x for x in data.decode().split("\r") if x]

    def take(self) -> list[str]:
        out, self.lines = self.lines, []
        return out


def make(**kw: Any) -> tuple[B12Driver, FakeLink, list[BaseState]]:
    d = B12Driver(B12Settings(port="/dev/null", **kw), clock=FakeClock())
    link = FakeLink()
    d._link = link  # type: ignore[assignment]
    d._set_link_state(LinkState.READY)
    states: list[BaseState] = []
    d.subscribe(states.append)
    return d, link, states


def rep(**values: int) -> StatusReport:
    """A default-mask report; unspecified items at rest at the origin."""
    v = {"CLK": 0, "BPX": 0x8000, "BPY": 0x8000, "TPH": 0, "TVE": 0, "TSF": 0, "RVE": 0, "RSF": 0}
    v.update({k.upper(): x for k, x in values.items()})
    return StatusReport(tuple((StatusItem[n], x) for n, x in v.items()))


def test_drive_sends_only_what_changed() -> None:
    d, link, _ = make(max_v=0.5, max_omega=1.0)
    d.drive(0.2, 0.0)
    assert link.take() == ["TV AF0", "T+", "RH"]  # 0.2 m/s = 2800 counts/s
    d.drive(0.2, 0.0)
    assert link.take() == []
    d.drive(0.25, 0.0)
    assert link.take() == ["TV DAC"]
    d.drive(-0.25, 0.0)
    assert link.take() == ["T-"]
    d.drive(0.0, 0.5)  # 0.5 rad/s = 81.5 counts/s; counter-clockwise = R- on a normal base
    assert link.take() == ["TH", "RV 51", "R-"]
    d.drive(0.0, -0.5)
    assert link.take() == ["R+"]
    d.drive(9.0, float("nan"))  # clamped to max_v; NaN is no motion
    assert link.take() == ["TV 1B58", "T+", "RH"]
    d.drive(1e-5, 0.0)  # rounds to 0 counts/s: a halt, not `TV 0` + `T+`
    assert link.take() == ["TH"]


async def test_drive_resends_the_whole_set_point_every_resend_period() -> None:
    # A command lost on the wire must not park (or keep moving) the base until the next change.
    d, link, _ = make(max_v=0.5, max_omega=1.0, resend_period=1.0)
    clock = d._clock
    assert isinstance(clock, FakeClock)
    d.drive(0.2, 0.0)
    link.take()
    await clock.advance(0.9)
    d.drive(0.2, 0.0)
    assert link.take() == []
    await clock.advance(0.2)
    d.drive(0.2, 0.0)
    assert link.take() == ["TV AF0", "T+", "RH"]
    await clock.advance(1.0)
    d.drive(0.0, 0.0)
    assert link.take() == ["TH", "RH"]  # a halt is refreshed too


def test_rotate_sign_flips_rotation_commands() -> None:
    d, link, _ = make(rotate_sign=-1)
    d.drive(0.0, 0.5)
    assert link.take() == ["TH", "RV 51", "R+"]


def test_stop_enable_and_not_ready() -> None:
    d, link, _ = make()
    d.drive(0.1, 0.2)
    link.take()
    d.stop()
    assert link.take() == ["TH", "RH"]
    d.drive(0.0, 0.0)
    assert link.take() == []  # already halted
    d.enable_motors(False)
    assert link.take() == ["KI"]
    d.drive(0.1, 0.0)
    assert link.take() == []
    d.stop()
    assert link.take() == ["KI"]  # limp stays limp
    d.enable_motors(True)
    assert link.take() == []  # re-powered by the next motion command ...
    d.drive(0.0, 0.0)
    assert link.take() == ["TH", "RH"]  # ... even a halt
    d._set_link_state(LinkState.FAULT)
    d.drive(0.3, 0.0)
    assert link.take() == []


def test_report_to_base_state_signs_and_flags() -> None:
    d, _, states = make()
    d._handle(QueryReply(Cmd.BV, 0xF3))
    d._handle(rep())
    back, ccw = axis_flags(Phase.VELOCITY, True), axis_flags(Phase.ACCEL, True)
    d._handle(rep(bpy=0x8010, tve=1400, tsf=back, rve=256, rsf=ccw))
    s = states[-1]
    assert s.x == pytest.approx(16 * M_PER_UNIT) and s.y == 0.0
    assert s.v == pytest.approx(-0.1)  # TVE is a magnitude; bit 11 says backwards
    assert s.omega == pytest.approx(math.pi / 2)  # R- direction = counter-clockwise
    assert s.battery_v == pytest.approx(24.3) and s.motors_enabled and not s.stalled
    d._handle(rep(tsf=axis_flags(Phase.TORQUE, False)))
    assert states[-1].stalled
    d._handle(rep(tsf=axis_flags(Phase.LIMP, False), rsf=axis_flags(Phase.LIMP, False)))
    assert not states[-1].motors_enabled
    d._handle(rep())
    d._handle(AsyncEvent(AsyncKind.WDT, None, "%WDT"))
    d._handle(rep())
    assert not states[-1].motors_enabled and d.watchdog_events == 1
    d._handle(AsyncEvent(AsyncKind.BS, 0x3, "%BS 0003"))
    d._handle(rep())
    assert states[-1].bumpers == 3
    d._handle(StatusReport(()))  # a report without the needed items is ignored
    assert d.reports == 7


def test_odometry_unwraps_and_converts_frames() -> None:
    o = Odometry(Units())
    assert o.update(0xFFF0, 0x8000, 0) == (0.0, 0.0, 0.0)
    x, y, h = o.update(0x0010, 0x8000, 0)  # +32 units east across the 16-bit wrap: to the right
    assert x == pytest.approx(0.0, abs=1e-12) and y == pytest.approx(-32 * M_PER_UNIT) and h == 0.0
    _, _, h = o.update(0x0010, 0x8000, 1016)  # 8 counts anticlockwise across the 10-bit wrap
    assert h == pytest.approx(8 * 2 * math.pi / 1024)
    # A reference heading of 90 degrees clockwise: the robot's forward is MCP east.
    o = Odometry(Units())
    o.update(0x8000, 0x8000, 256)
    x, y, h = o.update(0x8010, 0x8000, 256)
    assert x == pytest.approx(16 * M_PER_UNIT) and y == pytest.approx(0.0, abs=1e-12) and h == 0.0
    # Many turns: the heading stays in (-pi, pi].
    o = Odometry(Units())
    o.update(0x8000, 0x8000, 0)
    for k in range(1, 40):
        _, _, h = o.update(0x8000, 0x8000, (k * 100) % 1024)
        assert -math.pi < h <= math.pi
    assert h == pytest.approx(math.remainder(-3900 * 2 * math.pi / 1024, 2 * math.pi))


def test_odometry_reanchors_when_the_mcp_restarted() -> None:
    d, _, states = make()
    d._handle(rep(clk=5000))
    d._handle(rep(clk=5032, bpy=0x8020, tph=1000))
    before = states[-1]
    d._check_restart = True  # as after a reconnect
    d._handle(rep(clk=40))  # the clock went back: a fresh MCP at 0x8000, heading 0
    after = states[-1]
    assert (after.x, after.y, after.heading) == pytest.approx((before.x, before.y, before.heading))
    d._handle(rep(clk=72, bpy=0x8010))  # moving forward continues along the old heading
    s = states[-1]
    assert math.hypot(s.x - before.x, s.y - before.y) == pytest.approx(16 * M_PER_UNIT)
    assert math.atan2(s.y - before.y, s.x - before.x) == pytest.approx(before.heading)
    d._check_restart = True  # a reconnect to a base that kept running: keep unwrapping
    d._handle(rep(clk=200, bpy=0x8018))
    assert states[-1].x - s.x == pytest.approx(8 * M_PER_UNIT * math.cos(before.heading))


@pytest.mark.parametrize(
    "kw",
    [{"status_period": 0.3}, {"watchdog": 0.3}, {"rotate_sign": 0}, {"reconnect_initial": 9.0},
     {"trans_counts_per_cm": 0.0}, {"watchdog": 300.0}, {"max_v": 0.0}],
)  # fmt: skip
def test_settings_validation(kw: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        B12Settings(port="/dev/null", **kw)


def test_settings_defaults() -> None:
    s = B12Settings(port="/dev/ttyS0")
    assert (s.baud, s.trans_counts_per_cm, s.rot_counts_per_rev, s.rotate_sign) == (19200, 140.0, 1024, 1)
    assert s.status_period == 0.125 and s.watchdog == 0.75
    d = B12Driver(s, clock=FakeClock())
    assert [(c.value, a) for c, a in d._init_sequence()][3] == ("RA", 0x100)
    assert d.sip_period == 0.125 and d.link_state is LinkState.DISCONNECTED
