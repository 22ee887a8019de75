"""Bad input: config errors name the file and the key and exit 2; malformed or out-of-range Zenoh
commands are refused without effect; a 10,000/s command flood does not move the loop period."""

from __future__ import annotations

import dataclasses
import importlib.util
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import robotd.daemon
from robotd.config import ConfigError, load_config
from tests.reliability.harness import ROOT, live_daemon, rel_config

# --- configuration ------------------------------------------------------------------------------

CONFIG_ERRORS = [
    ("robot: {save_period: 0}\n", "robot.save_period: must be > 0"),
    ("robot: {state_dir: ''}\n", "robot.state_dir: must not be empty"),
    ("robot: {radius: .inf}\n", "robot.radius: must be a finite number"),
    ("base: {max_v: .nan}\n", "base.max_v: must be a finite number"),
    ("base: {port: ''}\n", "base.port: must not be empty"),
    ("base: {b12: {trans_counts_per_cm: 0}}\n", "base.b12.trans_counts_per_cm: must be > 0"),
    ("control: {cmd_timeout: .inf}\n", "control.cmd_timeout: must be a finite number"),
    ("control: {watchdog_grace: -1}\n", "control.watchdog_grace: must be > 0"),
    ("camera: {lost_after: 0}\n", "camera.lost_after: must be > 0"),
    ("camera: {thumbnail_width: 0}\n", "camera.thumbnail_width: must be > 0"),
    ("camera: {hfov_deg: 400}\n", "camera.hfov_deg: must be between 0 and 180"),
    ("camera: {mount: {z: .nan}}\n", "camera.mount.z: must be a finite number"),
    ("camera: {source: replay}\n", "camera.replay: a recording folder or video file is needed"),
    ("camera: {source: replay, replay: /nonexistent/rec}\n", "camera.replay: no such file or directory"),
    ("ptu: {baud: 0}\n", "ptu.baud: must be 600"),
    ("ptu: {speed_deg: -5}\n", "ptu.speed_deg: must be > 0"),
    ("mapping: {methods: [edgez]}\n", "mapping.methods[0]: must be one of edges | focus | boticelli"),
    ("mapping: {publish_period: 0}\n", "mapping.publish_period: must be > 0"),
    ("planning: {step: -1}\n", "planning.step: must be > 0"),
    ("zenoh: {lease: 0}\n", "zenoh.lease: must be > 0"),
    ("zenoh: {connect: [localhost]}\n", "zenoh.connect: bad endpoint"),
    ("zenoh: {config_file: /nonexistent.json5}\n", "zenoh.config_file: no such file or directory"),
    ("sim: {world: /nonexistent.yaml}\n", "sim.world: no such file or directory"),
    ("sim: {odometry_noise: {distance_frac: -1}}\n", "sim.odometry_noise.distance_frac: must be >= 0"),
    ("sim: {faults: {roomba: {}}}\n", "sim.faults: unknown device 'roomba'"),
    ("sim: {faults: {pioneer: {drop_rate: 2}}}\n", "sim.faults.pioneer.drop_rate: must be a probability"),
    ("sim: {faults: {pioneer: {delay: -1}}}\n", "sim.faults.pioneer.delay: must be >= 0"),
    ("sim: {fault_schedule: {at: 1}}\n", "sim.fault_schedule: must be a list"),
    ("sim: {fault_schedule: [{device: ptu, fault: mute}]}\n", "sim.fault_schedule[0].at: required key is missing"),
    ("sim: {fault_schedule: [{at: 1, device: ptu, fault: melt}]}\n", "sim.fault_schedule[0].fault: must be one of"),
    ("sim: {fault_schedule: [{at: 1, device: arm, fault: mute}]}\n", "sim.fault_schedule[0].device: must be one of"),
    ("sim: {fault_schedule: [{at: 1, device: ptu, fault: mute, duration: 0}]}\n", "[0].duration: must be > 0"),
    ("sim: {fault_schedule: [{at: 1, device: ptu, fault: drop, value: 3}]}\n", "[0].value: must be a probability"),
    ("sim: {fault_schedule: [{at: 1, device: pioneer, fault: errors}]}\n", "[0].fault: pioneer has no error"),
    ("sim: {fault_schedule: [{at: 0, device: ptu, fault: mute, every: 0.5}]}\n", "[0].every: must be > duration"),
]


@pytest.mark.parametrize(("text", "expected"), CONFIG_ERRORS, ids=[e for _, e in CONFIG_ERRORS])
def test_config_error_names_file_and_key(tmp_path: Path, text: str, expected: str) -> None:
    p = tmp_path / "robot.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(p)
    assert str(err.value).startswith(f"{p}: ")
    assert expected in str(err.value)


def test_non_utf8_config_is_a_config_error(tmp_path: Path) -> None:
    p = tmp_path / "robot.yaml"
    p.write_bytes(b"robot: {name: \xff\xfe}\n")
    with pytest.raises(ConfigError, match=r"robot\.yaml: not UTF-8"):
        load_config(p)


def test_runtime_detected_config_errors_exit_2(tmp_path: Path) -> None:
    """Errors only found while starting (method params, world contents, Zenoh) exit 2 too."""
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    port = busy.getsockname()[1]
    (tmp_path / "bad.json5").write_text("{mode: 3")
    (tmp_path / "world.yaml").write_text("walls: 3\n")
    head = "camera: {source: none}\nlogging: {level: error}\n"
    free = '  listen: ["tcp/127.0.0.1:0"]\n'
    cases = {
        "params": (head + "zenoh:\n" + free + "mapping: {methods: [edges], params: {edges: {bogus: 1}}}\n",
                   "mapping.params.edges.bogus: unknown key"),
        "world": (head + "zenoh:\n" + free + f"sim: {{world: {tmp_path / 'world.yaml'}}}\n", "sim.world: "),
        "zfile": (head + f"zenoh:\n{free}  config_file: {tmp_path / 'bad.json5'}\n", "zenoh.config_file: cannot open"),
        "inuse": (head + f'zenoh: {{listen: ["tcp/127.0.0.1:{port}"]}}\n', "zenoh.listen: cannot open"),
    }  # fmt: skip
    procs = {}
    try:
        for name, (text, _) in cases.items():
            cfg = tmp_path / f"{name}.yaml"
            cfg.write_text(text)
            procs[name] = subprocess.Popen(
                [sys.executable, "-m", "robotd", "run", "--config", str(cfg)],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT,
            )  # fmt: skip
        for name, p in procs.items():
            _, err = p.communicate(timeout=60)
            msg = [line for line in err.splitlines() if line.startswith("robotd: config error:")]
            assert p.returncode == 2, f"{name}: rc {p.returncode}\n{err[-2000:]}"
            assert msg and f"{name}.yaml: " in msg[0] and cases[name][1] in msg[0], f"{name}: {msg or err[-800:]}"
            assert "Traceback" not in err
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
        busy.close()


# --- Zenoh commands -----------------------------------------------------------------------------

BAD_COMMANDS: list[tuple[str, bytes, str]] = [
    ("vel", b"", "missing 'v'"),
    ("vel", b"{", "not JSON"),
    ("vel", b"[1, 2]", "must be a JSON object"),
    ("vel", b'{"v": "fast"}', "must be a finite number"),
    ("vel", b'{"v": NaN}', "must be a finite number"),
    ("vel", b'{"v": -Infinity}', "must be a finite number"),
    ("vel", b'{"v": true}', "must be a finite number"),
    ("vel", b'{"v": 0.1, "turbo": 1}', "unknown field(s): turbo"),
    ("vel", b'{"schema": 2, "v": 0.1}', "unsupported schema"),
    ("vel", b'{"v": 0.1, "source": 5}', "'source' must be a string"),
    ("vel", b"\xff\xfe\x00", "not JSON"),
    ("vel", b'{"v": 0.1, "pad": "' + b"x" * 5000 + b'"}', "larger than 4096 bytes"),
    ("vel", b"[" * 3000, "nested too deeply"),
    ("vel", b'{"v": {"v": {"v": {"v": {"v": {"v": {"v": {"v": {"v": 1}}}}}}}}}', "nested too deeply"),
    ("mode", b'{"mode": "warp"}', "'mode' must be one of"),
    ("mode", b'{"mode": "auto"}', "auto needs a camera, mapping.methods and a planner"),
    ("mode", b'{"mode": "explore"}', "explore needs a camera, mapping.methods and a planner"),
    ("goal", b'{"x": 1e9, "y": 0}', "farther than 1 km"),
    ("goal", b'{"x": 1}', "missing 'y'"),
    ("ptu", b'{"pan": 0, "tilt": 0}', "no pan-tilt unit ready"),
    ("motors", b'{"enable": "yes"}', "'enable' must be true or false"),
    ("stop", b'{"now": true}', "unknown field(s): now"),
    ("selfdestruct", b"{}", "unknown command 'cmd/selfdestruct'"),
    ("vel/extra", b'{"v": 0.1}', "unknown command 'cmd/vel/extra'"),
]


async def test_malformed_and_out_of_range_commands_are_refused_without_effect(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(robotd.daemon, "NOTE_QUIET", 0.0)  # every refusal published (rate limit: flood test)
    async with live_daemon(rel_config(tmp_path)) as r:
        st = r.ctl.state

        def snapshot() -> tuple[Any, ...]:
            return (st.mode, st.vel, st.move, st.motors_wanted, st.commanded, r.daemon.goal, r.body.x, r.body.y)

        await r.hold(0.3)
        before = snapshot()
        for command, payload, reason in BAD_COMMANDS:
            n = len(r.of("command_refused"))
            r.send(command, payload)
            await r.until(lambda: len(r.of("command_refused")) > n, 3, f"refusal of {payload[:40]!r}")  # noqa: B023
            got = r.of("command_refused")[-1]
            assert got["command"] == command and reason in got["reason"], (payload[:40], got)
        await r.hold(0.3)
        assert snapshot() == before, "a refused command had an effect"
        assert r.body.v == 0.0 and r.mode == "idle"
        # out of range but well-formed: clamped to the limits, never beyond
        r.send("vel", {"v": 1e300, "omega": -1e300})
        await r.until(lambda: r.of("command_clamped"), 3, "clamp event")
        await r.until(lambda: r.ctl.state.commanded != (0.0, 0.0), 2, "moving")
        cfg = r.daemon.cfg
        assert r.ctl.state.vel == (cfg.base.max_v, -cfg.base.max_omega)
        v, w = r.ctl.state.commanded  # the safety limits may take it lower still (a turn near a wall)
        assert 0.0 < v <= cfg.base.max_v and -cfg.base.max_omega <= w < 0.0
        r.send("stop", {})
        await r.until(lambda: r.mode == "idle" and r.body.v == 0.0, 5, "stopped")
        # access control: commands without an allowed source are refused
        r.daemon.cfg = dataclasses.replace(cfg, zenoh=dataclasses.replace(cfg.zenoh, allowed_sources=("op",)))
        n = len(r.of("command_refused"))
        r.send("vel", {"v": 0.2})
        await r.until(lambda: len(r.of("command_refused")) > n, 3, "source refusal")
        assert r.of("command_refused")[-1]["reason"] == "source not allowed"
        r.send("vel", {"v": 0.1, "source": "op"})
        await r.until(lambda: r.mode == "manual", 3, "allowed source obeyed")


# --- flood ----------------------------------------------------------------------------------------


def _bench() -> Any:
    spec = importlib.util.spec_from_file_location("bench_flood", ROOT / "bench" / "bench_flood.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_flood"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_flood_of_10k_commands_per_second_does_not_move_the_loop_period() -> None:
    bench = _bench()
    shifts = []
    for _ in range(2):  # a shared CI machine: a second measurement before calling it a failure
        r = bench.run_flood(rate=10_000, seconds=5.0, rounds=5)
        assert r.alive
        assert r.sent / r.seconds > 9000, f"flood only reached {r.sent / r.seconds:.0f}/s"
        assert r.moved_m > 0.15, f"a real cmd/vel during the flood moved only {r.moved_m:.3f} m"
        assert r.stopped, "cmd/stop during the flood did not stop the robot"
        # refusals are published at most about once per second per command, the rest counted (the
        # count rides on the next published one, so the last second of each round is not in it)
        assert r.refused_events <= 2 * 6 * r.seconds and r.suppressed > 0.5 * r.sent
        assert len(r.quiet.periods_ms) > 30 and len(r.flood.periods_ms) > 30
        shifts.append((round(r.robust_shift_ms, 2), round(r.shift_ms, 2)))
        if r.robust_shift_ms <= bench.GOAL_P99_SHIFT_MS:
            break
    assert min(s for s, _ in shifts) <= bench.GOAL_P99_SHIFT_MS, f"p99 period shift (robust, all) {shifts} ms"
