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

import numpy as np

from .escape import BUFFER, GPS_SIGMAS, LEFT, RIGHT, SafeStep, _Static, chord_separation, pair_bounds, solve_2sat, turn_centres
from .kinematics import wrap_angle
from .proximity import Proximity

__all__ = ["BUFFER", "GPS_SIGMAS", "LEFT", "RIGHT", "SafeStep", "SafetyLayer", "chord_separation", "pair_bounds", "solve_2sat", "turn_centres"]

log = logging.getLogger(__name__)


class SafetyLayer(Proximity):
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
        super().__init__(scenario, keep_out_margin)
        self.enforcing = bool(scenario.guarantees)
        self.offsets = np.linspace(-self.phi, self.phi, 2 * (n_candidates // 2) + 1)
        self._sides: np.ndarray | None = None
        self._sides_state: tuple[np.ndarray, np.ndarray] | None = None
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

    def preview(self, positions, headings, proposed, estimates, proposed_positions=None) -> SafeStep:
        """What :meth:`certify` makes of ``proposed``, the layer left as it was (no sides committed, its warning flag kept)."""
        kept = self._sides, self._sides_state, self.warned
        try:
            return self.certify(positions, headings, proposed, estimates, proposed_positions=proposed_positions)
        finally:
            self._sides, self._sides_state, self.warned = kept

    def admissible(self, positions, headings, proposed, estimates, active=None, gps_sigma=None, proposed_positions=None,
                   commit: bool = True) -> bool:
        """Whether the proposed step is admissible as a whole (the horizon planner's certification).

        When it is and ``commit``, the sides that make its new state safe are committed, as by
        :meth:`certify` (the step is then to be executed as proposed); ``commit=False`` only
        asks (per-team certification of a split plan, :mod:`planner.steering.horizon_certify`).
        """
        P, H, Psi, S, act, P1 = self._inputs(positions, headings, proposed, estimates, active, proposed_positions)
        if not self.enforcing:
            return not self._keep_out_fails(P[act], P1[act], Psi[act], S, np.flatnonzero(act)).any()
        tiers = self._tiers(P.shape[0], gps_sigma)
        ok, sides = self._admissible(P, H, P1, Psi, S, act, self._near(P, S, act, tiers[0]), tiers)
        if ok and commit:
            self._commit(sides, P1, Psi)
        return ok

    def escape_sides(self, positions, headings, estimates, active=None, gps_sigma=None) -> np.ndarray:
        """(U,) the loiter side each UAV is committed to in the current state: ``+1`` left, ``-1`` right.

        The sides of the last certified step if the UAVs are where it left them; else those
        that make the current state safe (2-SAT), else each UAV's best side alone. The
        horizon NLP keeps its first node's escape circles on these sides
        (:func:`planner.steering.nlp_geometry.escape_rows`).
        """
        P = np.asarray(positions, dtype=float)
        H = np.asarray(headings, dtype=float)
        S = np.asarray(estimates, dtype=float)
        act = self._all_active(P.shape[0]) if active is None else np.asarray(active, dtype=bool)
        tiers = self._tiers(P.shape[0], gps_sigma)
        sides, _ = self._current_sides(P, H, S, act, self._near(P, S, act, tiers[0]), tiers)
        return np.where(np.asarray(sides) == LEFT, 1.0, -1.0)

    def state_sides(self, positions, headings, estimates, active=None) -> np.ndarray | None:
        """(U,) sides (``+1`` left, ``-1`` right) that make a state safe, or None if none do.

        With the buffers if possible, else at the exact limits. The horizon planner asks this
        of its start's first node: the sides the NLP's escape rows then keep. What is near
        that state is checked through the distance cache, whose budgets hold for any state
        (one step from the flown one here): while nothing can be within reach, the check is
        skipped.
        """
        P = np.asarray(positions, dtype=float)
        H = np.asarray(headings, dtype=float)
        S = np.asarray(estimates, dtype=float)
        act = self._all_active(P.shape[0]) if active is None else np.asarray(active, dtype=bool)
        tiers = self._tiers(P.shape[0], None)
        near = self._near(P, S, act, tiers[0])
        for tier in tiers:
            ok, sides = self._state_sides(P, H, S, act, near, tier)
            if ok:
                return np.where(np.asarray(sides) == LEFT, 1.0, -1.0)
        return None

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
        check = np.flatnonzero(static_near & act)
        if check.size or pairs:  # the loiter circles matter only where something is near
            centres, offsets = turn_centres(P, H, self.R, self.phi)
        for u in check:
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
