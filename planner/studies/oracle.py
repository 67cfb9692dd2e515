"""The best open-loop flight with the emitter known: a reference no closed-loop planner is expected to beat.

:func:`open_loop_optimum` flies one team of a scenario for ``steps`` steps so that the
information gathered at the *true* emitter (what ``A_1sigma`` measures) has the largest
``log det``, by one NLP over the whole flight solved by IPOPT from several starts. The
flight obeys what the closed loop's does: the scenario's speed, its turn limit per step, the
team's starting positions and headings (turn, then move, as
:mod:`planner.steering.kinematics`), the hard circle around the emitter and
``min_separation`` between the team's UAVs; the kinds are the team's (fixed teams only). It
knows what no planner does, the emitter's position from the first step, and has no noise, no
threats, no zones and no other teams. Its turn is constant over blocks of ``block`` steps
and the constraints hold at the blocks' ends.

It is a *local* optimum (IPOPT from a few fans of straight flights), not a bound: a planner
could in principle do better, but one that does not know where the emitter is rarely will.
:func:`earliest_time` finds by bisection the first step at which the optimum reaches an area,
which is how ``benchmarks/oracle_lookahead.py`` asks how much sooner than the myopic step any
planner can reach the quality levels of issue 12.

The NLP keeps the information gathered as a state of every block (three entries per block),
as the horizon's stage-wise form does, so its Hessian stays sparse over a flight of a
thousand steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.fim import hybrid_fim

from ..closed_loop.recorder import info_stats
from ..steering.guide import INFORMATION_SCALE, block_function, fan_turns

__all__ = ["OpenLoopOptimum", "open_loop_optimum", "earliest_time", "flight_information"]

_SPREADS_DEG = (10.0, 20.0, 40.0)


@dataclass(frozen=True)
class OpenLoopOptimum:
    """The flight :func:`open_loop_optimum` found.

    Attributes
    ----------
    positions : (steps + 1, K, 2) ndarray, m
        Every UAV's position at every step, the start first.
    headings : (steps + 1, K) ndarray, rad
    turns : (steps, K) ndarray, rad
        The turn of every step (within the scenario's turn limit).
    information : (2, 2) ndarray
        The information gathered at the true emitter over steps 0..steps
        (:func:`flight_information`, recomputed from ``positions``, not the NLP's).
    area_1sigma : float, m^2
        ``pi / sqrt(det information)``, as the closed loop records it (``inf`` where singular).
    status : str
        IPOPT's status of the best start.
    starts : list of (spread_deg, area_1sigma, status)
        Every start tried.
    """

    team: int
    steps: int
    block: int
    positions: np.ndarray
    headings: np.ndarray
    turns: np.ndarray
    information: np.ndarray
    area_1sigma: float
    status: str
    starts: list


def flight_information(positions, sensors, emitter, noise) -> np.ndarray:
    """The information (2, 2) a team's measurements at every row of ``positions`` (n, K, 2) give at ``emitter``."""
    P = np.asarray(positions, dtype=float)
    return sum((hybrid_fim(P[k], tuple(sensors), emitter, noise) for k in range(P.shape[0])), np.zeros((2, 2)))


def _fly(P0, psi0, turns, step) -> tuple[np.ndarray, np.ndarray]:
    """Positions (n + 1, K, 2) and headings (n + 1, K) of per-step ``turns`` (n, K) from ``(P0, psi0)``."""
    headings = psi0 + np.concatenate([np.zeros((1, P0.shape[0])), np.cumsum(turns, axis=0)])
    moves = step * np.stack([np.cos(headings[1:]), np.sin(headings[1:])], axis=-1)
    return P0 + np.concatenate([np.zeros((1,) + P0.shape), np.cumsum(moves, axis=0)]), headings


def _team_inputs(scenario, team: int):
    if not 0 <= team < len(scenario.teams):
        raise ValueError(f"team must be 0..{len(scenario.teams) - 1}, got {team}")
    t = scenario.teams[team]
    if t.is_dynamic:
        raise ValueError(f"team {team} allocates its sensors (sensors = 'dynamic'); the open-loop optimum is for fixed kinds")
    P0 = np.asarray(t.uav_positions, dtype=float)
    return t, P0, np.asarray(t.uav_headings, dtype=float), tuple(t.sensors)


def open_loop_optimum(scenario, team: int = 0, steps: int = 1000, *, block: int = 10, spreads_deg=_SPREADS_DEG,
                      max_iter: int = 3000, initial_turns=None) -> OpenLoopOptimum:
    """The flight of ``steps`` steps of team ``team`` that gathers the most information at its true emitter (module docstring).

    ``steps`` is rounded down to whole blocks. Each start flies the UAVs straight, fanned
    out by ``spread_deg`` (from ``-spread`` to ``+spread`` across the team) from the line to
    the emitter after the first block; ``initial_turns`` (``(steps // block, K)`` block turns,
    rad, clipped into the turn limit) is one more start, tried first (its spread is reported
    as NaN); the best start is returned. A start IPOPT does not
    solve within ``max_iter`` counts with its last iterate where that is a flight within the
    limits (a flight the team could fly, so its area is one it can reach; ``status`` says so).
    Raises RuntimeError where no start gives one.
    """
    if not isinstance(steps, (int, np.integer)) or steps < block or block < 1:
        raise ValueError(f"steps must be a whole number >= block >= 1, got steps={steps!r}, block={block!r}")
    t, P0, psi0, sensors = _team_inputs(scenario, team)
    K, N, step, max_turn = P0.shape[0], int(steps) // block, scenario.step_length, scenario.max_turn
    s, noise = np.asarray(t.emitter, dtype=float), scenario.noise
    starts = [(float(spread), fan_turns(P0, psi0, s, spread, N, block, max_turn)) for spread in spreads_deg]
    if initial_turns is not None:
        given = np.asarray(initial_turns, dtype=float)
        if given.shape != (N, K) or not np.all(np.isfinite(given)):
            raise ValueError(f"initial_turns must be finite block turns of shape ({N}, {K}) (steps // block, UAVs), got shape {given.shape}")
        starts.insert(0, (math.nan, np.clip(given, -max_turn, max_turn)))
    if not starts:
        raise ValueError("no start: give spreads_deg or initial_turns")
    noise_vector = noise.as_vector()
    f = block_function(sensors, block)
    no_threats = np.zeros((0, 3))
    opti = ca.Opti()
    Z, M, U = opti.variable(3 * K, N + 1), opti.variable(3, N + 1), opti.variable(K, N)
    start = INFORMATION_SCALE * hybrid_fim(P0, sensors, s, noise)  # the measurement at the start
    opti.subject_to(Z[:, 0] == np.concatenate([[psi0[j], *P0[j]] for j in range(K)]))
    opti.subject_to(M[:, 0] == np.array([start[0, 0], start[0, 1], start[1, 1]]))
    for n in range(N):
        z_next, entries, _, _ = f(Z[:, n], U[:, n], s, noise_vector, step, no_threats)
        opti.subject_to(Z[:, n + 1] == z_next)
        opti.subject_to(M[:, n + 1] == M[:, n] + entries)
        for j in range(K):
            opti.subject_to(ca.sumsqr(Z[3 * j + 1 : 3 * j + 3, n + 1] - s) / t.hard_radius**2 >= 1)
        if scenario.min_separation > 0:
            for a in range(K):
                for c in range(a + 1, K):
                    gap = Z[3 * a + 1 : 3 * a + 3, n + 1] - Z[3 * c + 1 : 3 * c + 3, n + 1]
                    opti.subject_to(ca.sumsqr(gap) / scenario.min_separation**2 >= 1)
    opti.subject_to(opti.bounded(-max_turn, ca.vec(U), max_turn))
    opti.minimize(-ca.log(M[0, N] * M[2, N] - M[1, N] ** 2))
    opti.solver("ipopt", {"expand": True, "print_time": False}, {"print_level": 0, "max_iter": max_iter, "tol": 1e-8, "sb": "yes"})
    tried, best = [], None
    for spread, turns0 in starts:
        positions, headings = _fly(P0, psi0, np.repeat(turns0, block, axis=0), step)
        Z0 = np.concatenate([headings[::block, :, None], positions[::block]], axis=2).reshape(N + 1, 3 * K).T
        gathered = [np.array([start[0, 0], start[0, 1], start[1, 1]])]
        for n in range(N):
            gathered.append(gathered[-1] + np.asarray(f(Z0[:, n], turns0[n], s, noise_vector, step, no_threats)[1]).ravel())
        opti.set_initial(Z, Z0)
        opti.set_initial(U, turns0.T)
        opti.set_initial(M, np.array(gathered).T)
        try:
            opti.solve()
            turns = np.atleast_2d(opti.value(U)).reshape(K, N).T
        except RuntimeError:  # not converged: its last iterate still counts where it is a flight within the limits
            turns = np.clip(np.atleast_2d(opti.debug.value(U)).reshape(K, N).T, -max_turn, max_turn)
        status, per_step = opti.stats()["return_status"], np.repeat(turns, block, axis=0)
        positions, headings = _fly(P0, psi0, per_step, step)
        if not np.all(np.isfinite(positions)) or not _within_limits(positions[::block], s, t.hard_radius, scenario.min_separation):
            tried.append((spread, math.inf, status))
            continue
        info = flight_information(positions, sensors, s, noise)
        area = info_stats(info)[0]
        tried.append((spread, area, status))
        if best is None or area < best.area_1sigma:
            best = OpenLoopOptimum(team, N * block, block, positions, headings, per_step, info, area, status, tried)
    if best is None:
        raise RuntimeError(f"no start of the open-loop NLP was solved: {tried}")
    return best


def _within_limits(P, s, hard_radius: float, min_separation: float, rtol: float = 1e-6) -> bool:
    """Whether the positions (n, K, 2) keep the hard circle and, pair by pair, ``min_separation`` (the NLP's rows)."""
    if np.any(np.linalg.norm(P - s, axis=2) < hard_radius * (1 - rtol)):
        return False
    K = P.shape[1]
    gaps = [np.linalg.norm(P[:, a] - P[:, c], axis=1) for a in range(K) for c in range(a + 1, K)]
    return min_separation <= 0 or not gaps or min(g.min() for g in gaps) >= min_separation * (1 - rtol)


def earliest_time(scenario, team: int, area: float, *, low: int, high: int, block: int = 10, **options) -> tuple[int | None, dict]:
    """The first step (to ``block``) at which the open-loop optimum reaches ``area``, by bisection in ``[low, high]``.

    Returns ``(steps, {steps: area_1sigma})`` of every flight solved; ``steps`` is None where
    even ``high`` steps do not reach ``area``. A length whose starts IPOPT does not solve
    (none converged, or no flight within the limits) is solved once more from the flight of
    the nearest length already solved (its block turns cut, or the last block's repeated),
    and the better flight counts. A length with no flight within the limits even then counts
    as not reaching ``area`` (``inf``), which can only make the time returned later.
    """
    seen, flights = {}, {}

    def solve(n, initial_turns=None):
        try:
            return open_loop_optimum(scenario, team, n, block=block, initial_turns=initial_turns, **options)
        except RuntimeError:
            return None

    def reaches(n):
        flight = solve(n)
        if (flight is None or not flight.status.startswith("Solve_Succeeded")) and flights:
            nearest = flights[min(flights, key=lambda m: abs(m - n))]
            again = solve(n, _stretched(nearest.turns[::block], n // block))
            if again is not None and (flight is None or again.area_1sigma < flight.area_1sigma):
                flight = again
        seen[n] = math.inf if flight is None else flight.area_1sigma
        if flight is not None:
            flights[n] = flight
        return seen[n] <= area

    lo, hi = (low // block) * block, (high // block) * block
    if not reaches(hi):
        return None, seen
    if reaches(lo):
        return lo, seen
    while hi - lo > block:
        mid = ((lo + hi) // (2 * block)) * block
        lo, hi = (lo, mid) if reaches(mid) else (mid, hi)
    return hi, seen


def _stretched(turns, blocks: int) -> np.ndarray:
    """Block turns ``(n, K)`` cut to ``blocks``, or continued by repeating the last block's turns."""
    if blocks <= turns.shape[0]:
        return turns[:blocks]
    return np.concatenate([turns, np.repeat(turns[-1:], blocks - turns.shape[0], axis=0)])
