"""The mission guide: a coarse plan of a team's whole approach at the estimate, flown while the team is far out.

The horizon NLP sees 80 s ahead. A team that starts far out (the bunched starts of
``lookahead_bunched``) gains most from a choice it makes early and that pays only when its
UAVs reach their circle: fanning out on straight lines so that they arrive together and
spread, instead of swinging out in arcs and arriving one by one. The open-loop optimum with
the emitter known (:mod:`planner.studies.oracle`) makes that choice; the guide makes it with
what the planner knows. For every fixed-sensor team it solves one NLP (IPOPT) over a window
of :data:`WINDOW_S` seconds ahead in blocks of :data:`BLOCK` steps, each block one constant
turn per UAV: the *certainty-equivalent* plan, with the team's current estimate as the
emitter and the information gathered so far as the prior, that maximises the mean ``log det``
of the information at :data:`CHECKPOINTS` points of the window, its end the last (the
measurements every :data:`SAMPLE` steps, each counted ``SAMPLE`` times), plus the mean over the same steps of the soft threat factors of
eq. (19) (the horizon NLP's weighting with nothing gathered yet); the hard circle around the
estimate holds at the blocks' ends, :data:`SEPARATION_FACTOR` times ``min_separation`` at the
sampled steps. Positions are in km in the NLP (in m IPOPT's steps mix 1e4 m with 0.1 rad).
It is re-solved every block, from the previous plan shifted by one block, or at once where
the flown state is not the one it planned (the safety layer changed a step); its first
block's turn is flown, as a plan whose first step the safety layer certifies. A team is
guided until one of its UAVs is within :data:`HANDOVER_M` of its keep-out circle, then by the
horizon NLP for good.

What it gains and costs (``benchmarks/bench_lookahead.py --variants guide``; README, *Where
look-ahead matters*, and docs/horizon.md, *The mission guide*): on ``lookahead_bunched``,
Fig. 1a (seeds 0 and 1), Fig. 1d and 1e (seed 0) it is no later than the myopic step at 1e-3
and 1e-4 m^2 on all 12 team-runs, the bunched column 16.7 % sooner at 1e-4 (the horizon
9.7 %); but the final ``A_1sigma`` is the larger than the horizon's on 5 of 12 and a run
takes 3-5x the horizon's, so it is off by default. IPOPT runs with the adaptive barrier update (:data:`GUIDE_IPOPT`): with the
monotone one the first solve from the fan stalled at the iteration limit.
The guide knows no no-fly zone, operating area or hard threat circle, so a scenario with any
of them is refused.
"""

from __future__ import annotations

import math
import time
from functools import lru_cache

import casadi as ca
import numpy as np

from models.fim import masked_fim_sx, sensor_masks
from models.noise import NOISE_SIZE

from .horizon_split import merged
from .kinematics import unit, wrap_angle

WINDOW_S = 1200.0
"""s: how far ahead the guide plans."""
BLOCK = 25
"""Steps per block of the guide (one constant turn per UAV), and between its solves."""
SAMPLE = 5
"""The guide counts the measurements of every ``SAMPLE``-th step, each ``SAMPLE`` times."""
HANDOVER_M = 5000.0
"""m: a team is guided until one of its UAVs is this close to its keep-out circle."""
FLOOR = 1e-6
"""Added to the diagonal of the scaled prior (a millionth of a step's information 40 km out): a bunched team's
information is nearly singular, and its ``log det`` at the first checkpoint rounds to the log of a negative number."""
CHECKPOINTS = 4
"""The guide maximises the mean ``log det`` of the information at this many points of its window (a quarter, half, three
quarters, its end): at its end alone it gave up the early information (1e-3 m^2 reached later than by the myopic step)."""
SEPARATION_FACTOR = 1.5
"""The guide keeps the team's UAVs ``SEPARATION_FACTOR * min_separation`` apart (at its sampled steps), so
that the safety layer, which asks ``min_separation`` plus buffers of every step and its loiter
circles, certifies its steps."""
INFORMATION_SCALE = 1e-3
"""The information entries of the guide's and the oracle's NLPs are kept in these units (a step 40 km out gathers about 1)."""
POSITION_UNIT_M = 1000.0
"""m: the unit of the guide NLP's position variables."""
USABLE = ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded")
"""IPOPT statuses whose point the guide flies (the last, its last iterate); after any other it keeps its start."""
GUIDE_IPOPT = {"print_level": 0, "max_iter": 300, "tol": 1e-4, "sb": "yes", "mumps_pivot_order": 0, "mu_strategy": "adaptive"}
"""The guide's IPOPT options: AMD ordering (as the horizon NLP's) and the adaptive barrier update, with which the first
solve of the bunched column converges (docs/horizon.md, *The mission guide*). ``tol`` 1e-4 (1e-6 before 2026-12-24): the
bunched starts' solves take 44 iterations (median) instead of 81, and every team reached each level as soon or sooner on
``lookahead_bunched``, Fig. 1a and Fig. 1d (seed 0, 2000 steps). The first solve, from the fan, now stops near it (the
column over 600 s: +0.011 in the mean log det, against more than +0.1 at 1e-6; ``tests/test_guide.py``); the solves
every 25 s take it on from there. ``max_iter`` 100 was faster still but cost Fig. 1a's team 1 50 s at 1e-4 m^2."""


@lru_cache(maxsize=8)
def block_function(sensors: tuple, block: int, sample: int = 1, n_threats: int = 0) -> ca.Function:
    """``(z, u, emitter, noise, step, threats) -> (z_next, information entries, threat term, sampled positions)`` of one block.

    ``z`` stacks every UAV's heading and position, ``u`` (K,) its turn at every step of the
    block (turn, then move); the information of every ``sample``-th step's measurements,
    counted ``sample`` times (scaled by :data:`INFORMATION_SCALE`, entries 00, 01, 11); the
    threat term is the sum over the same steps of eq. (19)'s ``log(1 - exp(-d / kappa))``,
    also counted ``sample`` times; ``threats`` (n_threats, 3) rows ``x, y, kappa``. The
    sampled positions (2 K, block // sample) are every UAV's ``x, y`` at the same steps.
    """
    K = len(sensors)
    z, u = ca.SX.sym("z", 3 * K), ca.SX.sym("u", K)
    s, noise, step = ca.SX.sym("s", 2), ca.SX.sym("noise", NOISE_SIZE), ca.SX.sym("step")
    threats = ca.SX.sym("threats", n_threats, 3)
    masks = ca.DM(sensor_masks(sensors))
    psi = [z[3 * j] for j in range(K)]
    pos = [z[3 * j + 1 : 3 * j + 3] for j in range(K)]
    gathered, penalty, samples = ca.SX.zeros(2, 2), ca.SX(0), []
    for k in range(block):
        for j in range(K):
            psi[j] = psi[j] + u[j]
            pos[j] = pos[j] + step * ca.vertcat(ca.cos(psi[j]), ca.sin(psi[j]))
        if (k + 1) % sample == 0 or sample == 1:
            gathered += sample * masked_fim_sx(ca.horzcat(*pos).T, s, noise, masks)
            samples.append(ca.vertcat(*pos))
            for j in range(K):
                for m in range(n_threats):
                    d = ca.sqrt(ca.sumsqr(pos[j] - threats[m, :2].T))
                    penalty += sample * ca.log(-ca.expm1(-d / threats[m, 2]))
    z_next = ca.vertcat(*[ca.vertcat(psi[j], pos[j]) for j in range(K)])
    entries = INFORMATION_SCALE * ca.vertcat(gathered[0, 0], gathered[0, 1], gathered[1, 1])
    return ca.Function("guide_block", [z, u, s, noise, step, threats], [z_next, entries, penalty, ca.horzcat(*samples)])


def checkpoints(N: int, count: int = CHECKPOINTS) -> tuple[int, ...]:
    """The block ends (1..N) whose information the guide's objective averages: ``count`` evenly spaced, the last N."""
    return tuple(sorted({max(1, (N * q) // count) for q in range(1, count + 1)}))


def fan_turns(P0, psi0, s, spread_deg: float, N: int, block: int, max_turn: float, lateral: bool = False) -> np.ndarray:
    """(N, K) block turns: the first block turns each UAV towards its fanned course (as far as the limit allows), then straight.

    The courses spread from ``-spread_deg`` to ``+spread_deg`` about the line to ``s``: in
    the UAVs' order, or with ``lateral`` in the order of their offsets across that line, so
    that no two courses cross (UAVs abreast fan outwards).
    """
    K = P0.shape[0]
    to_s = math.atan2(*(s - P0.mean(axis=0))[::-1])
    fan = np.radians(np.linspace(-spread_deg, spread_deg, K) if K > 1 else [0.0])
    if lateral:  # the UAV farthest to the right of the line takes the course farthest right
        across = (P0 - P0.mean(axis=0)) @ np.array([-math.sin(to_s), math.cos(to_s)])
        fan = fan[np.argsort(np.argsort(across))]
    courses = to_s + fan
    change = (courses - psi0 + np.pi) % (2 * np.pi) - np.pi
    turns = np.zeros((N, K))
    turns[0] = np.clip(change / block, -max_turn, max_turn)
    return turns


class GuideUnsupported(ValueError):
    """The planner's options or scenario ask the guide for what it does not plan (``guide=True``)."""


def unsupported(scenario) -> list[str]:
    """What of ``scenario`` the guide does not plan for (empty: it can guide)."""
    why = []
    if scenario.no_fly_zones:
        why.append("no-fly zones")
    if scenario.operating_area is not None:
        why.append("an operating area")
    if any(t.hard_radius for t in scenario.threats):
        why.append("hard threat circles")
    return why


class TeamGuide:
    """One fixed-sensor team's guide NLP (module docstring): ``solve`` gives its block turns."""

    def __init__(self, team, scenario, *, window_s: float = WINDOW_S, block: int = BLOCK, sample: int = SAMPLE):
        K = len(team.sensors)
        self.K, self.block = K, int(block)
        self.N = N = max(1, int(round(window_s / (scenario.dt * block))))
        self.step, self.max_turn = scenario.step_length, scenario.max_turn
        self.noise = scenario.noise.as_vector()
        self.threats = np.array([[*t.center, t.kappa] for t in scenario.threats], dtype=float).reshape(-1, 3)
        self.f = f = block_function(tuple(team.sensors), self.block, int(sample), self.threats.shape[0])
        opti = ca.Opti()
        # the states' variables in rad and km (in m, IPOPT's steps mix 1e4 m with 0.1 rad and take hundreds of iterations)
        self.unit = np.tile([1.0, POSITION_UNIT_M, POSITION_UNIT_M], K)
        Zu, M, U = opti.variable(3 * K, N + 1), opti.variable(3, N + 1), opti.variable(K, N)
        Z = ca.mtimes(ca.diag(ca.DM(self.unit)), Zu)
        self.s, self.z0, self.m0 = opti.parameter(2), opti.parameter(3 * K), opti.parameter(3)
        opti.subject_to(Zu[:, 0] == self.z0 / self.unit)
        opti.subject_to(M[:, 0] == self.m0)
        penalty = 0
        for n in range(N):
            z_next, entries, threat, at = f(Z[:, n], U[:, n], self.s, self.noise, self.step, self.threats)
            opti.subject_to(Zu[:, n + 1] == z_next / self.unit)
            opti.subject_to(M[:, n + 1] == M[:, n] + entries)
            penalty += threat
            for j in range(K):
                opti.subject_to(ca.sumsqr(Z[3 * j + 1 : 3 * j + 3, n + 1] - self.s) / team.hard_radius**2 >= 1)
            if scenario.min_separation > 0:  # at every sampled step, with room for the safety layer's buffers
                for a in range(K):
                    for c in range(a + 1, K):
                        gap = at[2 * a : 2 * a + 2, :] - at[2 * c : 2 * c + 2, :]
                        opti.subject_to(ca.sum1(gap**2).T / (SEPARATION_FACTOR * scenario.min_separation) ** 2 >= 1)
        opti.subject_to(opti.bounded(-self.max_turn, ca.vec(U), self.max_turn))
        # the information along the window (the mean log det at its checkpoints); the soft factors as the
        # horizon NLP weighs them with nothing gathered yet: their mean over the steps
        self.checkpoints = checkpoints(N)
        self.objective = sum(ca.log(M[0, n] * M[2, n] - M[1, n] ** 2) for n in self.checkpoints) / len(self.checkpoints) \
            + penalty / (N * self.block)
        opti.minimize(-self.objective)
        opti.solver("ipopt", {"expand": True, "print_time": False, "show_eval_warnings": False}, dict(GUIDE_IPOPT))
        self.opti, self.Z, self.M, self.U = opti, Zu, M, U
        self.turns = None  # (N, K) block turns of the last solve

    def _rollout(self, z0, m0, s, turns) -> tuple[list, list, float]:
        """The block-end states and scaled information (N + 1 each, from ``z0``, ``m0``) of block turns (N, K), and the threat term."""
        Zs, Ms, penalty = [z0], [m0], 0.0
        for n in range(self.N):
            z_next, entries, threat, _ = self.f(Zs[-1], turns[n], s, self.noise, self.step, self.threats)
            Zs.append(np.asarray(z_next).ravel())
            Ms.append(Ms[-1] + np.asarray(entries).ravel())
            penalty += float(threat)
        return Zs, Ms, penalty

    def _value(self, Ms, penalty: float) -> float:
        """The objective of a rollout (:meth:`_rollout`), as the NLP's."""
        return float(np.mean([np.log(Ms[n][0] * Ms[n][2] - Ms[n][1] ** 2) for n in self.checkpoints]) + penalty / (self.N * self.block))

    def start(self, P0, psi0, s, shift: int) -> np.ndarray:
        """The start's block turns: the last plan shifted by ``shift`` blocks (the last block repeated), else a straight fan."""
        if self.turns is None:
            return fan_turns(P0, psi0, s, 20.0, self.N, self.block, self.max_turn, lateral=True)
        shift = min(int(shift), self.N - 1)
        return np.vstack([self.turns[shift:], np.repeat(self.turns[-1:], shift, axis=0)])

    def solve(self, P0, psi0, s, prior, shift: int = 1) -> tuple[np.ndarray, str, int, float, float]:
        """Block turns (N, K) from the state ``(P0, psi0)`` at estimate ``s`` with the information ``prior`` gathered.

        Returns ``(turns, status, iterations, seconds, objective)``. A solve stopped by
        ``max_iter`` gives its last iterate, clipped into the turn limit; any other that
        does not succeed (or a point not finite) gives the start's turns, the previous plan
        shifted, and says so in the status (``"... (the start kept)"``).
        """
        K, N = self.K, self.N
        z0 = np.concatenate([[psi0[j], *P0[j]] for j in range(K)])
        m0 = INFORMATION_SCALE * np.array([prior[0, 0], prior[0, 1], prior[1, 1]]) + [FLOOR, 0.0, FLOOR]
        turns0 = self.start(P0, psi0, s, shift)
        Zs, Ms, penalty0 = self._rollout(z0, m0, s, turns0)
        opti = self.opti
        opti.set_value(self.s, s)
        opti.set_value(self.z0, z0)
        opti.set_value(self.m0, m0)
        opti.set_initial(self.Z, np.array(Zs).T / self.unit[:, None])
        opti.set_initial(self.M, np.array(Ms).T)
        opti.set_initial(self.U, turns0.T)
        t0 = time.perf_counter()
        try:
            opti.solve()
            turns, value = opti.value(self.U), float(opti.value(self.objective))
        except RuntimeError:
            turns, value = opti.debug.value(self.U), float(opti.debug.value(self.objective))
        seconds = time.perf_counter() - t0
        stats = opti.stats()
        status = str(stats.get("return_status", "unknown"))
        turns = np.clip(np.asarray(turns, dtype=float).reshape(K, N).T, -self.max_turn, self.max_turn)
        if status not in USABLE or not np.all(np.isfinite(turns)) or not math.isfinite(value):
            turns, status, value = turns0, f"{status} (the start kept)", self._value(Ms, penalty0)
        self.turns = turns
        return turns, status, int(stats.get("iter_count", 0)), seconds, value


class MissionGuide:
    """A horizon planner's guide: which teams are guided, their :class:`TeamGuide`, and the guided steps.

    ``make_plan``: the plan type to return (:class:`~planner.steering.horizon.HorizonPlan`).
    A team is guided from the planner's first call while its UAVs are all farther than
    :data:`HANDOVER_M` from its keep-out circle (dynamic teams never: the guide's kinds are
    fixed), and from then on by the horizon NLP. While any team is guided the others are
    planned team by team (:mod:`~planner.steering.horizon_split`), so that a step the safety
    layer refuses costs only the teams whose own step fails. A guided step reports the guide's
    IPOPT status (``"guide: Solve_Succeeded"`` on the steps it solves, ``"guide"`` between),
    iterations and solver time, and its objective (the guide NLP's, as both ``objective`` and
    ``initial_objective``).
    """

    def __init__(self, planner, make_plan):
        self.planner, self.make_plan = planner, make_plan
        teams = planner.scenario.teams
        self.guides = [None] * len(teams)
        self.guided = np.array([not t.is_dynamic for t in teams])
        self._expected = [None] * len(teams)  # (positions, headings) each guided team should be in at the next call
        self._since = [0] * len(teams)  # steps flown since the team's last solve
        self._objective = [0.0] * len(teams)
        self.active = bool(self.guided.any())

    def update(self, P, S) -> bool:
        """Hand over every guided team now within :data:`HANDOVER_M` of its keep-out circle; is any team still guided?"""
        lay = self.planner.layout
        for i, sl in enumerate(lay.slices):
            if self.guided[i] and np.min(np.linalg.norm(P[sl] - S[i], axis=1)) - lay.hard_radii[i] < HANDOVER_M:
                self.guided[i] = False
        self.active = bool(self.guided.any())
        if not self.active:  # the last team handed over: the planner's joint NLP starts afresh
            self.planner._previous = None
        return self.active

    def reset(self) -> None:
        """Forget the guides' plans (the teams handed over stay so)."""
        for g in self.guides:
            if g is not None:
                g.turns = None
        self._expected = [None] * len(self.guides)

    def plan(self, P, headings, S, team_sensors, priors, steps_left=None):
        """The guided teams' steps and the others' horizon plans (team by team), merged."""
        hp = self.planner
        if hp.layout.n_teams == 1:
            return self.team_step(0, P, headings, S[0], priors[0])
        split = hp._split
        split.active = True  # planned team by team (planned_apart): a refused step costs only the failing teams
        plans = [self.team_step(i, P[sl], headings[sl], S[i], priors[i]) if self.guided[i]
                 else split.plan_team(i, P, headings, S, team_sensors, priors, steps_left) for i, sl in enumerate(hp.layout.slices)]
        built = [p for p in split.team_planners if p is not None]
        hp.jit_used = bool(built) and all(p.jit_used for p in built)
        return merged(plans, hp.layout, [t.name for t in hp.scenario.teams])

    def team_step(self, i: int, P, headings, s, prior):
        """Team ``i``'s guided step from ``(P, headings)`` (its UAVs'), estimate ``s``, information ``prior``."""
        hp = self.planner
        t0 = time.perf_counter()
        if self.guides[i] is None:
            self.guides[i] = TeamGuide(hp.scenario.teams[i], hp.scenario)
        guide, expected = self.guides[i], self._expected[i]
        flown = expected is not None and np.allclose(P, expected[0], atol=1e-6) and np.allclose(
            wrap_angle(headings - expected[1]), 0.0, atol=1e-9)
        status, iterations, seconds, warm = "guide", 0, 0.0, guide.turns is not None
        if not flown or self._since[i] >= guide.block:
            shift = self._since[i] // guide.block if flown else 0
            _, solved, iterations, seconds, self._objective[i] = guide.solve(P, headings, s, prior, shift=shift)
            status, self._since[i] = f"guide: {solved}", 0
        turns = guide.turns
        into = self._since[i]
        per_step = np.concatenate([np.repeat(turns[:1], guide.block - into, axis=0), np.repeat(turns[1:], guide.block, axis=0)])
        if per_step.shape[0] < hp.span:
            per_step = np.concatenate([per_step, np.repeat(per_step[-1:], hp.span - per_step.shape[0], axis=0)])
        psi = headings + np.cumsum(per_step[: hp.span], axis=0)
        pos = P + np.cumsum(hp.layout.step_length * unit(psi), axis=0)
        self._since[i] += 1
        self._expected[i] = (pos[0].copy(), psi[0].copy())
        K = P.shape[0]
        return self.make_plan(
            positions=pos[0], headings=psi[0], trajectory=pos[hp._ends], heading_trajectory=psi[hp._ends], success=True, status=status,
            solve_time=time.perf_counter() - t0, solver_time=seconds, iterations=iterations, fallback=False, warm_started=warm,
            objective=self._objective[i], initial_objective=self._objective[i], keep_out_active=np.zeros(K, dtype=bool),
            singular=np.zeros(1, dtype=bool), solver="ipopt", jit=False, nodes=hp._nodes,
        )
