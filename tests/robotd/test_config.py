"""Config loading: every shipped profile loads; errors name the file and the key; exit code 2."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from robotd.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "config").glob("*.yaml")))
def test_shipped_profiles_load(name: str) -> None:
    cfg = load_config(ROOT / "config" / name)
    assert cfg.robot.name
    assert cfg.source.endswith(name)


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "robot.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("base:\n  max_v: fast\n", "robot.yaml: base.max_v: must be a number"),
        ("base:\n  kind: roomba\n", "robot.yaml: base.kind: must be one of arcos | b12"),
        ("base:\n  speed: 1\n", "robot.yaml: base.speed: unknown key"),
        ("base:\n  max_v: -1\n", "robot.yaml: base.max_v: must be > 0"),
        ("robot:\n  name: 'my robot'\n", "robot.yaml: robot.name: must be letters"),
        ("zenoh:\n  listen: [127.0.0.1]\n", "robot.yaml: zenoh.listen: bad endpoint"),
        ("camera:\n  mount: {arm: [1, 2]}\n", "robot.yaml: camera.mount.arm: must have 3 items"),
        ("base: [1, 2]\n", "robot.yaml: base: must be a mapping"),
        ("base:\n  max_v: 0.3\n bad: indent\n", "robot.yaml: not valid YAML (line"),
        ("- a list\n", "robot.yaml: top level must be a mapping"),
        ("base:\n  enable_motors_on_start: 1\n", "base.enable_motors_on_start: must be true or false"),
        ("planning:\n  explore_region: [[0, 0], [1, 0]]\n", "explore_region: needs at least 3 points"),
        ("planning:\n  explore_region: [[0, 0, 1], [1, 0], [1, 1]]\n", "planning.explore_region[0]: must have 2 items"),
    ],
)
def test_errors_name_file_and_key(tmp_path: Path, text: str, expected: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(write(tmp_path, text))
    assert expected in str(err.value)


def test_degrees_in_yaml_radians_inside(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "base:\n  max_omega_deg: 90\n"))
    assert math.isclose(cfg.base.max_omega, math.pi / 2)


def test_overrides_win_over_file(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, "robot:\n  name: a\n"), ["robot.name=b", "base.max_v=0.2"])
    assert cfg.robot.name == "b"
    assert cfg.base.max_v == 0.2


def test_explore_region_is_a_polygon_of_the_odometry_frame(tmp_path: Path) -> None:
    cfg = load_config(write(tmp_path, ""), ["planning.explore_region=[[0, 0], [4, 0], [4, 3.5]]"])
    assert cfg.planning.explore_region == ((0.0, 0.0), (4.0, 0.0), (4.0, 3.5))
    assert load_config(write(tmp_path, "")).planning.explore_region == ()


def test_bad_override_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"base\.max_v: must be a number"):
        load_config(write(tmp_path, ""), ["base.max_v=abc"])


def test_cli_exits_2_without_traceback(tmp_path: Path) -> None:
    path = write(tmp_path, "control:\n  cmd_timeout: 0\n")
    proc = subprocess.run(
        [sys.executable, "-m", "robotd", "run", "--config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "control.cmd_timeout: must be > 0" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_cli_missing_file_exits_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "robotd", "run", "--config", str(tmp_path / "nope.yaml")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "nope.yaml" in proc.stderr
