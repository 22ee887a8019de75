"""The LOOK of a PTU scan: methods integrate the views so far in a worker thread while the head moves."""

from __future__ import annotations

import asyncio
import threading
from types import SimpleNamespace
from typing import Any

import numpy as np

from drivers.clock import FakeClock
from mapping.types import HeadPose, Look, MapUpdate
from robotd.config import load_config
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


class Body:
    """A simulator's body that turns a little between frames (where each frame was taken)."""

    def __init__(self) -> None:
        self.x, self.y, self._heading = 1.0, 2.0, 0.0

    @property
    def heading(self) -> float:
        self._heading += 0.01
        return self._heading


def run_look(method: Scanning) -> tuple[Look, list[str], Cycle]:
    events: list[str] = []
    devices = SimpleNamespace(
        ptu=Head(), camera=Camera(), base=SimpleNamespace(last_state=None), sim=SimpleNamespace(body=Body())
    )
    cfg = load_config(None)
    c = Cycle(cfg, FakeClock(), devices, None, None, [method], None,  # type: ignore[arg-type]
              lambda kind, *a: events.append(kind))  # fmt: skip
    look = asyncio.run(c.look())
    return look, events, c


def test_the_scan_is_integrated_while_the_head_moves() -> None:
    m = Scanning(fail=False)
    look, events, c = run_look(m)
    assert len(look.views) == 6
    # the true pose of each frame as it was taken (the acceptance counts the floor each one saw)
    headings = [t[2] for t in c._view_truths if t]
    assert len(headings) == 6 and all(abs(h - 0.01 * k) < 1e-9 for k, h in enumerate(headings, 1))
    assert m.seen and m.seen == sorted(m.seen) and m.seen[0] >= 1 and m.seen[-1] <= 6
    assert len(m.seen) >= 2  # more than once during the scan: the head's moves gave the worker time
    assert not m.busy.locked()  # the LOOK returned only after the worker finished
    assert "prepare_failed" not in events


def test_a_failing_prepare_is_reported_and_the_look_goes_on() -> None:
    m = Scanning(fail=True)
    look, events, _ = run_look(m)
    assert len(look.views) == 6 and "prepare_failed" in events and not m.busy.locked()
