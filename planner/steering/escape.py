"""Loiter circles and what the safety layer proves with them (:mod:`planner.steering.safety`).

A UAV turning at the limit every step visits the vertices of a regular polygon inscribed in
its loiter circle (one per side, :func:`turn_centres`). Two UAVs escaping in lockstep keep
the distance bounds of :func:`pair_bounds`; which sides make a state safe is a 2-SAT problem
(:func:`solve_2sat`). Also the records the layer works with: the buffers of a try
(:class:`_Tier`), what is near each UAV (:class:`_Near`), clearances of candidate steps
(:class:`_Static`) and the certified step (:class:`SafeStep`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEFT, RIGHT = 0, 1
BUFFER = 1.0  # m kept beyond every limit by the first try
GPS_SIGMAS = 3.0  # GPS noise of a reported position is covered up to this many sigma


def turn_centres(positions, headings, radius: float, max_turn: float) -> tuple[np.ndarray, np.ndarray]:
    """Loiter-circle centres ``(..., 2, 2)`` (left, right) and offsets ``a = p - c`` of states."""
    positions = np.asarray(positions, dtype=float)
    headings = np.asarray(headings, dtype=float)
    half = 0.5 * max_turn
    nl = np.stack([-np.sin(headings + half), np.cos(headings + half)], axis=-1)
    nr = np.stack([-np.sin(headings - half), np.cos(headings - half)], axis=-1)
    offsets = np.stack([-radius * nl, radius * nr], axis=-2)
    return positions[..., None, :] - offsets, offsets


def chord_separation(p0u, p1u, p0v, p1v) -> np.ndarray:
    """Closest approach of two points moving linearly along their chords over one step."""
    r0 = np.asarray(p0u, dtype=float) - np.asarray(p0v, dtype=float)
    dr = (np.asarray(p1u, dtype=float) - p0u) - (np.asarray(p1v, dtype=float) - p0v)
    dd = np.sum(dr * dr, axis=-1)
    t = np.clip(-np.sum(r0 * dr, axis=-1) / np.maximum(dd, 1e-300), 0.0, 1.0)
    return np.linalg.norm(r0 + t[..., None] * dr, axis=-1)


def pair_bounds(cu, au, cv, av, radius: float) -> np.ndarray:
    """``(..., 2, 2)`` lower bounds on the lockstep escape distance of two UAVs, by side of each.

    ``cu, au`` (..., 2, 2): centres and offsets of UAV u per side; likewise v. Same side:
    ``|c_u - c_v| - |a_u - a_v|``; opposite sides: ``|c_u - c_v| - 2 R``.
    """
    dc = np.linalg.norm(cu[..., :, None, :] - cv[..., None, :, :], axis=-1)
    da = np.linalg.norm(au[..., :, None, :] - av[..., None, :, :], axis=-1)
    same = np.eye(2, dtype=bool)
    return np.where(same, dc - da, dc - 2.0 * radius)


def solve_2sat(n: int, allowed_unary: np.ndarray, forbidden_pairs) -> np.ndarray | None:
    """A choice of side (0 or 1) for ``n`` UAVs meeting every clause, or None if there is none.

    ``allowed_unary`` (n, 2) bool: the sides each UAV may take; ``forbidden_pairs``: an
    iterable of ``(u, a, v, b)``, "not (u takes a and v takes b)". Literal ``2u + a`` means
    "u takes side a"; the implication graph's strongly connected components (Tarjan, no
    recursion) decide satisfiability, and the reverse topological order gives a model.
    """
    graph: list[list[int]] = [[] for _ in range(2 * n)]

    def clause(x: int, y: int) -> None:  # x or y
        graph[x ^ 1].append(y)
        graph[y ^ 1].append(x)

    for u in range(n):
        for a in (0, 1):
            if not allowed_unary[u, a]:
                clause(2 * u + (1 - a), 2 * u + (1 - a))
    for u, a, v, b in forbidden_pairs:
        clause(2 * u + (1 - a), 2 * v + (1 - b))
    index = [-1] * (2 * n)
    low = [0] * (2 * n)
    comp = [-1] * (2 * n)
    on_stack = [False] * (2 * n)
    stack: list[int] = []
    counter = 0
    n_comp = 0
    for root in range(2 * n):
        if index[root] != -1:
            continue
        work = [(root, 0)]
        while work:
            node, i = work.pop()
            if i == 0:
                index[node] = low[node] = counter
                counter += 1
                stack.append(node)
                on_stack[node] = True
            if i < len(graph[node]):
                work.append((node, i + 1))
                nxt = graph[node][i]
                if index[nxt] == -1:
                    work.append((nxt, 0))
                elif on_stack[nxt]:
                    low[node] = min(low[node], index[nxt])
                continue
            if low[node] == index[node]:
                while True:
                    w = stack.pop()
                    on_stack[w] = False
                    comp[w] = n_comp
                    if w == node:
                        break
                n_comp += 1
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
    sides = np.zeros(n, dtype=int)
    for u in range(n):
        if comp[2 * u] == comp[2 * u + 1]:
            return None
        # Tarjan numbers components in reverse topological order: take the later literal.
        sides[u] = 0 if comp[2 * u] < comp[2 * u + 1] else 1
    return sides


@dataclass(frozen=True)
class _Tier:
    static: np.ndarray  # (U,) m kept beyond zones, hard threat circles and the operating area
    pair: np.ndarray  # (U,) m each UAV adds to min_separation
    keep_out: float  # m kept beyond the keep-out radius by the committed disk


@dataclass
class _Near:
    """Per UAV, the static obstacles within a step's reach; and the pairs within reach."""

    zones: list  # per UAV, indices of near no-fly zones
    threats: np.ndarray  # (U, T) bool, near hard threat circles
    area: np.ndarray  # (U,) bool, near the operating area's boundary
    keep_out: np.ndarray  # (U,) bool, near its team's keep-out circle
    pairs: list

    @classmethod
    def empty(cls, U: int, n_threats: int = 0) -> "_Near":
        return cls([[] for _ in range(U)], np.zeros((U, n_threats), dtype=bool), np.zeros(U, dtype=bool), np.zeros(U, dtype=bool), [])

    @property
    def static(self) -> np.ndarray:
        return self.keep_out | self.area | self.threats.any(axis=1) | np.array([bool(z) for z in self.zones])


@dataclass
class _Static:
    """Clearances of candidate steps from static obstacles, unbuffered: keep-out apart from the rest.

    ``chord``: over the step; ``end``: at its end; ``disk``: of each loiter disk (n, 2) of
    the state it leads to. A tier subtracts its buffers (:meth:`slacks`).
    """

    chord_ko: np.ndarray
    chord_static: np.ndarray
    end_ko: np.ndarray
    end_static: np.ndarray
    disk_ko: np.ndarray
    disk_static: np.ndarray

    @classmethod
    def clear(cls, n: int) -> "_Static":
        inf1, inf2 = np.full(n, np.inf), np.full((n, 2), np.inf)
        return cls(inf1, inf1, inf1, inf1, inf2, inf2)

    def slacks(self, u: int, tier: "_Tier") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        b = tier.static[u]
        return (np.minimum(self.chord_ko, self.chord_static - b), np.minimum(self.end_ko, self.end_static - b),
                np.minimum(self.disk_ko - tier.keep_out, self.disk_static - b))


@dataclass(frozen=True, eq=False)
class SafeStep:
    """A certified step of every UAV.

    Attributes
    ----------
    positions : (U, 2) ndarray, m
        Waypoints, one step length from the current positions.
    headings : (U,) ndarray, rad
    changed : (U,) bool ndarray
        UAVs whose proposed heading the layer replaced.
    unsafe : (U,) bool ndarray
        UAVs for which no admissible heading existed (best effort taken instead).
    admissible : bool
        The proposal was admissible as a whole (nothing changed, nothing unsafe).
    """

    positions: np.ndarray
    headings: np.ndarray
    changed: np.ndarray
    unsafe: np.ndarray
    admissible: bool
