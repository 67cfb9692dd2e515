"""What is near each UAV: the static obstacles and pairs a step can reach, and their clearances.

The distance checks of the safety layer (:class:`~planner.steering.safety.SafetyLayer` is a
:class:`Proximity`): which zones, hard threat circles, operating-area edges, keep-out circles
and pairs are within a step's reach, with a cache that skips the check while nothing can
have come near; the clearances of candidate steps and of the loiter disks they lead to.
"""

from __future__ import annotations

import numpy as np

from ..scenario.geometry import point_segment_distance, polygon_edges, segment_segment_distance, signed_distance
from ..scenario.layout import layout_of
from .escape import BUFFER, GPS_SIGMAS, _Near, _Static, _Tier, turn_centres
from .kinematics import turn_radius


class Proximity:
    """The static geometry of a scenario and the distance checks against it.

    Parameters
    ----------
    scenario : Scenario
    keep_out_margin : float, optional
        Clearance kept beyond each team's keep-out radius by the first try, m (default one
        step length, as the planners).
    """

    def __init__(self, scenario, keep_out_margin: float | None = None):
        lay = layout_of(scenario)
        self.layout = lay
        self.L, self.phi = lay.step_length, lay.max_turn
        self.R = turn_radius(self.L, self.phi)
        self.s = float(scenario.min_separation)
        self.keep_out_margin = self.L if keep_out_margin is None else float(keep_out_margin)
        self.zones = [z.vertices for z in scenario.no_fly_zones]
        self._zone_edges = [polygon_edges(z) for z in self.zones]
        self.zone_names = [z.label(i) for i, z in enumerate(scenario.no_fly_zones)]
        self._zone_hull = [(z.mean(axis=0), float(np.max(np.linalg.norm(z - z.mean(axis=0), axis=1)))) for z in self.zones]
        hard = [t for t in scenario.threats if t.hard_radius]
        self.threat_centers = np.array([t.center for t in hard], dtype=float).reshape(-1, 2)
        self.threat_radii = np.array([t.hard_radius for t in hard], dtype=float)
        self.area = scenario.operating_area
        self._area_edges = polygon_edges(self.area) if self.area is not None else None
        # Beyond these distances nothing can become active within a step, whatever the headings.
        self.static_reach = 2.0 * self.R + 2.0 * self.L + BUFFER
        self.pair_reach = 4.0 * self.R + 2.0 * self.L + self.s + 2.0 * BUFFER
        self._cache: tuple | None = None  # (positions, estimates, budget) of the last distance check
        self._ones: np.ndarray | None = None
        self._plain_tiers: tuple | None = None
        self._empty: _Near | None = None
        self._false: np.ndarray | None = None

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
        estimate) has moved ``D`` in all from where it was checked, whatever state that was
        (the flown one, or another such as the horizon start's first node).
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
