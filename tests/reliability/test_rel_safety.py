"""The sonar veto holds through the real daemon and the real ARCOS driver: driving at full speed
at a wall (or backing into a corner) stops short of it, with room to brake (and, with the coast guard,
room to coast on for the base watchdog if the link died)."""

from __future__ import annotations

import math
from pathlib import Path

from tests.reliability.harness import live_daemon, rel_config


async def test_driving_at_a_wall_stops_short_of_it(tmp_path: Path) -> None:
    # office world: the start pose faces 4 m of open floor with a corner 0.8 m behind it
    async with live_daemon(rel_config(tmp_path, "sim.time_scale=4")) as r:
        for v, seconds in ((-0.3, 8.0), (0.5, 16.0)):  # back into the corner, then full speed ahead
            x0, y0 = r.body.x, r.body.y
            await r.stream("vel", {"v": v, "omega": 0.0}, seconds, rate=20)
            moved = math.hypot(r.body.x - x0, r.body.y - y0)
            assert r.body.collisions == 0, f"v {v}: hit the wall after {moved:.2f} m"
            assert moved > (1.5 if v > 0 else 0.2), f"v {v}: only moved {moved:.2f} m"
            ahead = r.body.heading if v > 0 else r.body.heading + math.pi
            world, b = r.sim.world, r.body
            cone = [ahead + math.radians(a) for a in range(-60, 61, 5)]
            clearance = min(world.ray_range(b.x, b.y, a, 10.0) for a in cone) - b.radius
            assert 0.02 < clearance < 0.6, f"v {v}: stopped {clearance:.2f} m from what is ahead"
            assert b.v == 0.0
