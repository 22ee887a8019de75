"""Hardware-in-the-loop fixtures: the real robotd process against a simulated (or real) base."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from robotd.childproc import ChildProcess

ROOT = Path(__file__).resolve().parents[2]


class Proc(ChildProcess):
    """A child process started in the repository root."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        super().__init__(args, env, cwd=ROOT)


@dataclass
class Robot:
    """The daemon process and, without --robot-port, the simulated base process."""

    name: str
    zenoh_port: int
    daemon: Proc
    sim: Proc | None
    extra: dict[str, Any] = field(default_factory=dict)


def robotd(*args: str) -> list[str]:
    return [sys.executable, "-m", "robotd", *args]


def write_config(tmp: Path, name: str, port: str, zport: int, kind: str = "arcos", extra: str = "") -> Path:
    text = f"""
robot: {{name: {name}, state_dir: {tmp / "state"}}}
base: {{kind: {kind}, port: "{port}", baud: {19200 if kind == "b12" else 9600}}}
camera: {{source: none}}
zenoh: {{listen: ["tcp/127.0.0.1:{zport}"]}}
logging: {{format: json}}
{extra}
"""
    p = tmp / f"{name}.yaml"
    p.write_text(text)
    return p


@pytest.fixture
def robot_port(request: pytest.FixtureRequest) -> str | None:
    value: str | None = request.config.getoption("--robot-port")
    return value


@pytest.fixture
def pioneer(tmp_path: Path, port: int, robot_port: str | None) -> Iterator[Robot]:
    """A running daemon on a simulated Pioneer in another process (or on --robot-port)."""
    sim = None
    if robot_port is None:
        sim = Proc(robotd("simdev", "pioneer", "--pty"))
        pty = sim.expect_json(lambda o: o.get("event") == "listening")["pty"]
    else:
        pty = robot_port
    cfg = write_config(tmp_path, "hil", pty, port)
    daemon = Proc(robotd("run", "--config", str(cfg)))
    robot = Robot("hil", port, daemon, sim)
    try:
        daemon.expect_json(lambda o: o.get("event") == "link" and o.get("state") == "ready", timeout=20)
        yield robot
    finally:
        daemon.terminate()
        if sim is not None:
            sim.terminate()
