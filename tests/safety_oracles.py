"""Independent checks of the safety guarantees, from saved positions only.

Nothing here imports the safety layer or the project's geometry: segments and polygons are
tested with other algorithms (parametric intersection, winding numbers, dense sampling), so
that a bug in the layer's geometry cannot hide itself.
"""

from __future__ import annotations

import math

import numpy as np


def closest_approach_linear(p0, p1, q0, q1) -> float:
    """Minimum distance of two points moving linearly from p0 to p1 and q0 to q1 over one step.

    The squared distance is a quadratic in t; its minimum on [0, 1] by calculus, checked
    against 201 samples.
    """
    r0 = np.subtract(p0, q0, dtype=float)
    v = np.subtract(np.subtract(p1, p0), np.subtract(q1, q0), dtype=float)
    a, b = float(v @ v), float(r0 @ v)
    candidates = [0.0, 1.0]
    if a > 0:
        candidates.append(min(1.0, max(0.0, -b / a)))
    exact = min(float(np.linalg.norm(r0 + t * v)) for t in candidates)
    sampled = float(np.min(np.linalg.norm(r0[None] + np.linspace(0, 1, 201)[:, None] * v[None], axis=1)))
    assert exact <= sampled + 1e-9
    return exact


def min_pairwise_chord_distance(positions: np.ndarray, active: np.ndarray | None = None) -> tuple[float, tuple]:
    """Closest approach of any two (active) UAVs over every step of a run: ``(distance, (k, u, v))``."""
    T, U, _ = positions.shape
    best, where = math.inf, None
    for k in range(T - 1):
        for u in range(U):
            for v in range(u + 1, U):
                if active is not None and not (active[k, u] and active[k, v] and active[k + 1, u] and active[k + 1, v]):
                    continue
                # a cheap bound first: farther than two steps apart cannot be closest
                if np.linalg.norm(positions[k, u] - positions[k, v]) - 100.0 > best:
                    continue
                d = closest_approach_linear(positions[k, u], positions[k + 1, u], positions[k, v], positions[k + 1, v])
                if d < best:
                    best, where = d, (k, u, v)
    return best, where


def _winding(point, vertices) -> int:
    """Winding number of a closed polygon around a point (0 outside)."""
    x, y = point
    w = 0
    n = len(vertices)
    for i in range(n):
        x0, y0 = vertices[i]
        x1, y1 = vertices[(i + 1) % n]
        cross = (x1 - x0) * (y - y0) - (x - x0) * (y1 - y0)
        if y0 <= y < y1 and cross > 0:
            w += 1
        elif y1 <= y < y0 and cross < 0:
            w -= 1
    return w


def inside(point, vertices) -> bool:
    return _winding(point, vertices) != 0


def _proper_crossing(p, q, a, b) -> bool:
    """Segments p-q and a-b cross at a point interior to both (parametric solve)."""
    d, e = np.subtract(q, p), np.subtract(b, a)
    den = d[0] * e[1] - d[1] * e[0]
    if abs(den) < 1e-12:
        return False
    w = np.subtract(a, p)
    t = (w[0] * e[1] - w[1] * e[0]) / den
    s = (w[0] * d[1] - w[1] * d[0]) / den
    return 1e-12 < t < 1 - 1e-12 and 1e-12 < s < 1 - 1e-12


def chord_enters_polygon(p, q, vertices, samples: int = 64) -> bool:
    """Whether the chord p-q has any point strictly inside the polygon."""
    n = len(vertices)
    for i in range(n):
        if _proper_crossing(p, q, vertices[i], vertices[(i + 1) % n]):
            return True
    return any(inside(np.add(p, t * np.subtract(q, p)), vertices) for t in np.linspace(0.0, 1.0, samples))


def chord_leaves_polygon(p, q, vertices, samples: int = 64) -> bool:
    """Whether any point of the chord p-q lies outside the polygon."""
    n = len(vertices)
    for i in range(n):
        if _proper_crossing(p, q, vertices[i], vertices[(i + 1) % n]):
            return True
    return any(not inside(np.add(p, t * np.subtract(q, p)), vertices) for t in np.linspace(0.0, 1.0, samples))


def chord_distance_to_point(p, q, c) -> float:
    """Distance from point c to the segment p-q, by projection (checked on samples)."""
    p, q, c = (np.asarray(x, dtype=float) for x in (p, q, c))
    e = q - p
    t = 0.0 if not e @ e else min(1.0, max(0.0, float((c - p) @ e / (e @ e))))
    d = float(np.linalg.norm(p + t * e - c))
    assert d <= min(np.linalg.norm(p + s * e - c) for s in np.linspace(0, 1, 101)) + 1e-9
    return d


def _distance_to_edges(points, A, B) -> np.ndarray:
    """Distance from each point to the nearest of the edges A-B (projection onto each)."""
    out = np.full(len(points), np.inf)
    for a, b in zip(A, B):
        e = b - a
        t = np.clip(((points - a) @ e) / (e @ e), 0.0, 1.0)
        out = np.minimum(out, np.linalg.norm(points - (a + t[:, None] * e), axis=1))
    return out


def check_run(result, scenario, *, tolerance: float = 1e-6) -> dict:
    """Every guarantee of the safety layer on the executed chords of a run; the worst values.

    Returns ``{"separation": (m, where), "zones": [...], "hard_threats": (m, where), "area": ...}``
    and raises AssertionError on the first violation.
    """
    P = np.asarray(result.positions, dtype=float)
    active = np.asarray(result.active, dtype=bool)
    T, U, _ = P.shape
    out = {}
    if scenario.min_separation > 0 and U > 1:
        d, where = min_pairwise_chord_distance(P, active)
        assert d >= scenario.min_separation - tolerance, f"UAVs {where[1:]} {d:.3f} m apart at step {where[0]}"
        out["separation"] = (d, where)
    chords = [(k, u) for k in range(T - 1) for u in range(U) if active[k, u]]
    starts = np.array([P[k, u] for k, u in chords]).reshape(-1, 2)
    ends = np.array([P[k + 1, u] for k, u in chords]).reshape(-1, 2)
    for z, zone in enumerate(scenario.no_fly_zones):
        V = [tuple(v) for v in zone.vertices]
        lo, hi = zone.vertices.min(axis=0), zone.vertices.max(axis=0)
        # a chord wholly beyond one side of the zone's bounding box cannot enter it
        apart = np.any((np.maximum(starts, ends) < lo) | (np.minimum(starts, ends) > hi), axis=1)
        for i in np.flatnonzero(~apart):
            if chord_enters_polygon(starts[i], ends[i], V):
                raise AssertionError(f"UAV {chords[i][1]} enters no_fly_zones[{z}] on step {chords[i][0]}")
    hard = [(t.center, t.hard_radius) for t in scenario.threats if t.hard_radius]
    if hard:
        worst = math.inf
        for c, r in hard:
            near = np.flatnonzero(np.linalg.norm(starts - c, axis=1) < r + 2 * scenario.step_length + 1.0)
            far = np.delete(np.arange(len(chords)), near)
            if far.size:
                worst = min(worst, float(np.min(np.linalg.norm(starts[far] - c, axis=1))) - scenario.step_length - r)
            for i in near:
                clear = chord_distance_to_point(starts[i], ends[i], c) - r
                worst = min(worst, clear)
                assert clear >= -tolerance, f"UAV {chords[i][1]} {clear:.3f} m inside a hard threat circle on step {chords[i][0]}"
        assert worst >= -tolerance
        out["hard_threats"] = worst
    if scenario.operating_area is not None:
        V = [tuple(v) for v in scenario.operating_area]
        edges = np.array(V), np.roll(np.array(V), -1, axis=0)
        # a chord whose start is inside and farther from every edge than the chord is long stays inside
        inside_start = np.array([inside(p, V) for p in starts])
        gap = _distance_to_edges(starts, *edges)
        risky = ~inside_start | (gap <= np.linalg.norm(ends - starts, axis=1) + 1e-9)
        for i in np.flatnonzero(risky):
            if chord_leaves_polygon(starts[i], ends[i], V):
                raise AssertionError(f"UAV {chords[i][1]} leaves the operating area on step {chords[i][0]}")
    steps = np.linalg.norm(np.diff(P, axis=0), axis=2)
    moving = active[:-1] & active[1:]
    np.testing.assert_allclose(steps[moving], scenario.step_length, rtol=1e-9)
    h = np.arctan2(*np.diff(P, axis=0).transpose(2, 0, 1)[::-1])
    turns = np.abs(np.angle(np.exp(1j * np.diff(h, axis=0))))
    assert np.all(turns[moving[1:] & moving[:-1]] <= scenario.max_turn + 1e-9), "a turn beyond the limit"
    return out
