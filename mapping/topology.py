"""Topological map from the features and viewpoint suggestions (Gartshore et al., sec. 2).

Nodes are the world features; links between them are barriers until a sight line proves
otherwise: a link crossed by the line from a camera to a feature it saw (the visibility
constraint) is an opening. Viewpoint suggestions point the robot at what is least known:
features with a large covariance (seen from across their long axis) and long barriers (seen
face-on, to find edges in between and so new passages).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class TopologicalMap:
    """Nodes (N, 2) [m], their covariances and confidences, links (L, 2) and which are openings."""

    nodes: F64
    node_ids: tuple[int, ...]
    node_cov: F64  # (N, 2, 2)
    confidence: F64  # (N,)
    links: NDArray[np.intp]  # (L, 2) node indices
    opening: NDArray[np.bool_]  # (L,)

    @property
    def barriers(self) -> NDArray[np.intp]:
        return self.links[~self.opening]

    @property
    def openings(self) -> NDArray[np.intp]:
        return self.links[self.opening]

    def segments(self, barriers_only: bool = True) -> F64:
        """Link end points (K, 2, 2) [m]."""
        ln = self.barriers if barriers_only else self.links
        return self.nodes[ln] if len(ln) else np.zeros((0, 2, 2))

    def blocked(self, a: F64, b: F64, ignore: Sequence[int] = ()) -> NDArray[np.bool_]:
        """Whether each segment a (K, 2) -> b (K, 2) crosses a barrier not touching `ignore` nodes."""
        bar = self.barriers
        if len(ignore):
            bar = bar[~np.isin(bar, np.asarray(ignore)).any(axis=1)]
        if len(bar) == 0:
            return np.zeros(len(a), dtype=bool)
        x = crosses(np.asarray(a, np.float64), np.asarray(b, np.float64), self.nodes[bar[:, 0]], self.nodes[bar[:, 1]])
        return np.asarray(x.any(axis=1), dtype=bool)


def crosses(p1: F64, p2: F64, q1: F64, q2: F64) -> NDArray[np.bool_]:
    """Proper crossings of segments p1-p2 (K, 2) with q1-q2 (L, 2): (K, L)."""

    def orient(a: F64, b: F64, c: F64) -> F64:
        return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (c[..., 0] - a[..., 0])

    P1, P2 = p1[:, None, :], p2[:, None, :]
    Q1, Q2 = q1[None, :, :], q2[None, :, :]
    d1, d2 = orient(Q1, Q2, P1), orient(Q1, Q2, P2)
    d3, d4 = orient(P1, P2, Q1), orient(P1, P2, Q2)
    return (d1 * d2 < 0) & (d3 * d4 < 0)


def delaunay_links(nodes: F64) -> NDArray[np.intp]:
    """Edges (L, 2) of the Delaunay triangulation of the nodes."""
    n = len(nodes)
    if n < 2:
        return np.zeros((0, 2), np.intp)
    if n == 2:
        return np.array([[0, 1]], np.intp)
    lo, hi = nodes.min(axis=0) - 1.0, nodes.max(axis=0) + 1.0
    sub = cv2.Subdiv2D((float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])))
    for x, y in nodes:
        sub.insert((float(x), float(y)))
    tri = np.asarray(sub.getTriangleList(), np.float64).reshape(-1, 3, 2)
    out: set[tuple[int, int]] = set()
    if len(tri):
        # triangle corners back to node indices (Subdiv2D stores float32 copies of the nodes)
        d = np.linalg.norm(tri.reshape(-1, 1, 2) - nodes[None, :, :], axis=2)
        idx = np.argmin(d, axis=1).reshape(-1, 3)
        ok = (d.min(axis=1) < 1e-4).reshape(-1, 3).all(axis=1)
        for t in idx[ok]:
            for u, v in ((t[0], t[1]), (t[1], t[2]), (t[0], t[2])):
                if u != v:
                    out.add((int(min(u, v)), int(max(u, v))))
    if not out:  # collinear nodes: chain them in order along the line
        order = np.argsort(nodes @ (nodes[-1] - nodes[0]))
        return np.column_stack([order[:-1], order[1:]]).astype(np.intp)
    return np.array(sorted(out), np.intp)


def build_topology(
    nodes: F64,
    node_ids: Sequence[int],
    node_cov: F64,
    confidence: F64,
    sight_from: F64,
    sight_to: NDArray[np.intp],
    max_link: float = math.inf,
) -> TopologicalMap:
    """The map from nodes and sight lines (camera xy (S, 2) -> node index (S,)).

    Departure: the paper starts from all links between the nodes; we start from the Delaunay
    triangulation (the near-neighbour links a barrier between corners would be), since the
    complete graph's long links cross one another and cannot all be barriers.
    """
    nodes = np.asarray(nodes, np.float64).reshape(-1, 2)
    links = delaunay_links(nodes)
    if len(links) and math.isfinite(max_link):
        ln = np.linalg.norm(nodes[links[:, 0]] - nodes[links[:, 1]], axis=1)
        links = links[ln <= max_link]
    opening = np.zeros(len(links), dtype=bool)
    if len(links) and len(sight_to):
        x = crosses(np.asarray(sight_from, np.float64), nodes[sight_to], nodes[links[:, 0]], nodes[links[:, 1]])
        # a sight line to a link's own end node cannot prove the link open
        own = (sight_to[:, None] == links[None, :, 0]) | (sight_to[:, None] == links[None, :, 1])
        opening = (x & ~own).any(axis=0)
    return TopologicalMap(
        nodes, tuple(int(i) for i in node_ids), np.asarray(node_cov), np.asarray(confidence), links, opening
    )


class Reason(enum.Enum):
    COVARIANCE = "covariance"
    BARRIER = "barrier"


@dataclass(frozen=True, slots=True)
class Viewpoint:
    """A pose [m, m, rad] to look from, its score and why."""

    x: float
    y: float
    heading: float
    score: float
    reason: Reason
    target: int  # node index (COVARIANCE) or link index into barriers (BARRIER)


def suggest_viewpoints(
    topo: TopologicalMap,
    robot_xy: F64,
    *,
    n: int = 5,
    standoff: float = 1.2,
    clearance: float = 0.35,
    sigma_ref: float = 0.02,
    barrier_min_length: float = 0.8,
    length_ref: float = 1.0,
) -> list[Viewpoint]:
    """Up to `n` viewpoints, best first, toward uncertain features and long barriers.

    A feature's viewpoint is `standoff` from it along its covariance's minor axis (so the next
    ray crosses the long axis), on the side nearer the robot; scored by its major std over
    `sigma_ref`. A barrier's is `standoff` from its midpoint along its normal, on the robot's
    side, scored by length over `length_ref`. Viewpoints within `clearance` of a node or a
    barrier are dropped (obstacle avoidance).
    """
    robot = np.asarray(robot_xy, np.float64)
    cands: list[Viewpoint] = []
    for i, (m, c) in enumerate(zip(topo.nodes, topo.node_cov, strict=True)):
        w, v = np.linalg.eigh(c)
        minor = v[:, 0]
        opts = [m + standoff * minor, m - standoff * minor]
        pos = min(opts, key=lambda q: float(np.sum((q - robot) ** 2)))
        h = math.atan2(m[1] - pos[1], m[0] - pos[0])
        cands.append(Viewpoint(float(pos[0]), float(pos[1]), h, math.sqrt(w[1]) / sigma_ref, Reason.COVARIANCE, i))
    for j, (a, b) in enumerate(topo.segments()):
        ln = float(np.linalg.norm(b - a))
        if ln < barrier_min_length:
            continue
        mid = 0.5 * (a + b)
        nrm = np.array([-(b - a)[1], (b - a)[0]]) / ln
        if (robot - mid) @ nrm < 0:
            nrm = -nrm
        pos = mid + standoff * nrm
        h = math.atan2(mid[1] - pos[1], mid[0] - pos[0])
        cands.append(Viewpoint(float(pos[0]), float(pos[1]), h, ln / length_ref, Reason.BARRIER, j))
    if not cands:
        return []
    pts = np.array([[c.x, c.y] for c in cands])
    ok = np.ones(len(cands), dtype=bool)
    if len(topo.nodes):
        dn = np.linalg.norm(pts[:, None, :] - topo.nodes[None, :, :], axis=2).min(axis=1)
        ok &= dn >= clearance
    segs = topo.segments()
    if len(segs):
        ok &= point_segment_distance(pts, segs[:, 0], segs[:, 1]).min(axis=1) >= clearance
    kept = [c for c, k in zip(cands, ok, strict=True) if k]
    kept.sort(key=lambda c: -c.score)
    return kept[:n]


def point_segment_distance(p: F64, a: F64, b: F64) -> F64:
    """Distances (K, L) from points (K, 2) to segments a-b (L, 2)."""
    ab = b - a
    t = np.einsum("kld,ld->kl", p[:, None, :] - a[None], ab) / np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    t = np.clip(t, 0.0, 1.0)
    q = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - q, axis=2)


def surface_points(nodes: F64, tol: float = 0.02, max_gap: float = 0.3) -> NDArray[np.bool_]:
    """Nodes (N, 2) inside a straight run of nodes: texture on a face, not an object's corner.

    A node is a surface point when two other nodes within `max_gap` [m] lie on opposite sides of
    it and it is within `tol` [m] of the line through them (paper sec. 2: some maxima "are
    detected on the walls"; the map analysis tells them from boundaries). The ends of a run and
    corners (where the run turns) are not.
    """
    p = np.asarray(nodes, np.float64).reshape(-1, 2)
    n = len(p)
    out = np.zeros(n, dtype=bool)
    if n < 3:
        return out
    d = p[None, :, :] - p[:, None, :]  # (i, j) vector from i to j
    dist = np.linalg.norm(d, axis=2)
    for i in range(n):
        nb = np.flatnonzero((dist[i] > 1e-9) & (dist[i] <= max_gap))
        if len(nb) < 2:
            continue
        v = d[i, nb]  # (K, 2)
        opposite = (v @ v.T) < 0  # pairs on opposite sides of i
        ja, kb = np.nonzero(np.triu(opposite, 1))
        if len(ja) == 0:
            continue
        a, b = p[nb[ja]], p[nb[kb]]
        ab = b - a
        off = np.abs(ab[:, 0] * (p[i, 1] - a[:, 1]) - ab[:, 1] * (p[i, 0] - a[:, 0])) / np.linalg.norm(ab, axis=1)
        out[i] = bool((off <= tol).any())
    return out
