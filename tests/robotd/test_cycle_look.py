"""The LOOK of a PTU scan: methods integrate the views so far in a worker thread while the head moves."""

from __future__ import annotations

import asyncio
import math
import threading
from types import SimpleNamespace
from typing import Any

import numpy as np

from drivers.base import BaseDriver, BaseState
from drivers.clock import FakeClock
from drivers.link import LinkState
from mapping.types import HeadPose, Look, MapUpdate
from robotd.config import load_config
from robotd.control import ControlLoop
from robotd.cycle import Cycle


class Head:
    async def move_to(self, pan: float, tilt: float, wait: bool = True) -> tuple[float, float]:
        await asyncio.sleep(0.05)  # the head takes real time (a thread runs beside it: no fake clock)
        return pan, tilt


class Camera:
    async def capture(self) -> Any:
        return SimpleNamespace(image=np.zeros((48, 64, 3), np.uint8), t=0.0)


class Scanning:
    """Asks for 6 head poses; its `prepare` records what it saw, and fails when told to."""

    name = "scanning"

    def __init__(self, fail: bool) -> None:
        self.fail = fail
        self.seen: list[int] = []
        self.busy = threading.Lock()

    def look_request(self) -> list[HeadPose]:
        return [HeadPose(0.1 * k, 0.0) for k in range(6)]

    def prepare(self, look: Look) -> None:
        with self.busy:
            self.seen.append(len(look.views))
            if self.fail:
                raise ValueError("a bad pair")

    def think(self, look: Look) -> MapUpdate:
        return MapUpdate()


def run_look(method: Scanning) -> tuple[Look, list[str]]:
    events: list[str] = []
    devices = SimpleNamespace(ptu=Head(), camera=Camera(), base=SimpleNamespace(last_state=None))
    cfg = load_config(None)
    c = Cycle(cfg, FakeClock(), devices, None, None, [method], None,  # type: ignore[arg-type]
              lambda kind, *a: events.append(kind))  # fmt: skip
    look = asyncio.run(c.look())
    return look, events


def test_the_scan_is_integrated_while_the_head_moves() -> None:
    m = Scanning(fail=False)
    look, events = run_look(m)
    assert len(look.views) == 6
    assert m.seen and m.seen == sorted(m.seen) and m.seen[0] >= 1 and m.seen[-1] <= 6
    assert len(m.seen) >= 2  # more than once during the scan: the head's moves gave the worker time
    assert not m.busy.locked()  # the LOOK returned only after the worker finished
    assert "prepare_failed" not in events


def test_a_failing_prepare_is_reported_and_the_look_goes_on() -> None:
    m = Scanning(fail=True)
    look, events = run_look(m)
    assert len(look.views) == 6 and "prepare_failed" in events and not m.busy.locked()


class TurningBase(BaseDriver):
    """A base that turns at the rate the control loop commands, reporting every 0.1 s."""

    def __init__(self) -> None:
        super().__init__()
        self.x, self.y, self.heading = 1.0, 2.0, 0.3  # (also the true pose: a simulator's body)
        self.omega = 0.0
        self.turned = 0.0  # [rad] in all

    async def run(self) -> None:  # pragma: no cover - not used
        pass

    def drive(self, v: float, omega: float) -> None:
        self.omega = omega

    def stop(self) -> None:
        self.omega = 0.0

    def enable_motors(self, on: bool) -> None:
        pass

    async def close(self) -> None:  # pragma: no cover
        pass

    def report(self, t: float) -> None:
        self.heading += self.omega * 0.1
        self.turned += abs(self.omega) * 0.1
        self._publish(BaseState(t, 1.0, 2.0, self.heading, 0.0, self.omega, 12.5, True, False))


def look_round(
    mode: str, offsets: str, stop_after: float | None = None
) -> tuple[Look, TurningBase, ControlLoop, Cycle]:
    """One LOOK through the real control loop on a fake clock; `stop_after` [s]: a stop then."""
    base, clock = TurningBase(), FakeClock()
    ctl = ControlLoop(base, clock, cmd_timeout=0.6, stop_distance=0.3, max_v=0.4, max_omega=0.9)
    base._set_link_state(LinkState.READY)
    ctl.set_mode(mode)  # type: ignore[arg-type]
    devices = SimpleNamespace(ptu=None, camera=Camera(), base=base, sim=SimpleNamespace(body=base))
    cfg = load_config(None, [f"planning.look_around_deg={offsets}"])
    c = Cycle(cfg, clock, devices, ctl, None, [], None, lambda kind, *a: None)  # type: ignore[arg-type]

    async def run() -> Look:
        base.report(0.0)
        task = asyncio.ensure_future(c.look())
        while not task.done():
            await clock.advance(0.1)
            base.report(clock.now())
            if stop_after is not None and clock.now() >= stop_after and ctl.state.mode == "explore":
                ctl.stop("operator")
            await asyncio.sleep(0)
        return task.result()

    return asyncio.run(run()), base, ctl, c


def test_in_explore_a_camera_with_no_head_looks_round_by_turning_the_base() -> None:
    look, base, ctl, c = look_round("explore", "[0, 50, -50]")
    headings = [math.degrees(v.pose.heading - 0.3) for v in look.views]
    assert len(headings) == 3 and abs(headings[0]) < 1e-9
    assert abs(headings[1] - 50) < 4 and abs(headings[2] + 50) < 4, headings  # each frame from where it was taken
    assert ctl.state.mode == "explore" and ctl.state.move is None
    # ... and the true pose of each frame, for the acceptance's count of the floor seen
    assert [t[2] if t else None for t in c._view_truths] == [v.pose.heading for v in look.views]
    # not in auto (the way to a goal), nor without the setting: one frame where it stands
    for mode, offsets in (("auto", "[0, 50, -50]"), ("explore", "[]")):
        look, base, _, _ = look_round(mode, offsets)
        assert len(look.views) == 1 and base.turned == 0.0


def test_a_stop_during_a_look_round_ends_its_turns_and_stays_a_stop() -> None:
    look, base, ctl, _ = look_round("explore", "[0, 90, -90]", stop_after=1.0)
    assert len(look.views) == 1  # the frame before the turn; no frames of a turn cut short
    assert ctl.state.mode == "idle" and ctl.state.move is None
    assert base.turned < math.radians(60)  # the turn the stop cut short, no more
