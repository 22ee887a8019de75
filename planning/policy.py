"""The policy: the direction of best value, the greedy rollout and a step bounded by the navigable area.

Policy (armstrong-boticelli.txt eq. 6): pi(s) = argmax_a ( r(s, a) + gamma V(s') ), evaluated here
over `n_directions` headings at a short look-ahead L with the same reward rate and discount per
metre as the value function (``L R(s') + gamma^L V(s')``), and compared with staying put. Only
admissible moves count: every point of the straight segment at `check_spacing` keeps the hard
clearances and, for the executed step, lies inside the navigation polygon. A robot that already
violates a clearance (a new obstacle point appeared next to it) may only move so that its margin
does not shrink.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from planning.rewards import HardLimits, points_in_polygon

F64 = NDArray[np.float64]
ValueFn = Callable[[F64], F64]


@dataclass(frozen=True, slots=True)
class PolicyParams:
    n_directions: int = 32
    lookahead: float = 0.1  # [m] length of one greedy move
    rollout_length: float = 1.5  # [m] the path shown with a plan
    check_spacing: float = 0.02  # [m] points tested along a move
    min_step: float = 0.02  # [m] shorter greedy moves are not worth one
    # [m] the executed step must be longer: the motion takes a target within its 3 cm tolerance as
    # reached at once (cluttered, B12 by the partition: the same 2.5 cm target 47 cycles running)
    min_target: float = 0.04
    min_gain: float = 1e-9  # a move must beat staying by this much

    def __post_init__(self) -> None:
        if self.n_directions < 4 or self.lookahead <= 0 or self.check_spacing <= 0:
            raise ValueError("need n_directions >= 4, lookahead > 0, check_spacing > 0")


@dataclass(frozen=True)
class Admissible:
    """Which straight moves from `start` are allowed (see the module docstring)."""

    limits: HardLimits
    start: tuple[float, float]
    spacing: float
    use_polygon: bool = True

    def __post_init__(self) -> None:
        m0 = float(self.limits.margin(np.array([self.start]))[0])
        object.__setattr__(self, "_floor", min(0.0, m0))

    def ok_points(self, xy: F64) -> NDArray[np.bool_]:
        q = np.asarray(xy, np.float64).reshape(-1, 2)
        ok = self.limits.margin(q) >= self._floor  # type: ignore[attr-defined]
        if self.use_polygon and self.limits.polygon is not None:
            ok &= points_in_polygon(q, self.limits.polygon)
        return ok

    def free_length(self, a: F64, angles: F64, max_len: float) -> F64:
        """Longest admissible prefix [m] of the moves from point `a` along each angle (A,)."""
        n = max(1, math.ceil(max_len / self.spacing))
        s = np.linspace(max_len / n, max_len, n)
        c, si = np.cos(angles), np.sin(angles)
        pts = np.stack([a[0] + s[None, :] * c[:, None], a[1] + s[None, :] * si[:, None]], axis=2)
        ok = self.ok_points(pts.reshape(-1, 2)).reshape(len(angles), n)
        first_bad = np.where(ok.all(axis=1), n, np.argmin(ok, axis=1))
        return np.where(first_bad == 0, 0.0, s[np.maximum(first_bad - 1, 0)])

    def segment_ok(self, a: F64, b: F64) -> bool:
        d = float(np.hypot(b[0] - a[0], b[1] - a[1]))
        n = max(1, math.ceil(d / self.spacing))
        t = np.linspace(1.0 / n, 1.0, n)[:, None]
        return bool(self.ok_points(a[None, :] + t * (b - a)[None, :]).all())


def q_values(value: ValueFn, reward: ValueFn, pts: F64, lengths: F64, gamma: float) -> F64:
    """``L R(s') + gamma^L V(s')`` for arrival points (N, 2) reached by moves of length L (N,)."""
    return lengths * reward(pts) + gamma**lengths * value(pts)


def greedy_step(
    value: ValueFn,
    reward: ValueFn,
    adm: Admissible,
    at: F64,
    params: PolicyParams,
    gamma: float,
) -> tuple[F64 | None, float, float]:
    """Best admissible move of length <= lookahead from `at`: (arrival point or None, its Q, Q of staying)."""
    ang = np.arange(params.n_directions, dtype=np.float64) * (2 * math.pi / params.n_directions)
    L = params.lookahead
    lens = adm.free_length(at, ang, L)
    ok = lens >= L - 1e-9
    if not ok.any():  # boxed in: shortened moves then
        ok = lens >= params.min_step
    pts = np.column_stack([at[0] + lens * np.cos(ang), at[1] + lens * np.sin(ang)])
    # staying (a move of length L that ends where it starts) is scored with the moves
    allq = q_values(value, reward, np.vstack([pts, at]), np.append(np.maximum(lens, 1e-9), L), gamma)
    q_stay = float(allq[-1])
    if not ok.any():
        return None, -math.inf, q_stay
    q = np.where(ok, allq[:-1], -np.inf)
    k = int(np.argmax(q))
    if q[k] <= q_stay + params.min_gain:
        return None, float(q[k]), q_stay
    return pts[k], float(q[k]), q_stay


def rollout(
    value: ValueFn,
    reward: ValueFn,
    adm: Admissible,
    start: F64,
    params: PolicyParams,
    gamma: float,
    stop: Callable[[F64], bool] | None = None,
) -> F64:
    """Greedy path (P, 2) from `start` (included) for up to `rollout_length` [m]."""
    path = [np.asarray(start, np.float64)]
    travelled = 0.0
    while travelled < params.rollout_length - 1e-9:
        nxt, _, _ = greedy_step(value, reward, adm, path[-1], params, gamma)
        if nxt is None:
            break
        prev = np.array(path[:-1]) if len(path) > 1 else np.zeros((0, 2))
        if len(prev) and np.min(np.hypot(*(prev - nxt).T)) < 0.5 * params.lookahead:
            break  # it turned back: a value maximum (loitering at a goal) or a dither
        travelled += float(np.hypot(*(nxt - path[-1])))
        path.append(nxt)
        if stop is not None and stop(nxt):
            break
    return np.array(path)


def choose_target(path: F64, adm: Admissible, max_step: float, min_step: float) -> F64 | None:
    """The farthest path point within `max_step` [m] of arc whose straight move is admissible.

    Falls back to the first path point's direction shortened to its admissible length.
    """
    if len(path) < 2:
        return None
    start = path[0]
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    idx = np.flatnonzero((arc <= max_step + 1e-9) & (arc > 0))
    for i in idx[::-1]:
        if adm.segment_ok(start, path[i]):
            tgt = path[i]
            break
    else:
        d = path[1] - start
        ang = math.atan2(d[1], d[0])
        ln = float(adm.free_length(start, np.array([ang]), min(max_step, float(np.hypot(*d))))[0])
        tgt = start + ln * np.array([math.cos(ang), math.sin(ang)])
    if float(np.hypot(*(tgt - start))) < min_step:
        return None
    return np.asarray(tgt, np.float64)
