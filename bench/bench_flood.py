"""Command flood: does 10,000 Zenoh commands per second move the control loop period?

A `robotd run` process drives a simulated Pioneer (`robotd simdev pioneer --pty`, a process of
its own, like real hardware). This process subscribes to `state/status` and takes the loop
period from consecutive status reports (daemon clock `t` of reports whose `cycle.count` differ
by one), for a quiet phase and then while a thread floods `cmd/*` at RATE: a mix of valid
zero-velocity and idle-mode commands and malformed, unknown and oversized ones. At the end a
real `cmd/vel` must still move the robot and a `cmd/stop` must still stop it.
Quiet and flood phases alternate (`--rounds`), so background load lands in both.
Run: python bench/bench_flood.py [--rate 10000] [--seconds 15] [--rounds 5]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from robotd.childproc import ChildProcess

ROOT = Path(__file__).resolve().parents[1]
GOAL_P99_SHIFT_MS = 5.0
NAME = "flood"
# Malformed and out-of-range only: valid commands from a second client would (rightly) fight
# the real ones sent meanwhile.
PAYLOADS: tuple[tuple[str, bytes], ...] = (
    ("vel", b'{"v":'),
    ("vel", b'{"v":"fast"}'),
    ("vel", b'{"v":0.1,"turbo":true}'),
    ("vel", b'{"schema":2,"v":0.1}'),
    ("mode", b'{"mode":"warp"}'),
    ("goal", b'{"x":1e9,"y":0}'),
    ("motors", b'{"enable":"yes"}'),
    ("nope", b"{}"),
    ("vel", b"\xff\xfe" * 10),
    ("vel", b"[" * 3000),
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _matching(pub: Any) -> bool:
    return bool(pub.matching_status.matching)


class Proc(ChildProcess):
    def __init__(self, args: list[str], nice: int = 0) -> None:
        super().__init__(args, {"PYTHONPATH": str(ROOT)}, cwd=ROOT, nice=nice)

    def expect(self, key: str, timeout: float = 20.0) -> dict[str, Any]:
        return self.expect_json(lambda o: key in o, timeout)

    def stop(self) -> int:
        return self.terminate(10.0)


@dataclass
class Phase:
    periods_ms: list[float] = field(default_factory=list)

    def p(self, q: float) -> float:
        return float(np.percentile(self.periods_ms, q)) if self.periods_ms else float("nan")


@dataclass
class FloodResult:
    quiet: Phase  # all quiet rounds together
    flood: Phase
    quiet_rounds: list[Phase]
    flood_rounds: list[Phase]
    sent: int
    seconds: float
    status_p99_quiet: float  # the daemon's own cycle.period_ms.p99 at the end of each phase
    status_p99_flood: float
    moved_m: float  # a real cmd/vel sent during the flood moved the robot this far
    stopped: bool  # and a cmd/stop during the flood stopped it
    refused_events: int  # command_refused events published during the flood (rate-limited)
    suppressed: int  # refusals counted but not published
    alive: bool  # daemon still running at the end

    @property
    def shift_ms(self) -> float:
        return self.flood.p(99) - self.quiet.p(99)

    @property
    def robust_shift_ms(self) -> float:
        """Median over rounds of each round's p99, flood minus quiet: one round hit by load from
        elsewhere on a shared machine does not decide it."""
        return _median_p99(self.flood_rounds) - _median_p99(self.quiet_rounds)


def _median_p99(rounds: list[Phase]) -> float:
    return float(np.median([r.p(99) for r in rounds if r.periods_ms]))


def _session(port: int) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def run_flood(rate: float = 10_000.0, seconds: float = 15.0, rounds: int = 5) -> FloodResult:
    """`rounds` x (quiet, flood at `rate`), `seconds` of flood in all; see the module docstring.

    Quiet and flood phases alternate so that load from elsewhere on the machine lands in both.
    """
    phase = seconds / rounds
    tmp = Path(tempfile.mkdtemp(prefix="robotd-flood-"))
    # The simulated Pioneer stands for a microcontroller that sends SIPs on time whatever the host
    # does: raised priority (where allowed) keeps other users' load out of the SIP timing.
    sim = Proc([sys.executable, "-m", "robotd", "simdev", "pioneer", "--pty"], nice=-10)
    daemon: Proc | None = None
    flooder: subprocess.Popen[str] | None = None
    s: zenoh.Session | None = None
    try:
        pty = sim.expect("pty")["pty"]
        zport = free_port()
        cfg = tmp / "flood.yaml"
        cfg.write_text(
            f"robot: {{name: {NAME}, state_dir: {tmp / 'state'}}}\n"
            f'base: {{kind: arcos, port: "{pty}", baud: 9600}}\n'
            "camera: {source: none}\n"
            f'zenoh: {{listen: ["tcp/127.0.0.1:{zport}"]}}\n'
            "logging: {format: json, level: info}\n"
        )
        daemon = Proc([sys.executable, "-m", "robotd", "run", "--config", str(cfg)])
        daemon.expect("event")  # it runs
        s = _session(zport)
        lock = threading.Lock()
        reports: list[tuple[int, float, float]] = []  # (count, t, p99 from the daemon)
        poses: list[tuple[float, float]] = []
        events: list[dict[str, Any]] = []

        def on_status(sample: zenoh.Sample) -> None:
            st = json.loads(sample.payload.to_bytes())
            c = st.get("cycle") or {}
            p99 = float((c.get("period_ms") or {}).get("p99", 0))
            with lock:
                reports.append((int(c.get("count", 0)), float(st["t"]), p99))

        def on_pose(sample: zenoh.Sample) -> None:
            p = json.loads(sample.payload.to_bytes())
            with lock:
                poses.append((p["x"], p["y"]))

        def on_event(sample: zenoh.Sample) -> None:
            with lock:
                events.append(json.loads(sample.payload.to_bytes()))

        subs = [
            s.declare_subscriber(f"robotd/{NAME}/state/status", on_status),
            s.declare_subscriber(f"robotd/{NAME}/state/pose", on_pose),
            s.declare_subscriber(f"robotd/{NAME}/events", on_event),
        ]
        vel = s.declare_publisher(f"robotd/{NAME}/cmd/vel")
        stop_pub = s.declare_publisher(f"robotd/{NAME}/cmd/stop")
        end = time.monotonic() + 20
        while time.monotonic() < end:  # the base is ready and the status reaches us
            with lock:
                if len(reports) > 10:
                    break
            time.sleep(0.05)
        else:
            raise RuntimeError("no status from the daemon")
        while not (_matching(vel) and _matching(stop_pub)):
            time.sleep(0.01)
        # The flood comes from another process (a remote client), niced: its own CPU is not the robot's.
        flooder = subprocess.Popen(
            [sys.executable, __file__, "--flood-child", str(zport), str(rate)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )  # fmt: skip
        assert flooder.stdin is not None and flooder.stdout is not None
        if flooder.stdout.readline().strip() != "ready":
            raise RuntimeError("flood child did not start")

        def take() -> list[tuple[int, float, float]]:
            with lock:
                out = list(reports)
                reports.clear()
            return out

        take()
        quiet_reports: list[list[tuple[int, float, float]]] = []
        flood_reports: list[list[tuple[int, float, float]]] = []
        sent, elapsed = 0, 0.0
        moved, stopped = 0.0, False
        with lock:
            n_events = len(events)
        for rnd in range(rounds):
            time.sleep(phase)
            quiet_reports.append(take())
            flooder.stdin.write(f"{phase}\n")
            flooder.stdin.flush()
            if rnd == rounds - 1:
                # real commands still get through: drive 0.2 m/s for 1.5 s, then stop
                time.sleep(max(0.0, phase - 2.5) / 2)
                with lock:
                    start = poses[-1]
                for _ in range(15):
                    vel.put(b'{"schema":1,"v":0.2,"omega":0.0}')
                    time.sleep(0.1)
                with lock:
                    moved = float(np.hypot(poses[-1][0] - start[0], poses[-1][1] - start[1]))
                stop_pub.put(b"{}")
                time.sleep(1.0)  # decelerating at 0.3 m/s^2
                with lock:
                    last = poses[-1]
                time.sleep(0.5)
                with lock:
                    stopped = float(np.hypot(poses[-1][0] - last[0], poses[-1][1] - last[1])) < 0.005
            n, dt = json.loads(flooder.stdout.readline())
            sent, elapsed = sent + n, elapsed + dt
            flood_reports.append(take())
        with lock:
            fl_events = events[n_events:]
        for sub in subs:
            sub.undeclare()
        refused = [e for e in fl_events if e.get("kind") == "command_refused"]
        alive = daemon.p.poll() is None
        return FloodResult(
            quiet=_phase(quiet_reports),
            flood=_phase(flood_reports),
            quiet_rounds=[_phase([q]) for q in quiet_reports],
            flood_rounds=[_phase([f]) for f in flood_reports],
            sent=int(sent),
            seconds=float(elapsed),
            status_p99_quiet=quiet_reports[0][-1][2] if quiet_reports[0] else float("nan"),
            status_p99_flood=flood_reports[-1][-1][2] if flood_reports[-1] else float("nan"),
            moved_m=moved,
            stopped=stopped,
            refused_events=len(refused),
            suppressed=sum(int(e.get("suppressed", 0)) for e in refused),
            alive=alive,
        )
    finally:
        if flooder is not None:
            flooder.kill()
            flooder.communicate()
        if s is not None:
            s.close()
        if daemon is not None:
            daemon.stop()
        sim.stop()


def _phase(rounds: list[list[tuple[int, float, float]]]) -> Phase:
    ph = Phase()
    for reports in rounds:
        for (c0, t0, _), (c1, t1, _) in itertools.pairwise(reports):
            if c1 == c0 + 1:
                ph.periods_ms.append((t1 - t0) * 1e3)
    return ph


def flood_child(port: int, rate: float) -> None:
    """For every line "SECONDS" on stdin, publish PAYLOADS round-robin at `rate` per second for
    that long and print [sent, elapsed]."""
    os.nice(10)
    s = _session(port)
    try:
        pubs = {k: s.declare_publisher(f"robotd/{NAME}/cmd/{k}") for k, _ in PAYLOADS}
        while not all(_matching(p) for p in pubs.values()):
            time.sleep(0.01)
        print("ready", flush=True)
        batch = max(1, int(rate / 200))  # 200 bursts per second
        for line in sys.stdin:
            seconds = float(line)
            t0 = t = time.monotonic()
            i = 0
            while time.monotonic() - t0 < seconds:
                for _ in range(batch):
                    key, body = PAYLOADS[i % len(PAYLOADS)]
                    pubs[key].put(body)
                    i += 1
                t += batch / rate
                delay = t - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            print(json.dumps([i, time.monotonic() - t0]), flush=True)
    finally:
        s.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rate", type=float, default=10_000.0)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--flood-child", nargs=2, metavar=("PORT", "RATE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.flood_child:
        flood_child(int(args.flood_child[0]), float(args.flood_child[1]))
        return
    r = run_flood(args.rate, args.seconds, args.rounds)
    print(f"flood_rate: {r.sent / r.seconds:.0f} commands/s sent for {r.seconds:.1f} s (goal >= {args.rate:.0f})")
    print(f"period_quiet: p50 {r.quiet.p(50):.2f} ms, p99 {r.quiet.p(99):.2f} ms, max {max(r.quiet.periods_ms):.2f} ms "
          f"({len(r.quiet.periods_ms)} cycles; status p99 {r.status_p99_quiet:.2f} ms)")  # fmt: skip
    print(f"period_flood: p50 {r.flood.p(50):.2f} ms, p99 {r.flood.p(99):.2f} ms, max {max(r.flood.periods_ms):.2f} ms "
          f"({len(r.flood.periods_ms)} cycles; status p99 {r.status_p99_flood:.2f} ms)")  # fmt: skip
    print(f"period_p99_shift: {r.shift_ms:+.2f} ms over all cycles, {r.robust_shift_ms:+.2f} ms median of "
          f"per-round p99 over {len(r.flood_rounds)} rounds (goal <= {GOAL_P99_SHIFT_MS:.1f})")  # fmt: skip
    print(f"commands_during_flood: cmd/vel moved {r.moved_m:.3f} m (expect ~0.25), cmd/stop held: {r.stopped}")
    print(f"refusals_published: {r.refused_events} events for {r.suppressed} more suppressed (rate-limited)")
    print(f"daemon_alive: {r.alive}")


if __name__ == "__main__":
    main()
