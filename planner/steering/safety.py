"""The safety layer: every executed step certified on its chords, in both planning modes.

What is guaranteed, for every active UAV at every step ``k -> k+1``, on the straight chord
between its two positions (not only at the sampled points), at constant speed and within
the turn limit (every heading the layer considers turns at most ``max_turn``, and every
waypoint is one step length ``L`` away):

* no two active UAVs closer than ``min_separation`` (``s``) at any instant, both moving
  linearly along their chords over the step;
* no chord enters a no-fly zone (a simple polygon, convex or not) or a threat's hard circle;
* no chord leaves the operating area, when there is one;
* the keep-out circle around each team's estimate, as the planners' turn-compliant rule
  (:mod:`planner.steering.kinematics`) keeps it.

The argument
------------
Turning at the limit every step, a UAV visits the vertices of a regular polygon inscribed in
its *loiter circle*, of radius ``R = L / (2 sin(max_turn / 2))``, whose centre does not move
while it keeps turning; its current position is already a vertex. A UAV has two loiter
circles, one per side (:func:`turn_centres`); every chord of a loiter lies in the disk it
bounds. Call ``escape`` the move that turns at the limit towards a committed side.

A state of all UAVs is *safe* when every UAV can commit to a side such that, if all of them
escaped from now on, in lockstep, nothing would ever be violated:

* each committed disk clears every static obstacle (zones, hard threat circles, the outside
  of the operating area, the keep-out circle of the UAV's team estimate) by the buffers;
* every pair of UAVs stays ``s`` apart for ever. Both turn at the same rate, so for two UAVs
  escaping to the same side their offsets ``a = p - c`` from their centres rotate together
  and their difference is ``(c_u - c_v) + M (a_u - a_v)``, ``M`` a convex combination of
  two rotations (a point on a chord), so ``|M| <= 1``: their distance never falls below
  ``|c_u - c_v| - |a_u - a_v|``. Escaping to opposite sides, each stays in its disk:
  ``|c_u - c_v| - 2 R``. Either bound must be ``>= s``.

Whether some choice of sides makes a state safe is a 2-satisfiability problem (one boolean
per UAV, clauses on single UAVs and on pairs), solved exactly in linear time
(:func:`solve_2sat`).

A step is *admissible* when its chords are clear (static obstacles, and every pair at least
``s`` apart over the step) and the state it leads to is safe. From a safe state an
admissible step always exists: all UAVs escaping (their chords lie in their disks, which are
clear and far enough apart; the state after it has the same disks, hence is safe again).
So, by induction, a run that starts safe and only ever takes admissible steps is safe at
every step, for ever.

Each step the layer first checks the planners' proposal as a whole. If it is not
admissible, it decides the UAVs one at a time, assuming the undecided ones escape: a UAV may
take a heading only if its chord clears the decided UAVs' chords and the undecided UAVs'
escape chords, and its new state, with one of its sides, keeps the pair bounds with the
decided UAVs' new states and with the undecided UAVs' escape states. The escape heading of
the UAV being decided always passes these tests (the decided ones were checked against it),
so every UAV finds an admissible heading; among them the layer takes the one closest to
what the planner asked for. The steps so built are admissible as a whole.

Where no admissible heading exists (it cannot happen from a safe state; it can at a start
that is not safe, after GPS noise, or when an estimate jumps towards a UAV), the UAV takes
the heading that keeps its chord as clear as possible and then maximises its worst
clearance, and the step is flagged ``unsafe``.

Buffers: a first try keeps 1 m more than every limit and the planners' keep-out margin (one
step length, for the drift of the estimate between steps), plus three sigma of any GPS noise
of the reported positions; where nothing passes, a second try keeps the limits exactly. The
guarantee is on the positions the planner knows: under GPS noise the true chords are the
planned ones shifted by the position error.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from ..scenario.geometry import point_segment_distance, polygon_edges, segment_segment_distance, signed_distance
from ..scenario.layout import layout_of
from .kinematics import turn_radius, wrap_angle

log = logging.getLogger(__name__)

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


class SafetyLayer:
    """Certifies steps of a scenario's UAVs (see the module docstring for the guarantee).

    Parameters
    ----------
    scenario : Scenario
    keep_out_margin : float, optional
        Clearance kept beyond each team's keep-out radius by the first try, m (default one
        step length, as the planners).
    n_candidates : int
        Headings tried per UAV between the two turn limits (both limits included).
    """

    def __init__(self, scenario, keep_out_margin: float | None = None, n_candidates: int = 64):
        lay = layout_of(scenario)
        self.layout = lay
        self.L, self.phi = lay.step_length, lay.max_turn
        self.R = turn_radius(self.L, self.phi)
        self.s = float(scenario.min_separation)
        self.keep_out_margin = self.L if keep_out_margin is None else float(keep_out_margin)
        self.enforcing = bool(scenario.guarantees)
        self.zones = [z.vertices for z in scenario.no_fly_zones]
        self._zone_edges = [polygon_edges(z) for z in self.zones]
        self.zone_names = [z.label(i) for i, z in enumerate(scenario.no_fly_zones)]
        self._zone_hull = [(z.mean(axis=0), float(np.max(np.linalg.norm(z - z.mean(axis=0), axis=1)))) for z in self.zones]
        hard = [t for t in scenario.threats if t.hard_radius]
        self.threat_centers = np.array([t.center for t in hard], dtype=float).reshape(-1, 2)
        self.threat_radii = np.array([t.hard_radius for t in hard], dtype=float)
        self.area = scenario.operating_area
        self._area_edges = polygon_edges(self.area) if self.area is not None else None
        self.offsets = np.linspace(-self.phi, self.phi, 2 * (n_candidates // 2) + 1)
        # Beyond these distances nothing can become active within a step, whatever the headings.
        self.static_reach = 2.0 * self.R + 2.0 * self.L + BUFFER
        self.pair_reach = 4.0 * self.R + 2.0 * self.L + self.s + 2.0 * BUFFER
        self._sides: np.ndarray | None = None
        self._sides_state: tuple[np.ndarray, np.ndarray] | None = None
        self._cache: tuple | None = None  # (positions, estimates, budget) of the last distance check
        self._ones: np.ndarray | None = None
        self._plain_tiers: tuple | None = None
        self._empty: _Near | None = None
        self._false: np.ndarray | None = None
        self.warned = False

    def reset(self) -> None:
        """Forget the committed sides, the distance cache and the warning (a new run)."""
        self._sides = None
        self._sides_state = None
        self._cache = None
        self.warned = False

    # ------------------------------------------------------------------ public

    def certify(self, positions, headings, proposed, estimates, active=None, gps_sigma=None, proposed_positions=None) -> SafeStep:
        """The admissible step closest to ``proposed`` headings, from ``(positions, headings)``.

        Parameters
        ----------
        positions, headings : (U, 2), (U,) arrays
            The current (reported) state.
        proposed : (U,) array, rad
            The planner's headings, within the turn limit.
        estimates : (N, 2) array, m
            Each team's emitter estimate (centre of its keep-out circle).
        active : (U,) bool array, optional
            UAVs that fly (lost ones do not count and are returned unchanged).
        gps_sigma : (U,) array, m, optional
            Standard deviation of each reported position (widens the first try's buffers).
        proposed_positions : (U, 2) array, m, optional
            The planner's waypoints for ``proposed`` (returned as they are where the layer
            keeps the heading); default computed from the headings.
        """
        P, H, Psi, S, act, P1 = self._inputs(positions, headings, proposed, estimates, active, proposed_positions)
        U = P.shape[0]
        if self.enforcing and gps_sigma is None and self._quick_far(P, S, act):
            # Nothing within a step's reach (the common case): the proposal stands as it is.
            self._sides = None
            return SafeStep(P1, Psi, self._no(U), self._no(U), True)
        unsafe = np.zeros(U, dtype=bool)
        if not self.enforcing:
            # Paper mode: the planners' keep-out rule alone; the step is only checked.
            unsafe[act] = self._keep_out_fails(P[act], P1[act], Psi[act], S, np.flatnonzero(act))
            return SafeStep(P1, Psi, np.zeros(U, dtype=bool), unsafe, not unsafe.any())
        tiers = self._tiers(U, gps_sigma)
        near = self._near(P, S, act, tiers[0])
        ok, sides = self._admissible(P, H, P1, Psi, S, act, near, tiers)  # with the buffers, else at the exact limits
        if ok:
            self._commit(sides, P1, Psi)
            return SafeStep(P1, Psi, np.zeros(U, dtype=bool), unsafe, True)
        return self._repair(P, H, Psi, S, act, near, tiers, P1)

    def admissible(self, positions, headings, proposed, estimates, active=None, gps_sigma=None, proposed_positions=None) -> bool:
        """Whether the proposed step is admissible as a whole (the horizon planner's certification).

        When it is, the sides that make its new state safe are committed, as by
        :meth:`certify` (the step is then to be executed as proposed).
        """
        P, H, Psi, S, act, P1 = self._inputs(positions, headings, proposed, estimates, active, proposed_positions)
        if not self.enforcing:
            return not self._keep_out_fails(P[act], P1[act], Psi[act], S, np.flatnonzero(act)).any()
        tiers = self._tiers(P.shape[0], gps_sigma)
        ok, sides = self._admissible(P, H, P1, Psi, S, act, self._near(P, S, act, tiers[0]), tiers)
        if ok:
            self._commit(sides, P1, Psi)
        return ok

    # ------------------------------------------------------------------ checks

    def _inputs(self, positions, headings, proposed, estimates, active, proposed_positions=None):
        P = np.asarray(positions, dtype=float)
        H = np.asarray(headings, dtype=float)
        # Within the turn limit (the planners' headings are; a heading beyond it is clipped).
        Psi = np.asarray(proposed, dtype=float)
        turn = wrap_angle(Psi - H)
        beyond = np.abs(turn) > self.phi + 1e-12
        if beyond.any():
            Psi = Psi.copy()
            Psi[beyond] = H[beyond] + np.clip(turn[beyond], -self.phi, self.phi)
        S = np.asarray(estimates, dtype=float)
        act = self._all_active(P.shape[0]) if active is None else np.asarray(active, dtype=bool)
        if proposed_positions is None or beyond.any():
            P1 = P + self.L * np.stack([np.cos(Psi), np.sin(Psi)], axis=1)
            if proposed_positions is not None:
                P1 = np.where(beyond[:, None], P1, np.asarray(proposed_positions, dtype=float))
        else:
            P1 = np.asarray(proposed_positions, dtype=float)
        return P, H, Psi, S, act, P1

    def _all_active(self, U: int) -> np.ndarray:
        if self._ones is None or self._ones.shape[0] != U:
            self._ones = np.ones(U, dtype=bool)
        return self._ones

    def _tiers(self, U: int, gps_sigma) -> tuple[_Tier, _Tier]:
        if gps_sigma is None and self._plain_tiers is not None and self._plain_tiers[0].static.shape[0] == U:
            return self._plain_tiers
        noise = np.zeros(U) if gps_sigma is None else GPS_SIGMAS * np.asarray(gps_sigma, dtype=float)
        first = _Tier(static=BUFFER + noise, pair=0.5 * BUFFER + noise, keep_out=self.keep_out_margin)
        tiers = (first, _Tier(static=np.zeros(U), pair=np.zeros(U), keep_out=0.0))
        if gps_sigma is None:
            self._plain_tiers = tiers
        return tiers

    def _team(self, u: int) -> int:
        return int(self.layout.team_of_uav[u])

    def _near(self, P, S, act, tier: _Tier) -> "_Near":
        """What may become active within a step: each UAV's near obstacles, and the near pairs.

        A UAV farther than ``2 R + 2 L`` (plus buffers) from an obstacle cannot reach it, nor
        can any of its loiter disks, whatever heading it takes; likewise a pair farther
        apart than ``4 R + 2 L + s``. The distances are cached: a UAV whose nearest
        obstacle was ``D`` beyond reach stays out of reach until it (and its team's
        estimate) has moved ``D`` in all.
        """
        U = P.shape[0]
        lay = self.layout
        team = lay.team_of_uav
        idx = np.flatnonzero(act)
        reach = self.static_reach + tier.static
        cache = self._cache
        plain = not np.any(tier.static - BUFFER)  # no GPS widening: the cache applies
        if cache is not None and plain and cache[0].shape == P.shape and np.array_equal(cache[4], act):
            P_ref, S_ref, budget, pair_budget = cache[:4]  # S_ref: (U, 2), each UAV's team estimate when checked
            moved = np.hypot(*(P - P_ref).T) + np.hypot(*(S[team] - S_ref).T)
            if np.all(moved < budget) and 2.0 * moved.max() < pair_budget:
                return self._nothing_near(U)
        near = _Near.empty(U, self.threat_radii.size)
        budget = np.full(U, np.inf)  # lost UAVs never need a check
        if idx.size:
            ko = np.hypot(*(P[idx] - S[team[idx]]).T) - lay.hard_radii[team[idx]] - self.keep_out_margin - reach[idx]
            near.keep_out[idx] = ko < 0
            clear = ko
            for z, ((centre, radius), Z) in enumerate(zip(self._zone_hull, self.zones)):
                gap = np.hypot(*(P[idx] - centre).T) - radius - reach[idx]
                close = gap < 0
                if close.any():
                    gap[close] = signed_distance(P[idx[close]], Z, self._zone_edges[z]) - reach[idx[close]]
                for u in idx[gap < 0]:
                    near.zones[u].append(z)
                clear = np.minimum(clear, gap)
            if self.threat_radii.size:
                d = np.hypot(*(P[idx, None, :] - self.threat_centers[None]).transpose(2, 0, 1)) - self.threat_radii[None] - reach[idx, None]
                near.threats[idx] = d < 0
                clear = np.minimum(clear, d.min(axis=1))
            if self.area is not None:
                d = -signed_distance(P[idx], self.area, self._area_edges) - reach[idx]
                near.area[idx] = d < 0
                clear = np.minimum(clear, d)
            budget[idx] = np.maximum(clear, 0.0)
        pair_budget = np.inf
        if self.s > 0 and idx.size > 1:
            D = np.hypot(*(P[idx, None, :] - P[None, idx, :]).transpose(2, 0, 1))
            gap = D - (self.pair_reach + tier.pair[idx][:, None] + tier.pair[idx][None, :])
            a, b = np.nonzero(np.triu(gap < 0, 1))
            near.pairs = [(int(idx[i]), int(idx[j])) for i, j in zip(a, b)]
            # Pairs stay out of reach until two UAVs together have moved their smallest gap.
            pair_budget = 0.0 if near.pairs else float(gap[np.triu_indices(idx.size, 1)].min())
        if plain:
            self._cache = (P.copy(), S[team].copy(), budget, pair_budget, act if act is self._ones else act.copy())
        return near

    def _quick_far(self, P, S, act) -> bool:
        """Whether, by the distance cache alone, nothing is within reach (few array operations)."""
        cache = self._cache
        if cache is None or cache[0].shape != P.shape or (act is not cache[4] and not np.array_equal(act, cache[4])):
            return False
        d = P - cache[0]
        e = S[self.layout.team_of_uav] - cache[1]
        moved = np.sqrt(np.einsum("ij,ij->i", d, d)) + np.sqrt(np.einsum("ij,ij->i", e, e))
        return bool((moved < cache[2]).all()) and 2.0 * float(moved.max()) < cache[3]

    def _no(self, U: int) -> np.ndarray:
        """A read-only all-False (U,) array (shared: nothing changed, nothing unsafe)."""
        if self._false is None or self._false.shape[0] != U:
            self._false = np.zeros(U, dtype=bool)
            self._false.setflags(write=False)
        return self._false

    def _nothing_near(self, U: int) -> "_Near":
        if self._empty is None or self._empty.keep_out.shape[0] != U:
            self._empty = _Near.empty(U, self.threat_radii.size)
        return self._empty

    def _static(self, u: int, p0, P1, C, S, near: "_Near") -> "_Static":
        """UAV ``u``'s clearances from its near static obstacles, before any buffer, m (< 0: violated).

        For candidate chords from ``p0`` (2,) to ``P1`` (n, 2), their ends, and loiter disks
        centred at ``C`` (n, 2, 2). Where the start is farther from an obstacle than a step,
        no chord can reach it and that distance less a step (a lower bound) stands for the
        exact chord test.
        """
        team = self._team(u)
        n = P1.shape[0]
        out = _Static.clear(n)
        flat = C.reshape(-1, 2)
        if near.keep_out[u]:
            d = self.layout.hard_radii[team]
            P0 = np.broadcast_to(p0, (n, 2))
            out.chord_ko = point_segment_distance(S[team][None], P0, P1)[0] - d
            out.end_ko = np.hypot(*(P1 - S[team]).T) - d
            out.disk_ko = (np.hypot(*(flat - S[team]).T) - (d + self.R)).reshape(n, 2)
        static = [(self.zones[z], self._zone_edges[z], 1.0) for z in near.zones[u]]
        if near.area[u]:
            static.append((self.area, self._area_edges, -1.0))  # inside is where to be
        for V, edges, sign in static:
            start = sign * float(signed_distance(p0[None], V, edges)[0])
            end = sign * signed_distance(P1, V, edges)
            if start - self.L >= 0:
                chord = np.full(n, start - self.L)
            else:
                gap = segment_segment_distance(np.broadcast_to(p0, (n, 2)), P1, *edges).min(axis=1)
                crosses = (gap <= 0.0) | (start < 0) | (end < 0)
                chord = np.where(crosses, np.minimum(np.minimum(start, end), -1e-3), gap)
            out.chord_static = np.minimum(out.chord_static, chord)
            out.end_static = np.minimum(out.end_static, end)
            disk = sign * signed_distance(flat, V, edges) - self.R
            out.disk_static = np.minimum(out.disk_static, disk.reshape(n, 2))
        if near.threats[u].any():
            sel = near.threats[u]
            centres, radii = self.threat_centers[sel], self.threat_radii[sel]
            P0 = np.broadcast_to(p0, (n, 2))
            out.chord_static = np.minimum(out.chord_static, (point_segment_distance(centres, P0, P1) - radii[:, None]).min(axis=0))
            out.end_static = np.minimum(out.end_static, (np.hypot(*(P1[:, None, :] - centres[None]).transpose(2, 0, 1)) - radii[None]).min(axis=1))
            d = np.hypot(*(flat[:, None, :] - centres[None]).transpose(2, 0, 1)) - radii[None] - self.R
            out.disk_static = np.minimum(out.disk_static, d.min(axis=1).reshape(n, 2))
        return out

    def _keep_out_fails(self, P0, P1, Psi, S, uavs) -> np.ndarray:
        """Paper mode: chords into a keep-out circle, or states with no clear loiter disk (no margin)."""
        teams = self.layout.team_of_uav[uavs]
        centres, _ = turn_centres(P1, Psi, self.R, self.phi)
        d = self.layout.hard_radii[teams]
        disk = np.linalg.norm(centres - S[teams][:, None, :], axis=-1).max(axis=1) - (d + self.R)
        e = P1 - P0
        t = np.clip(np.sum((S[teams] - P0) * e, axis=1) / np.maximum(np.sum(e * e, axis=1), 1e-300), 0.0, 1.0)
        chord = np.hypot(*(P0 + t[:, None] * e - S[teams]).T) - d
        return (disk < 0) | (chord < 0)

    def _admissible(self, P, H, P1, Psi, S, act, near, tiers) -> tuple[bool, np.ndarray | None]:
        """Whether the joint step is admissible (by the first of ``tiers`` it meets); the sides that make its new state safe."""
        static_near, pairs = near.static, near.pairs
        U = P.shape[0]
        check = np.flatnonzero(static_near & act)
        if not check.size and not pairs:
            return True, np.zeros(U, dtype=int)  # nothing within reach: any step, either side
        centres, offsets = turn_centres(P1, Psi, self.R, self.phi)
        statics = {u: self._static(u, P[u], P1[u : u + 1], centres[u : u + 1], S, near) for u in check}
        bounds = {(u, v): pair_bounds(centres[u], offsets[u], centres[v], offsets[v], self.R) for u, v in pairs}
        chords = {(u, v): chord_separation(P[u], P1[u], P[v], P1[v]) for u, v in pairs}
        for tier in tiers:
            allowed = np.ones((U, 2), dtype=bool)
            ok = True
            for u, static in statics.items():
                chord, _, disk = static.slacks(u, tier)
                allowed[u] = disk[0] >= 0
                if chord[0] < 0 or not allowed[u].any():
                    ok = False
                    break
            forbidden = []
            for u, v in pairs if ok else ():
                s = self.s + tier.pair[u] + tier.pair[v]
                if chords[(u, v)] < s:
                    ok = False
                    break
                forbidden.extend((u, a, v, b) for a in (0, 1) for b in (0, 1) if bounds[(u, v)][a, b] < s)
            if not ok:
                continue
            sides = solve_2sat(U, allowed, forbidden) if forbidden else np.argmin(~allowed, axis=1)
            if sides is not None:
                return True, sides
        return False, None

    # ------------------------------------------------------------------ repair

    def _commit(self, sides, P1, Psi) -> None:
        self._sides = np.asarray(sides, dtype=int).copy()
        self._sides_state = (P1.copy(), Psi.copy())

    def _current_sides(self, P, H, S, act, near, tiers) -> tuple[np.ndarray, bool]:
        """The sides the UAVs are committed to now, and whether the current state is safe."""
        if self._sides is not None and self._sides_state is not None:
            P_was, H_was = self._sides_state
            if P_was.shape == P.shape and np.allclose(P_was, P, atol=1e-6) and np.allclose(wrap_angle(H_was - H), 0.0, atol=1e-9):
                return self._sides, True
        for tier in tiers:
            # The current state as the "new state" of a zero step: its sides are what we need.
            ok, sides = self._state_sides(P, H, S, act, near, tier)
            if ok:
                return sides, True
        centres, _ = turn_centres(P, H, self.R, self.phi)
        best = np.array([int(np.argmax(self._static(u, P[u], P[u : u + 1], centres[u : u + 1], S, near).slacks(u, tiers[1])[2][0]))
                         for u in range(P.shape[0])])
        return best, False

    def _state_sides(self, P, H, S, act, near, tier):
        static_near, pairs = near.static, near.pairs
        U = P.shape[0]
        allowed = np.ones((U, 2), dtype=bool)
        centres, offsets = turn_centres(P, H, self.R, self.phi)
        for u in np.flatnonzero(static_near & act):
            allowed[u] = self._static(u, P[u], P[u : u + 1], centres[u : u + 1], S, near).slacks(u, tier)[2][0] >= 0
        forbidden = []
        for u, v in pairs:
            bounds = pair_bounds(centres[u], offsets[u], centres[v], offsets[v], self.R)
            s = self.s + tier.pair[u] + tier.pair[v]
            forbidden.extend((u, a, v, b) for a in (0, 1) for b in (0, 1) if bounds[a, b] < s)
        if not allowed[act].any(axis=1).all():
            return False, None
        sides = solve_2sat(U, allowed, forbidden)
        return sides is not None, sides

    def _repair(self, P, H, Psi, S, act, near, tiers, P1) -> SafeStep:
        """Decide the UAVs one at a time, the undecided ones assumed to escape (module docstring)."""
        U = P.shape[0]
        static_near, pairs = near.static, near.pairs
        sides, safe_now = self._current_sides(P, H, S, act, near, tiers)
        escape_h = H + np.where(sides == LEFT, self.phi, -self.phi)
        escape_p = P + self.L * np.stack([np.cos(escape_h), np.sin(escape_h)], axis=1)
        esc_c, esc_a = turn_centres(escape_p, escape_h, self.R, self.phi)
        partners = {u: [] for u in range(U)}
        for u, v in pairs:
            partners[u].append(v)
            partners[v].append(u)
        new_h, new_p = Psi.copy(), P1.copy()
        new_sides = sides.copy()
        decided = np.zeros(U, dtype=bool)
        changed = np.zeros(U, dtype=bool)
        unsafe = np.zeros(U, dtype=bool)
        # UAVs with nothing near keep their heading and interact with nobody.
        free = act & ~static_near & np.array([not partners[u] for u in range(U)])
        decided |= free | ~act
        new_sides[free] = LEFT  # nothing near: either side is clear
        order = [u for u in range(U) if not decided[u]]
        for u in order:
            h, side, ok = self._decide(u, P, H, Psi, S, near, partners, decided, new_p, new_h, new_sides,
                                       escape_p, esc_c, esc_a, sides, tiers)
            new_h[u], new_sides[u] = h, side
            changed[u] = abs(wrap_angle(h - Psi[u])) > 1e-12
            if changed[u]:
                new_p[u] = P[u] + self.L * np.array([math.cos(h), math.sin(h)])
            unsafe[u] = not ok
            decided[u] = True
        if unsafe.any() and not self.warned:
            self.warned = True
            log.warning(
                "no admissible heading for UAV(s) %s (the state was %s): best effort taken; such steps are flagged in result.unsafe",
                np.flatnonzero(unsafe).tolist(), "safe" if safe_now else "not safe",
            )
        self._commit(new_sides, new_p, new_h)
        return SafeStep(new_p, new_h, changed, unsafe, False)

    def _decide(self, u, P, H, Psi, S, near, partners, decided, new_p, new_h, new_sides, escape_p, esc_c, esc_a, sides, tiers):
        """The heading, side and success of UAV ``u`` given the decided UAVs and the others' escapes."""
        cand = np.concatenate([[Psi[u]], H[u] + self.offsets])
        P0 = np.broadcast_to(P[u], (cand.size, 2))
        P1 = P[u] + self.L * np.stack([np.cos(cand), np.sin(cand)], axis=1)
        centres, offsets = turn_centres(P1, cand, self.R, self.phi)
        others = []
        for v in partners[u]:
            if decided[v]:
                cv, av = turn_centres(new_p[v], new_h[v], self.R, self.phi)
                others.append((v, new_p[v], cv[None], av[None], new_sides[v]))
            else:
                others.append((v, escape_p[v], esc_c[v][None], esc_a[v][None], sides[v]))
        static = self._static(u, P[u], P1, centres, S, near) if near.static[u] else _Static.clear(cand.size)
        for tier in tiers:
            chord, end, side_ok = self._candidate_slacks(u, P, P0, P1, centres, offsets, static, others, tier)
            worst = side_ok.max(axis=1)
            fine = (chord >= 0) & (worst >= 0)
            if fine.any():
                distance = np.abs(wrap_angle(cand - Psi[u]))
                k = int(np.argmin(np.where(fine, distance, np.inf)))
                return float(cand[k]), int(np.argmax(side_ok[k])), True
        # Best effort, at the exact limits (the last try): the chord as clear as it can be,
        # then the clearance where it ends, then the largest worst clearance of the state it
        # leads to (so a UAV in a state that is not safe moves out of it as fast as it can).
        score = 1e6 * np.minimum(chord, 0.0) + 1e3 * np.minimum(end, 0.0) + np.minimum(np.minimum(chord, end), worst)
        k = int(np.argmax(score))
        return float(cand[k]), int(np.argmax(side_ok[k])), False

    def _candidate_slacks(self, u, P, P0, P1, centres, offsets, static: _Static, others, tier):
        """For each candidate chord of UAV ``u``: its clearance over the step, at its end, and per side of its new state."""
        chord, end, side_ok = static.slacks(u, tier)
        for v, pv1, cv, av, side_v in others:
            s = self.s + tier.pair[u] + tier.pair[v]
            chord = np.minimum(chord, chord_separation(P0, P1, P[v], pv1) - s)
            end = np.minimum(end, np.linalg.norm(P1 - pv1, axis=1) - s)
            bounds = pair_bounds(centres, offsets, np.broadcast_to(cv, centres.shape), np.broadcast_to(av, offsets.shape), self.R)
            side_ok = np.minimum(side_ok, bounds[:, :, side_v] - s)
        return chord, end, side_ok
