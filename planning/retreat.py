"""Back out of a dead end along the path the robot drove.

A boxed-in robot (no admissible move goes where the value leads) repeats the same scan from the
same spot and gets the same plan. Giving up the attractor it leads to helps a robot that can move
elsewhere; one that stands against a wall, inside its hard clearance, with nothing of the
navigation polygon round it to move into, may not move at all (office, B12, explore: 0.07 m from
the east wall's face, 30 cycles still, every attractor given up, exploring ended at 0.69 of the
floor). The floor its body swept to get there is free: the retreat goes back to an earlier LOOK
pose whose straight chord stays within `tolerance` of that path, the farthest within `back`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from mapping.topology import point_segment_distance

F64 = NDArray[np.float64]


def distance_to_path(points: F64, path: F64) -> F64:
    """Distance [m] of points (N, 2) to the polyline (P, 2), P >= 1."""
    q = np.asarray(points, np.float64).reshape(-1, 2)
    p = np.asarray(path, np.float64).reshape(-1, 2)
    if len(p) == 1:
        return np.hypot(*(q - p[0]).T)
    return point_segment_distance(q, p[:-1], p[1:]).min(axis=1)


def retreat_index(
    trail: F64, back: float = 0.5, tolerance: float = 0.1, min_back: float = 0.15, spacing: float = 0.05
) -> int | None:
    """Which point of `trail` (N, 2: the LOOK positions, oldest first) to back out to from its last.

    Walking back over the earlier positions, each one whose straight chord from here keeps within
    `tolerance` [m] of the trail between them is a candidate; the walk stops at the first beyond
    `back` [m] or the first whose chord leaves the path. The last candidate is the target if it is
    at least `min_back` away, else None (the robot has no driven path to back along).
    """
    t = np.asarray(trail, np.float64).reshape(-1, 2)
    if len(t) < 2:
        return None
    here = t[-1]
    best: int | None = None
    for k in range(len(t) - 2, -1, -1):
        d = float(np.hypot(*(t[k] - here)))
        n = max(2, math.ceil(d / spacing) + 1)
        chord = here[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (t[k] - here)[None, :]
        if float(np.max(distance_to_path(chord, t[k:]))) > tolerance:
            break
        best = k
        if d >= back:
            break
    if best is None or float(np.hypot(*(t[best] - here))) < min_back:
        return None
    return best
