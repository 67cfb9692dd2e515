"""Plane geometry of the safety constraints: points, segments and simple polygons, vectorised.

Polygons are ``(n, 2)`` arrays of vertices in order (either orientation; the closing edge
from the last vertex back to the first is implied). Functions broadcast over many points
or segments against many edges at once, which is what the safety layer
(:mod:`planner.steering.safety`) does for every candidate heading of a step.

Distances are in metres. "Signed distance" to a polygon is negative inside.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "polygon_edges",
    "polygon_area",
    "is_simple",
    "self_intersection",
    "points_in_polygon",
    "point_segment_distance",
    "segments_intersect",
    "segment_segment_distance",
    "signed_distance",
    "segment_clearance",
    "triangulate",
]

_EPS = 1e-9


def polygon_edges(vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge start and end points ``(n, 2), (n, 2)`` of a closed polygon."""
    V = np.asarray(vertices, dtype=float)
    return V, np.roll(V, -1, axis=0)


def polygon_area(vertices: np.ndarray) -> float:
    """Signed area (shoelace): positive for counter-clockwise vertices, m^2."""
    A, B = polygon_edges(vertices)
    return 0.5 * float(np.sum(A[:, 0] * B[:, 1] - B[:, 0] * A[:, 1]))


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _proper_crossings(P0, P1, A, B) -> np.ndarray:
    """``(n, m)``: segments P0-P1 and A-B cross at a point interior to both (strict orientations)."""
    d = P1 - P0
    e = B - A
    o1 = _cross(d[:, None, 0], d[:, None, 1], A[None, :, 0] - P0[:, None, 0], A[None, :, 1] - P0[:, None, 1])
    o2 = _cross(d[:, None, 0], d[:, None, 1], B[None, :, 0] - P0[:, None, 0], B[None, :, 1] - P0[:, None, 1])
    o3 = _cross(e[None, :, 0], e[None, :, 1], P0[:, None, 0] - A[None, :, 0], P0[:, None, 1] - A[None, :, 1])
    o4 = _cross(e[None, :, 0], e[None, :, 1], P1[:, None, 0] - A[None, :, 0], P1[:, None, 1] - A[None, :, 1])
    scale = (np.hypot(d[:, None, 0], d[:, None, 1]) + np.hypot(e[None, :, 0], e[None, :, 1]) + 1.0) ** 2 * _EPS
    return ((o1 > scale) & (o2 < -scale) | (o1 < -scale) & (o2 > scale)) & ((o3 > scale) & (o4 < -scale) | (o3 < -scale) & (o4 > scale))


def _endpoint_distances(P0, P1, A, B) -> np.ndarray:
    """``(n, m)``: the least distance from an end of one segment to the other segment."""
    n, m = P0.shape[0], A.shape[0]
    ends = point_segment_distance(np.concatenate([P0, P1]), A, B)
    edge_ends = point_segment_distance(np.concatenate([A, B]), P0, P1).T
    return np.minimum(np.minimum(ends[:n], ends[n:]), np.minimum(edge_ends[:, :m], edge_ends[:, m:]))


def segments_intersect(P0, P1, A, B) -> np.ndarray:
    """Whether segments ``P0-P1`` (n, 2) and ``A-B`` (m, 2) touch or cross: ``(n, m)`` bool."""
    P0, P1, A, B = (np.asarray(x, dtype=float) for x in (P0, P1, A, B))
    proper = _proper_crossings(P0, P1, A, B)
    if proper.all():
        return proper
    # touching or collinear cases: an endpoint of one segment lies on the other
    return proper | (_endpoint_distances(P0, P1, A, B) <= 1e-9)


def point_segment_distance(P, A, B) -> np.ndarray:
    """Distance from each point ``P`` (n, 2) to each segment ``A-B`` (m, 2): ``(n, m)``."""
    P, A, B = (np.asarray(x, dtype=float) for x in (P, A, B))
    e = B - A
    ee = np.maximum(np.sum(e * e, axis=1), 1e-300)
    wx = P[:, None, 0] - A[None, :, 0]
    wy = P[:, None, 1] - A[None, :, 1]
    t = np.clip((wx * e[None, :, 0] + wy * e[None, :, 1]) / ee[None, :], 0.0, 1.0)
    return np.hypot(wx - t * e[None, :, 0], wy - t * e[None, :, 1])


def segment_segment_distance(P0, P1, A, B) -> np.ndarray:
    """Distance between segments ``P0-P1`` (n, 2) and edges ``A-B`` (m, 2): ``(n, m)`` (0 where they touch)."""
    P0, P1, A, B = (np.asarray(x, dtype=float) for x in (P0, P1, A, B))
    # Two segments that do not cross are closest at an end of one of them.
    dist = _endpoint_distances(P0, P1, A, B)
    return np.where(_proper_crossings(P0, P1, A, B) | (dist <= 1e-9), 0.0, dist)


def points_in_polygon(P, vertices, edges=None) -> np.ndarray:
    """Even-odd rule: which points ``P`` (n, 2) lie inside the polygon; ``(n,)`` bool.

    ``edges``: the polygon's :func:`polygon_edges`, when the caller keeps them.
    """
    P = np.asarray(P, dtype=float)
    A, B = polygon_edges(vertices) if edges is None else edges
    px, py = P[:, None, 0], P[:, None, 1]
    ax, ay, bx, by = A[None, :, 0], A[None, :, 1], B[None, :, 0], B[None, :, 1]
    straddle = (ay > py) != (by > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = ax + (py - ay) * (bx - ax) / (by - ay)
    crossings = np.sum(straddle & (px < x_cross), axis=1)
    return crossings % 2 == 1


def signed_distance(P, vertices, edges=None) -> np.ndarray:
    """Signed distance of points ``P`` (n, 2) to the polygon boundary: negative inside, m."""
    edges = polygon_edges(vertices) if edges is None else edges
    d = point_segment_distance(P, *edges).min(axis=1)
    return np.where(points_in_polygon(P, vertices, edges), -d, d)


def segment_clearance(P0, P1, vertices, edges=None) -> np.ndarray:
    """Clearance of segments ``P0-P1`` (n, 2) from the polygon's interior, m: ``(n,)``.

    The distance from the segment to the polygon where the whole segment lies outside;
    otherwise minus how deep it goes in (the deepest of its two ends and its midpoint, at
    least a millimetre), so that a crossing always counts as negative.
    """
    P0, P1 = np.asarray(P0, dtype=float), np.asarray(P1, dtype=float)
    edges = polygon_edges(vertices) if edges is None else edges
    gap = segment_segment_distance(P0, P1, *edges).min(axis=1)
    mid = 0.5 * (P0 + P1)
    sd = np.stack([signed_distance(P0, vertices, edges), signed_distance(P1, vertices, edges), signed_distance(mid, vertices, edges)])
    inside_any = (sd < 0).any(axis=0)
    crosses = (gap <= 0.0) | inside_any
    depth = np.minimum(sd.min(axis=0), -1e-3)
    return np.where(crosses, depth, gap)


def self_intersection(vertices) -> tuple[int, int] | None:
    """The first pair of non-adjacent edges ``(i, j)`` that touch or cross, or None (a simple polygon).

    Edge ``i`` runs from vertex ``i`` to vertex ``i + 1``. Also reports repeated vertices
    (zero-length edges) as touching their neighbours.
    """
    V = np.asarray(vertices, dtype=float)
    n = V.shape[0]
    A, B = polygon_edges(V)
    lengths = np.hypot(*(B - A).T)
    if np.any(lengths <= 1e-9):
        i = int(np.argmax(lengths <= 1e-9))
        return (i, (i + 1) % n)
    hits = segments_intersect(A, B, A, B)
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue  # the closing edge shares vertex 0 with edge 0
            if hits[i, j]:
                return (i, j)
    return None


def is_simple(vertices) -> bool:
    """A closed polygon without self-intersections and with a non-zero area."""
    return self_intersection(vertices) is None and abs(polygon_area(vertices)) > 1e-9


def triangulate(vertices) -> np.ndarray:
    """Ear-clipping triangulation of a simple polygon: ``(n - 2, 3, 2)`` counter-clockwise triangles.

    The triangles tile the polygon exactly; concave polygons included. Used to give the
    horizon NLP convex pieces.
    """
    V = np.asarray(vertices, dtype=float)
    if polygon_area(V) < 0:
        V = V[::-1]
    idx = list(range(V.shape[0]))
    triangles = []
    guard = 0
    while len(idx) > 3 and guard < 10 * V.shape[0] ** 2:
        guard += 1
        m = len(idx)
        for k in range(m):
            i, j, l = idx[(k - 1) % m], idx[k], idx[(k + 1) % m]
            a, b, c = V[i], V[j], V[l]
            if _cross(*(b - a), *(c - b)) <= 1e-12:
                continue  # reflex or degenerate corner: not an ear
            others = [q for q in idx if q not in (i, j, l)]
            if others and _points_in_triangle(V[others], a, b, c).any():
                continue
            triangles.append((a, b, c))
            del idx[k]
            break
        else:
            break  # numerically stuck: stop (only for degenerate input)
    if len(idx) == 3:
        triangles.append(tuple(V[q] for q in idx))
    return np.array(triangles, dtype=float).reshape(-1, 3, 2)


def _points_in_triangle(P, a, b, c) -> np.ndarray:
    """Points inside or on a counter-clockwise triangle."""
    def side(p, q, r):
        return _cross(q[0] - p[0], q[1] - p[1], r[:, 0] - p[0], r[:, 1] - p[1])

    return (side(a, b, P) >= -1e-12) & (side(b, c, P) >= -1e-12) & (side(c, a, P) >= -1e-12)
