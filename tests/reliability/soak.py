"""Soak: the simulated robot (Pioneer + PTU + camera, office world) driven by a teleop pattern over
Zenoh while a fault hits one of its links every few seconds; nothing may crash or collide and the
process memory must stay flat.

The real daemon runs in this process on the built-in sim (SimHost: devices on ptys in their own
thread). Each round: inject a random fault (base: drop, garbage, bit flips, delay spikes short
and long, mute, unplug; PTU: errors, power cycle, mute, unplug; camera: unplug, stall, garbage
frames), wait for it to end, then wait until the hit device is nominal again (that is a fault
survived), then a short gap. Meanwhile a teleop client keeps sending `cmd/vel` (cruise, arcs,
turns on the spot, short reversing; re-engaged after a base loss like an operator would).
Invariants, checked all along: the daemon task lives, Body.collisions stays 0, the status keeps
coming while the base is ready. Time is scaled (sim.time_scale) so CI runs a short version.

    python -m tests.reliability.soak --minutes 30            # by hand (real minutes)
    python -m tests.reliability.soak --minutes 0.75 --time-scale 3
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import gc
import math
import random
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tests.reliability.harness import Live, live_daemon, rel_config

# (device, fault, value, min duration, max duration) [s sim clock]
FAULTS: tuple[tuple[str, str, float | None, float, float], ...] = (
    ("pioneer", "drop", 0.3, 1.0, 3.0),
    ("pioneer", "garbage", 0.3, 1.0, 3.0),
    ("pioneer", "bitflip", 0.002, 1.0, 3.0),
    ("pioneer", "delay", 0.4, 1.0, 2.0),  # a spike shorter than sip_timeout
    ("pioneer", "delay", 1.5, 1.0, 2.0),  # longer: a link loss
    ("pioneer", "mute", None, 1.0, 3.0),
    ("pioneer", "unplug", None, 1.0, 4.0),
    ("ptu", "errors", 1.0, 2.0, 7.0),
    ("ptu", "power_cycle", None, 0.1, 0.1),
    ("ptu", "mute", None, 1.0, 4.0),
    ("ptu", "unplug", None, 2.0, 12.0),
    ("camera", "unplug", None, 1.0, 3.0),
    ("camera", "mute", None, 1.0, 4.0),
    ("camera", "garbage", 0.5, 1.0, 3.0),
)
RECOVERY = 20.0  # [s sim clock] a device must be nominal again this soon after its fault ends
# (v [m/s], omega [rad/s], seconds) of a teleop client: cruise, arcs, spins, a short reverse
PATTERNS: tuple[tuple[float, float, float], ...] = (
    (0.3, 0.0, 3.0),
    (0.25, 0.4, 3.0),
    (0.25, -0.4, 3.0),
    (0.0, 0.8, 2.0),
    (0.0, -0.8, 2.0),
    (0.4, 0.0, 2.0),
    (-0.1, 0.0, 1.0),
)
SOAK_CONFIG = (
    "ptu={port: 'sim://ptu'}",
    "camera.source=sim",
    "camera.width=160",
    "camera.height=120",
    "camera.thumbnail_period=0.5",
    "camera.lost_after=1.5",
)


@dataclass
class SoakResult:
    seconds: float  # real
    sim_seconds: float
    injected: collections.Counter[str] = field(default_factory=collections.Counter)
    survived: int = 0
    not_recovered: list[str] = field(default_factory=list)
    collisions: int = 0
    rss_start_mb: float = 0.0
    rss_end_mb: float = 0.0
    distance_m: float = 0.0
    link_losses: int = 0
    errors: list[str] = field(default_factory=list)
    fault: str = ""  # the fault of the current round (what a collision message names)

    @property
    def faults(self) -> int:
        return sum(self.injected.values())

    @property
    def rss_growth(self) -> float:
        return self.rss_end_mb / self.rss_start_mb - 1.0 if self.rss_start_mb else 0.0

    def lines(self) -> list[str]:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(self.injected.items()))
        return [
            f"soak_time: {self.seconds:.0f} s real, {self.sim_seconds:.0f} s simulated",
            f"faults_injected: {self.faults} ({kinds})",
            f"faults_survived: {self.survived} of {self.faults}"
            + (f" (not recovered: {', '.join(self.not_recovered)})" if self.not_recovered else ""),
            f"collisions: {self.collisions} (goal 0)",
            f"rss: start {self.rss_start_mb:.1f} MB, end {self.rss_end_mb:.1f} MB"
            f" ({self.rss_growth:+.1%}, goal within 10%)",
            f"driven: {self.distance_m:.1f} m, base link losses {self.link_losses}",
            f"errors: {len(self.errors)}" + (f" ({'; '.join(self.errors[:5])})" if self.errors else ""),
        ]


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return 0.0


def nominal(r: Live, device: str) -> bool:
    dev = r.daemon.devices
    assert dev is not None
    if device == "pioneer":
        return r.base_link == "ready"
    if device == "ptu":
        return bool(dev.ptu.initialised) and dev.ptu.link_state.value == "ready"
    return bool(dev.camera.state.value == "ok") and not r.ctl.state.paused


async def teleop(r: Live, rng: random.Random, stop: asyncio.Event) -> None:
    """A teleop client at 20 Hz (real): random patterns; after a base loss it simply carries on."""
    while not stop.is_set():
        v, w, secs = rng.choice(PATTERNS)
        end = r.now() + secs
        while r.now() < end and not stop.is_set():
            r.send("vel", {"v": v, "omega": w})
            await asyncio.sleep(0.05)


async def watch(r: Live, res: SoakResult, stop: asyncio.Event, task: asyncio.Task[Any] | None) -> None:
    """Invariants all along: no collision, status flowing while the base is ready, events trimmed."""
    last_status = time.monotonic()
    n_status = 0
    while not stop.is_set():
        await asyncio.sleep(0.25)
        if r.body.collisions and not res.errors:
            b, ctl = r.body, r.daemon.control
            res.errors.append(f"collision at ({b.x:.2f}, {b.y:.2f}) heading {math.degrees(b.heading):.0f} deg, "
                              f"v {b.v:.2f} m/s (commanded {b.v_cmd:.2f}), round of {res.fault}, "
                              f"veto {ctl.state.veto if ctl else None!r}")  # fmt: skip
        with r.lock:
            n = len(r.status)
            del r.status[:-5]  # keep memory flat: the soak would otherwise hold every status
            del r.events[:-500]
        if n != n_status or r.base_link != "ready":
            last_status, n_status = time.monotonic(), min(n, 5)
        elif time.monotonic() - last_status > 3.0:
            res.errors.append("state/status stopped while the base was ready")
            last_status = time.monotonic()


async def soak(minutes: float, time_scale: float, seed: int = 0, tmp: Path | None = None) -> SoakResult:
    rng = random.Random(seed)
    tmp = tmp or Path(tempfile.mkdtemp(prefix="robotd-soak-"))
    cfg = rel_config(tmp, *SOAK_CONFIG, f"sim.time_scale={time_scale}", f"sim.seed={seed}")
    t_start = time.monotonic()
    res = SoakResult(0.0, 0.0)
    async with live_daemon(cfg) as r:
        await r.until(lambda: all(nominal(r, d) for d in ("pioneer", "ptu", "camera")), 30, "all devices up")
        stop = asyncio.Event()
        tasks = [
            asyncio.create_task(teleop(r, rng, stop), name="soak-teleop"),
            asyncio.create_task(watch(r, res, stop, None), name="soak-watch"),
        ]
        sim_t0 = r.now()
        deadline = time.monotonic() + minutes * 60.0
        rss_at = t_start + 0.2 * minutes * 60.0  # after warm-up (allocator, caches, first frames)
        base0 = r.base.counters.link_losses
        try:
            while time.monotonic() < deadline:
                if not res.rss_start_mb and time.monotonic() >= rss_at:
                    gc.collect()
                    res.rss_start_mb = rss_mb()
                device, fault, value, lo, hi = rng.choice(FAULTS)
                duration = rng.uniform(lo, hi)
                res.fault = f"{device}.{fault}"
                res.injected[res.fault] += 1
                r.sim.inject(device, fault, value, duration)  # type: ignore[arg-type]
                await r.hold(duration + 0.2)
                try:
                    await r.until(lambda: nominal(r, device), RECOVERY / time_scale + 5, "recovery")  # noqa: B023
                    res.survived += 1
                except AssertionError:
                    res.not_recovered.append(f"{device}.{fault}")
                await r.hold(rng.uniform(1.0, 3.0))
                if r.daemon.devices is None or not r.ctl:
                    res.errors.append("daemon lost its devices")
                    break
        finally:
            stop.set()
            await asyncio.gather(*tasks, return_exceptions=True)
        gc.collect()
        res.rss_end_mb = rss_mb()
        res.collisions = r.body.collisions
        res.distance_m = r.body.distance
        res.link_losses = r.base.counters.link_losses - base0
        res.sim_seconds = r.now() - sim_t0
        if not res.rss_start_mb:
            res.rss_start_mb = res.rss_end_mb
    res.seconds = time.monotonic() - t_start
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=30.0, help="real minutes (default 30)")
    ap.add_argument("--time-scale", type=float, default=1.0, help="simulated seconds per real second")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from robotd.logs import setup_logging

    setup_logging("error", "console")
    res = asyncio.run(soak(args.minutes, args.time_scale, args.seed))
    for line in res.lines():
        print(line)
    ok = not res.errors and not res.not_recovered and res.collisions == 0 and abs(res.rss_growth) <= 0.10
    raise SystemExit(0 if ok else 1)


if __name__ == "__main__":
    main()
