"""Is exploring getting anywhere? A robot that dithers in place seeing nothing new gives up what it pursues.

The planner's cones can hold a robot in a limit cycle: two attractors on either side, a step
toward one makes the other the better (office, focus: 20 cycles to and fro between two poses
0.28 m apart, facing north, then south, seeing nothing new). The frontier's own rule (a point
three LOOKs saw from near is given up) never fires when the robot faces away from the points
that pull it. So the cycle keeps the last LOOKs: when all of them stood within `radius` of their
centroid and together saw fewer than `min_new` new floor cells, the attractors the plans pursued
over them are handed back to be given up, and the watch starts afresh.

A long transit over explored floor sees nothing new either, but it moves: the radius tells the two apart.

A to-and-fro between the same two poses is given up sooner: LOOKs that repeat A, B, A, B, A (each
within `repeat` of the pose two LOOKs before) repeat their scans, and so their plans, for ever
(office, B12, explore: 14 cycles between two poses 0.26 m apart by the east wall, pursuing the same
point, before the eight-LOOK watch saw fewer than `min_new` new cells among them).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]
Look = tuple[float, float, int, tuple[float, float] | None]  # x, y [m], new cells, the attractor pursued


@dataclass(frozen=True, slots=True)
class ProgressParams:
    looks: int = 8  # LOOKs the watch spans
    radius: float = 0.5  # [m] every one of them within this of their centroid: in place
    min_new: int = 10  # new floor cells (0.1 m cells: 0.1 m^2) over them that count as progress
    repeats: int = 5  # LOOKs of a to-and-fro (A, B, A, B, A) that are given up at once ...
    repeat: float = 0.05  # [m] ... each this near the pose two LOOKs before

    def __post_init__(self) -> None:
        if self.looks < 2 or self.radius <= 0 or self.min_new < 1:
            raise ValueError("progress: looks must be >= 2, radius > 0 and min_new >= 1")
        if not 3 <= self.repeats <= self.looks or self.repeat <= 0:
            raise ValueError("progress: repeats must be in [3, looks] and repeat > 0")


class ExploreProgress:
    def __init__(self, params: ProgressParams | None = None) -> None:
        self.params = params or ProgressParams()
        self._looks: deque[Look] = deque(maxlen=self.params.looks)
        self.stalls = 0  # how often the watch gave up (diagnostics)

    def add(self, x: float, y: float, new_cells: int, pursued: tuple[float, float] | None) -> F64:
        """One LOOK at (x, y) [m] that saw `new_cells` new floor cells and the attractor its plan
        pursues (None: none); returns the pursued attractors (K, 2, each once) to give up, usually none."""
        p = self.params
        self._looks.append((x, y, new_cells, pursued))
        looks = list(self._looks)
        if self._to_and_fro(looks):
            looks = looks[-p.repeats :]
        elif not self._in_place(looks):
            return np.zeros((0, 2))
        stale = [q for _, _, _, q in looks if q is not None]
        self._looks.clear()
        self.stalls += 1
        return np.unique(np.array(stale, np.float64).reshape(-1, 2), axis=0)

    def _in_place(self, looks: list[Look]) -> bool:
        """All `looks` LOOKs within `radius` of their centroid, seeing fewer than `min_new` new cells."""
        p = self.params
        if len(looks) < p.looks:
            return False
        xy = np.array([(a, b) for a, b, _, _ in looks])
        return bool(np.all(np.hypot(*(xy - xy.mean(axis=0)).T) <= p.radius)) and _new(looks) < p.min_new

    def _to_and_fro(self, looks: list[Look]) -> bool:
        """The last `repeats` LOOKs each within `repeat` of the one two before, seeing little new."""
        p = self.params
        if len(looks) < p.repeats:
            return False
        xy = np.array([(a, b) for a, b, _, _ in looks[-p.repeats :]])
        return bool(np.all(np.hypot(*(xy[2:] - xy[:-2]).T) <= p.repeat)) and _new(looks[-p.repeats :]) < p.min_new


def _new(looks: list[Look]) -> int:
    return sum(n for _, _, n, _ in looks)
