"""THINK time per cycle for each mapping method, measured inside the real daemon.

Runs the daemon in-process on simulated devices (robotd.acceptance.run_once: auto mode toward the
world's goal) for a few cycles per method and prints the median and 90th percentile of the THINK
phase (the worker-thread call: the method, point accumulation, goal detection and the plan) and of
its parts. Goal: THINK <= 100 ms per cycle (issue #8).

    python bench/bench_think.py [--cycles 8] [--world office] [--methods focus,edges,boticelli]

Wall time of the worker thread: on a loaded machine it includes waiting for the CPU and the GIL,
so run it on a quiet machine for the figure that matters. A boticelli LOOK is a 15-position PTU
scan (30 frames); its THINK trains the ALN on that scan.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
from pathlib import Path

from robotd.acceptance import run_once
from robotd.cycle import CycleRecord
from robotd.logs import setup_logging


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


async def measure(world: str, method: str, cycles: int) -> dict[str, list[float]]:
    timings: dict[str, list[float]] = {}

    def on_record(rec: CycleRecord) -> None:
        for k, v in rec.timings.items():
            timings.setdefault(k, []).append(v * 1e3)

    with tempfile.TemporaryDirectory(prefix="bench-think-") as tmp:
        await run_once(world, method, 0, budget_cycles=cycles, time_scale=2.0, state_dir=Path(tmp),
                       on_record=on_record)  # fmt: skip
    return timings


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=8)
    ap.add_argument("--world", default="office")
    ap.add_argument("--methods", default="focus,edges,boticelli")
    args = ap.parse_args()
    setup_logging("error", "console")
    for method in args.methods.split(","):
        t = asyncio.run(measure(args.world, method, args.cycles))
        think = t.get("think", [])
        if not think:
            print(f"think_{method}: no cycles completed")
            continue
        print(f"think_{method}: median {statistics.median(think):.1f} ms, p90 {pct(think, 0.9):.1f} ms over "
              f"{len(think)} cycles (goal <= 100 ms)")  # fmt: skip
        parts = [k for k in t if k not in ("think", "look", "drive")]
        for k in parts:
            print(f"  {k}: median {statistics.median(t[k]):.1f} ms, p90 {pct(t[k], 0.9):.1f} ms")
        print(f"  look: median {statistics.median(t['look']):.0f} ms (wall; PTU and camera time, not THINK)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
