"""Receding-horizon planner: one multi-step NLP over all teams, solved by IPOPT.

Decision variables are the headings of every UAV at ``H`` planning nodes; the turn between
nodes is bounded by ``m * turn_rate * T`` for a node of ``m`` steps, and positions follow
the constant-rate arc of ``m`` chords of length ``v T``, so constant speed and the turn
limit hold by construction (with ``m = 1``: ``p_k = p_{k-1} + v T [cos psi_k, sin psi_k]``).
By default the first 40 % of the nodes are single steps and the rest blocks of 4 and 8
steps (move blocking, :func:`default_blocks`): 20 nodes look 80 s ahead.

The objective is, for each team,

``log det(fim_prior + sum_k m_k Phi_H(p_k) + M Phi_H(p_H))
  + w / span * sum_k m_k [ -log sum_j r_jk^beta + soft factors_k ]``

built from the same CasADi expressions as :mod:`models`: the information gathered so far,
plus every planned measurement with the allocation in force, plus ``M`` (``terminal_steps``,
default three spans) measurements at the final node that stand for the mission after the
horizon; then the range force of eq. (8) and the soft factors of eq. (19), averaged over the
planned steps and weighted by ``w``, the planned share of the information (so that, as
information accumulates, they keep the weight relative to log det that they have in the
paper's one-step objective). Hard constraints: every node outside the team's hard radius
(plus the keep-out margin) of its current estimate, every pair of UAVs at least
``min_separation`` apart at every node, and optionally every threat a hard keep-out circle
of radius kappa.

The NLP is multiple-shooting with the information matrices lifted into variables, which
keeps the Hessian block-sparse. It is built once per structure (team sizes, sensor pattern,
blocks, threat count); positions, headings, estimates, prior information and every tuning
number are parameters. Each call warm-starts from the previous solution shifted by one step
(primal and duals); the first call, and any after a failure, starts from the myopic rollout.
Only the first step is executed. If IPOPT fails, returns an infeasible point, or a point
worse than its start, the step falls back to the myopic step and says so.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from models._checks import as_float
from models.fim import build_fim, hybrid_fim_sx
from models.noise import NOISE_SIZE
from models.objective import range_force_sx, soft_factors_sx

from ._structure import check_plan_inputs, layout_of
from .kinematics import keep_out_step, wrap_angle
from .myopic import MyopicPlanner

log = logging.getLogger(__name__)

DEFAULT_IPOPT = {
    "tol": 1e-4,
    "acceptable_tol": 1e-3,
    "max_iter": 200,
    "print_level": 0,
    "sb": "yes",
    "warm_start_init_point": "yes",
    "warm_start_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
    "mu_init": 1e-3,
    "constr_viol_tol": 1e-6,
    # A plan is due every T = 1 s: a solve that runs long falls back to the myopic step.
    "max_wall_time": 0.5,
}


KM = 1000.0  # the NLP works in kilometres; the models take metres


@dataclass(frozen=True)
class _Problem:
    solver: ca.Function
    objective: ca.Function  # (x, p) -> objective to maximise
    constraints: ca.Function  # (x, p) -> g
    evaluate: ca.Function  # (x, p) -> (objective, g)
    information: ca.Function  # (x, p) -> lifted information entries consistent with the trajectory
    n_x: int
    n_g: int
    n_uavs: int
    horizon: int
    n_teams: int
    lbg: np.ndarray
    ubg: np.ndarray
    build_time: float

    @property
    def per_step_x(self) -> int:
        return 3 * self.n_uavs

    @property
    def per_step_g(self) -> int:
        return (self.n_g - 3 * self.n_teams) // self.horizon


@lru_cache(maxsize=64)
def _build(team_sensors, n_threats: int, blocks: tuple[int, ...], hard_threats: bool, ipopt_items: tuple, keep_uavs=None, sep_pairs=None) -> _Problem:
    """Multiple-shooting NLP with the information matrices lifted into variables.

    Variables, step by step: headings ``psi`` (U), east and north positions (U each, km);
    then the normalised information entries ``(a, b, c)`` of each team. Lifting the
    information keeps the Hessian of the Lagrangian block-sparse (each step's FIM depends on
    that step's positions only), which makes each IPOPT iteration cheap.
    """
    t0 = time.perf_counter()
    sizes = [len(s) for s in team_sensors]
    U, N, Hn = sum(sizes), len(sizes), len(blocks)
    keep_uavs = tuple(range(U)) if keep_uavs is None else tuple(keep_uavs)
    sep_pairs = _all_pairs(U) if sep_pairs is None else tuple(sep_pairs)
    p0 = ca.SX.sym("uav_positions_km", U, 2)
    psi0 = ca.SX.sym("uav_headings", U)
    S_m = ca.SX.sym("emitter_estimates", N, 2)  # metres: the FIM differentiates with respect to it
    S = S_m / KM
    priors = ca.SX.sym("fim_priors", 2, 2 * N)
    scales = ca.SX.sym("fim_scales", N)
    weights = ca.SX.sym("shaping_weights", N)
    tail = ca.SX.sym("terminal_steps")
    noise = ca.SX.sym("noise", NOISE_SIZE)
    betas = ca.SX.sym("betas", N)
    centers = ca.SX.sym("threat_centers_km", n_threats, 2)
    kappas = ca.SX.sym("threat_kappas_km", n_threats)
    rho = ca.SX.sym("clearance_km")
    radii = ca.SX.sym("hard_radii_km", N)
    min_sep = ca.SX.sym("min_separation_km")
    step = ca.SX.sym("step_length_km")
    max_turn = ca.SX.sym("max_turn")
    params = [p0, psi0, S_m, priors, scales, weights, tail, noise, betas, centers, kappas, rho, radii, min_sep, step, max_turn]

    psi = [ca.SX.sym(f"psi_{k}", U) for k in range(Hn)]
    X = [ca.SX.sym(f"x_{k}", U) for k in range(Hn)]
    Y = [ca.SX.sym(f"y_{k}", U) for k in range(Hn)]
    lifted = [ca.SX.sym(f"info_{i}", 3) for i in range(N)]

    bounds = np.concatenate([[0], np.cumsum(sizes)])
    rows = [list(range(int(a), int(b))) for a, b in zip(bounds[:-1], bounds[1:])]
    team_of = np.repeat(np.arange(N), sizes)
    objective = ca.SX(0)
    info_sum = [priors[:, 2 * i : 2 * i + 2] for i in range(N)]
    g, lbg, ubg = [], [], []

    def add(expr, lo, hi):
        g.append(expr)
        lbg.extend([lo] * expr.numel())
        ubg.extend([hi] * expr.numel())

    for k in range(Hn):
        Pk = ca.horzcat(X[k], Y[k])
        prev_psi = psi0 if k == 0 else psi[k - 1]
        prev_x = p0[:, 0] if k == 0 else X[k - 1]
        prev_y = p0[:, 1] if k == 0 else Y[k - 1]
        m = int(blocks[k])
        add(psi[k] - prev_psi, -np.inf, np.inf)  # bounds (m * max_turn) set at solve time
        # A node of m steps turns at a constant rate: an exact arc of m chords.
        rate = (psi[k] - prev_psi) / m
        add(X[k] - prev_x - step * sum(ca.cos(prev_psi + s * rate) for s in range(1, m + 1)), 0.0, 0.0)
        add(Y[k] - prev_y - step * sum(ca.sin(prev_psi + s * rate) for s in range(1, m + 1)), 0.0, 0.0)
        for i, sensors in enumerate(team_sensors):
            P_m = KM * Pk[rows[i], :]
            s_m = S_m[i, :].T
            # m measurements, counted at the node (the arc's end).
            weight = m + (tail if k == Hn - 1 else 0)
            info_sum[i] = info_sum[i] + weight * hybrid_fim_sx(P_m, s_m, noise, sensors)
            others = [r for r in range(U) if r not in rows[i]]
            other = Pk[others, :] if others else ca.SX(0, 2)
            P_i = Pk[rows[i], :]
            shaping = -range_force_sx(P_i, S[i, :].T, betas[i]) + soft_factors_sx(P_i, centers, kappas, other, rho)
            objective += weights[i] * m * shaping / sum(blocks)
        keep = [((X[k][j] - S[int(team_of[j]), 0]) ** 2 + (Y[k][j] - S[int(team_of[j]), 1]) ** 2) / radii[int(team_of[j])] ** 2 for j in keep_uavs]
        if keep:
            add(ca.vertcat(*keep), 1.0, np.inf)
        sep = [((X[k][a] - X[k][b]) ** 2 + (Y[k][a] - Y[k][b]) ** 2) / min_sep**2 for a, b in sep_pairs]
        if sep:
            add(ca.vertcat(*sep), 1.0, np.inf)
        if hard_threats and n_threats:
            hard = [((X[k][a] - centers[l, 0]) ** 2 + (Y[k][a] - centers[l, 1]) ** 2) / kappas[l] ** 2 for a in range(U) for l in range(n_threats)]
            add(ca.vertcat(*hard), 1.0, np.inf)
    consistent = []
    for i in range(N):
        F = info_sum[i] / scales[i]
        entries = ca.vertcat(F[0, 0], F[0, 1], F[1, 1])
        consistent.append(entries)
        add(lifted[i] - entries, 0.0, 0.0)
        a, b, c = lifted[i][0], lifted[i][1], lifted[i][2]
        objective += ca.log(a * c - b * b)

    x = ca.vertcat(*[ca.vertcat(psi[k], X[k], Y[k]) for k in range(Hn)], *lifted)
    p = ca.vertcat(*[ca.vec(q) for q in params])
    g = ca.vertcat(*g)
    opts = {"ipopt": dict(ipopt_items), "print_time": False, "error_on_fail": False}
    solver = ca.nlpsol("horizon_nlp", "ipopt", {"x": x, "p": p, "f": -objective, "g": g}, opts)
    problem = _Problem(
        solver=solver,
        objective=ca.Function("horizon_objective", [x, p], [objective], ["x", "p"], ["objective"]),
        constraints=ca.Function("horizon_constraints", [x, p], [g], ["x", "p"], ["g"]),
        evaluate=ca.Function("horizon_evaluate", [x, p], [objective, g], ["x", "p"], ["objective", "g"]),
        information=ca.Function("horizon_information", [x, p], [ca.vertcat(*consistent)], ["x", "p"], ["information"]),
        n_x=int(x.numel()),
        n_g=int(g.numel()),
        n_uavs=U,
        horizon=Hn,
        n_teams=N,
        lbg=np.array(lbg, dtype=float),
        ubg=np.array(ubg, dtype=float),
        build_time=0.0,
    )
    object.__setattr__(problem, "build_time", time.perf_counter() - t0)
    log.info("built horizon NLP (U=%d, H=%d, %d variables, %d constraints) in %.2f s", U, Hn, problem.n_x, problem.n_g, problem.build_time)
    return problem


def _within(x, g, lbg, ubg, tol: float = 1e-5) -> bool:
    """``x`` finite and the constraint values ``g`` within their bounds (scaled constraints)."""
    return bool(np.all(np.isfinite(x)) and np.all(np.isfinite(g)) and np.all(g >= lbg - tol) and np.all(g <= ubg + tol))


def _all_pairs(n: int) -> tuple[tuple[int, int], ...]:
    return tuple((a, b) for a in range(n) for b in range(a + 1, n))


def default_blocks(horizon: int) -> tuple[int, ...]:
    """Steps per planning node: the first 40 % one step each, then 4 and 8 steps (move blocking).

    For ``horizon = 20`` this is eight 1-step nodes, six 4-step and six 8-step nodes: the plan
    looks 80 s ahead with 20 nodes, far enough to see a loop of the turn-rate limit (72 s at
    5 deg/s) that a 20-step plan cannot. ``blocks=(1,) * H`` plans every step.
    """
    fine = max(1, int(round(0.4 * horizon)))
    rest = horizon - fine
    return (1,) * fine + (4,) * (rest // 2) + (8,) * (rest - rest // 2)


@dataclass(frozen=True, eq=False)
class HorizonPlan:
    """One receding-horizon planning step for every UAV.

    Attributes
    ----------
    positions : (U, 2) ndarray, m
        Next waypoints (the first step of the plan, or of the myopic fallback).
    headings : (U,) ndarray, rad
    trajectory : (H, U, 2) ndarray, m
        The whole planned horizon.
    heading_trajectory : (H, U) ndarray, rad
    success : bool
        IPOPT converged to a feasible point no worse than its start.
    status : str
        IPOPT's return status (or the reason the plan was rejected).
    solve_time : float, s
        Wall time of the whole planning call.
    solver_time : float, s
        Wall time inside IPOPT.
    iterations : int
    fallback : bool
        The executed step is the myopic step.
    warm_started : bool
    objective, initial_objective : float
        NLP objective (to maximise) at the solution and at the start point.
    keep_out_active : (U,) bool ndarray
        UAVs whose executed heading the keep-out safety rule changed.
    singular : (N,) bool ndarray
        Teams whose myopic information was singular (fallback steps only).
    """

    positions: np.ndarray
    headings: np.ndarray
    trajectory: np.ndarray
    heading_trajectory: np.ndarray
    success: bool
    status: str
    solve_time: float
    solver_time: float
    iterations: int
    fallback: bool
    warm_started: bool
    objective: float
    initial_objective: float
    keep_out_active: np.ndarray
    singular: np.ndarray


class RecedingHorizonPlanner:
    """Multi-step D-optimal planner for every team, solved by IPOPT and re-planned every step.

    Parameters
    ----------
    scenario : Scenario
    horizon : int
        Planned steps H (default 20).
    gradient : {"exact", "finite-difference"}
        Gradient of the myopic planner used for the initial rollout and the fallback.
    min_separation : float
        Hard minimum distance between any two UAVs at every planned step, m.
    hard_threats : bool
        Make every threat a hard keep-out circle of radius kappa (soft factors stay).
    warm_start : bool
        Start each solve from the previous solution shifted by one step (primal and duals).
    blocks : sequence of int, optional
        Steps per planning node, the first 1; default :func:`default_blocks` (``(1,) * H``
        plans every step).
    terminal_steps : float, optional
        Measurements counted at the final node for the mission beyond the horizon; default
        three times the planned span.
    ipopt_options : dict, optional
        Overrides of the IPOPT options (e.g. ``{"max_iter": 1}`` to inject failures,
        ``{"max_wall_time": 0.05}`` for a time-out).
    """

    def __init__(
        self,
        scenario,
        horizon: int = 20,
        *,
        gradient: str = "exact",
        min_separation: float = 100.0,
        hard_threats: bool = False,
        warm_start: bool = True,
        blocks=None,
        terminal_steps: float | None = None,
        ipopt_options: dict | None = None,
    ):
        self.layout = layout_of(scenario)
        self.myopic = MyopicPlanner(scenario, gradient=gradient)
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"horizon must be a whole number >= 1, got {horizon!r}")
        self.min_separation = as_float("min_separation", min_separation, positive=True)
        if ipopt_options is not None and not isinstance(ipopt_options, dict):
            raise TypeError(f"ipopt_options must be a dict, got {type(ipopt_options).__name__}")
        for name, flag in (("hard_threats", hard_threats), ("warm_start", warm_start)):
            if not isinstance(flag, (bool, np.bool_)):
                raise TypeError(f"{name} must be True or False, got {type(flag).__name__} {flag!r}")
        self.scenario = scenario
        self.horizon = int(horizon)
        if blocks is None:
            blocks = default_blocks(self.horizon)
        try:
            blocks = tuple(int(b) for b in blocks) if not isinstance(blocks, str) else blocks
        except (TypeError, ValueError) as exc:
            raise TypeError(f"blocks must be a sequence of {self.horizon} whole step counts, got {blocks!r}") from exc
        if isinstance(blocks, str) or len(blocks) != self.horizon or blocks[0] != 1 or any(b < 1 for b in blocks):
            raise ValueError(f"blocks must give {self.horizon} whole step counts >= 1, the first 1, got {blocks!r}")
        self.blocks = blocks
        self.span = int(sum(blocks))
        self._ends = np.cumsum(blocks) - 1  # step index (0-based) at which each node ends
        self.hard_threats = bool(hard_threats)
        self.warm_start = bool(warm_start)
        self.terminal_steps = 3.0 * self.span if terminal_steps is None else as_float("terminal_steps", terminal_steps, nonnegative=True)
        options = dict(DEFAULT_IPOPT)
        options.update(ipopt_options or {})
        self._ipopt_items = tuple(sorted(options.items()))
        self._previous = None  # ((team_sensors, constraints), x, lam_x, lam_g) of the last successful solve
        self._constraints = None  # (keep_uavs, sep_pairs) in force
        self.builds = 0

    def reset(self) -> None:
        """Forget the previous solution: the next call starts cold from the myopic rollout."""
        self._previous = None
        self._constraints = None

    def problem(self, team_sensors, constraints=None) -> _Problem:
        """The compiled NLP for one sensor pattern and constraint set (built on first use, then cached).

        ``constraints`` is ``(keep_uavs, sep_pairs)``: the UAVs whose keep-out and the pairs
        whose separation the NLP constrains (default: the set in force, else all).
        """
        if constraints is None:
            constraints = self._constraints or (tuple(range(self.layout.n_uavs)), _all_pairs(self.layout.n_uavs))
        info = _build.cache_info()
        problem = _build(tuple(team_sensors), self.layout.threat_centers.shape[0], self.blocks, self.hard_threats,
                         self._ipopt_items, *constraints)
        if _build.cache_info().misses > info.misses:
            self.builds += 1
        return problem

    def _constraint_set(self, P, S) -> tuple[tuple[int, ...], tuple[tuple[int, int], ...]]:
        """Keep-out and separation constraints the plan can possibly touch.

        Over the planned span a UAV moves at most ``span * v T``; a keep-out or a pair that
        is farther than that (twice that, for a pair) beyond its limit cannot become active.
        The set in force is kept while it covers what is needed (so it rarely changes and
        the solver is rarely rebuilt); otherwise it is recomputed with a 50 % reach margin.
        """
        lay = self.layout
        reach = self.span * lay.step_length
        radii = (lay.hard_radii + self.myopic.keep_out_margin)[lay.team_of_uav]
        to_centre = np.linalg.norm(P - S[lay.team_of_uav], axis=1) - radii
        gaps = np.linalg.norm(P[:, None] - P[None], axis=-1) - self.min_separation
        pairs = _all_pairs(lay.n_uavs)
        keep_needed = {j for j in range(lay.n_uavs) if to_centre[j] <= reach}
        sep_needed = {(a, b) for a, b in pairs if gaps[a, b] <= 2 * reach}
        if self._constraints is not None:
            keep, sep = self._constraints
            if keep_needed <= set(keep) and sep_needed <= set(sep):
                return self._constraints
        keep = tuple(j for j in range(lay.n_uavs) if to_centre[j] <= 1.5 * reach)
        sep = tuple((a, b) for a, b in pairs if gaps[a, b] <= 3.0 * reach)
        self._constraints = (keep, sep)
        return self._constraints

    def plan(self, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior=None) -> HorizonPlan:
        """Plan H steps for every UAV and return the first.

        Parameters are those of :meth:`MyopicPlanner.plan`; ``fim_prior`` (N, 2, 2) is the
        information gathered so far (zero if omitted).
        """
        args = check_plan_inputs(self.layout, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior)
        return self._plan(*args)

    def _parameters(self, P, headings, S, priors) -> np.ndarray:
        lay = self.layout
        # Normalise each team's information by its prior's scale (or one step's, with no
        # prior) so the lifted entries are O(1); log det only shifts by a constant.
        planned = np.array(
            [(self.span + self.terminal_steps) * np.trace(np.array(build_fim(self._team_sensors_now[i])(P[sl], S[i], lay.noise_vector))) for i, sl in enumerate(lay.slices)]
        )
        gathered = np.array([np.trace(prior) for prior in priors])
        scales = np.where(gathered > 0, gathered, np.maximum(planned, 1e-300))
        # The gradient of log det(prior + planned) shrinks like planned / (prior + planned)
        # as information accumulates; the range force and soft factors are weighted by the
        # same share, so they keep the balance they have in the paper's one-step objective.
        weights = planned / np.maximum(planned + gathered, 1e-300)
        prior_block = np.concatenate(list(priors), axis=1)
        parts = [
            P / KM,
            headings,
            S,
            prior_block,
            scales,
            weights,
            np.array([self.terminal_steps]),
            lay.noise_vector,
            lay.betas,
            lay.threat_centers / KM,
            lay.threat_kappas / KM,
            np.array([lay.clearance / KM]),
            (lay.hard_radii + self.myopic.keep_out_margin) / KM,
            np.array([self.min_separation / KM]),
            np.array([lay.step_length / KM]),
            np.array([lay.max_turn]),
        ]
        return np.concatenate([np.asarray(q, dtype=float).ravel(order="F") for q in parts])

    def _rollout(self, P, headings, S, team_sensors) -> np.ndarray:
        """Per-step headings (span, U) of the myopic planner flown over the horizon, estimates held."""
        N = self.layout.n_teams
        psi = np.zeros((self.span, P.shape[0]))
        zero = np.zeros((N, 2, 2))
        for k in range(self.span):
            step = self.myopic._plan(P, headings, S, team_sensors, zero)
            # Unwrapped, so that consecutive headings differ by the turn actually flown.
            headings = headings + wrap_angle(step.headings - headings)
            P = step.positions
            psi[k] = headings
        return psi

    def _nodes(self, P, headings, step_psi) -> tuple[np.ndarray, np.ndarray]:
        """Node headings (H, U) sampled from per-step headings and node positions (H, U, 2) by the NLP's arcs."""
        L = self.layout.step_length
        node_psi = step_psi[self._ends]
        pos = np.zeros(node_psi.shape + (2,))
        prev_p, prev_psi = np.asarray(P, dtype=float), np.asarray(headings, dtype=float)
        for k, m in enumerate(self.blocks):
            rate = (node_psi[k] - prev_psi) / m
            arc = prev_psi[None, :] + np.arange(1, m + 1)[:, None] * rate[None, :]
            prev_p = prev_p + L * np.stack([np.cos(arc).sum(0), np.sin(arc).sum(0)], axis=1)
            pos[k] = prev_p
            prev_psi = node_psi[k]
        return node_psi, pos

    def _steps_of(self, headings, node_psi) -> np.ndarray:
        """Per-step headings (span, U) of a node plan (constant turn rate within a node)."""
        out = np.zeros((self.span, node_psi.shape[1]))
        prev = np.asarray(headings, dtype=float)
        for k, m in enumerate(self.blocks):
            rate = (node_psi[k] - prev) / m
            start = self._ends[k] - m + 1
            out[start : self._ends[k] + 1] = prev[None, :] + np.arange(1, m + 1)[:, None] * rate[None, :]
            prev = node_psi[k]
        return out

    def _pack(self, problem: _Problem, psi: np.ndarray, pos: np.ndarray, p: np.ndarray) -> np.ndarray:
        steps = np.concatenate([psi[:, :, None], pos / KM], axis=2)  # (H, U, 3) -> psi, x, y per step
        x = np.concatenate([steps.transpose(0, 2, 1).reshape(-1), np.zeros(3 * problem.n_teams)])
        x[-3 * problem.n_teams :] = np.array(problem.information(x, p)).ravel()
        return x

    def _unpack(self, problem: _Problem, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        U, Hn = problem.n_uavs, problem.horizon
        steps = x[: 3 * U * Hn].reshape(Hn, 3, U)
        return steps[:, 0, :], np.stack([steps[:, 1, :], steps[:, 2, :]], axis=2) * KM

    def _bounds(self, problem: _Problem) -> tuple[np.ndarray, np.ndarray]:
        lbg, ubg = problem.lbg.copy(), problem.ubg.copy()
        per = problem.per_step_g
        for k, m in enumerate(self.blocks):
            lbg[k * per : k * per + problem.n_uavs] = -m * self.layout.max_turn
            ubg[k * per : k * per + problem.n_uavs] = m * self.layout.max_turn
        return lbg, ubg

    def _plan(self, P, headings, S, team_sensors, priors) -> HorizonPlan:
        t0 = time.perf_counter()
        lay = self.layout
        U, Hn = lay.n_uavs, self.horizon
        constraints = self._constraint_set(P, S)
        problem = self.problem(team_sensors, constraints)
        self._team_sensors_now = team_sensors
        p = self._parameters(P, headings, S, priors)
        lbg, ubg = self._bounds(problem)
        # The variables and constraints depend on the constraint set only, so a plan made under
        # another sensor allocation is still a valid warm start (its information multipliers
        # are recomputed below).
        warm = self.warm_start and self._previous is not None and self._previous[0][1] == constraints
        if warm:
            _, x_prev, lam_x_prev, lam_g_prev = self._previous
            prev_headings = self._previous_headings
            node_prev, _ = self._unpack(problem, x_prev)
            steps_prev = self._steps_of(prev_headings, node_prev)
            # Shift by one step; extend the last step by repeating its turn.
            turn = steps_prev[-1] - steps_prev[-2] if self.span > 1 else np.zeros(U)
            shifted = np.concatenate([steps_prev[1:], (steps_prev[-1] + turn)[None]])
            # Re-express the headings continuously from the current heading.
            shifted = headings + np.cumsum(wrap_angle(np.diff(np.concatenate([headings[None], shifted]), axis=0)), axis=0)
            psi0, pos0 = self._nodes(P, headings, shifted)
            x0 = self._pack(problem, psi0, pos0, p)
            lam_x0 = self._shift_steps(lam_x_prev, problem.per_step_x, Hn)
            lam_g0 = self._shift_steps(lam_g_prev, problem.per_step_g, Hn)
            # The lifted-information constraints' multipliers are the gradient of log det
            # with respect to the lifted entries: set them exactly (the normalisation moves
            # with the prior, so shifted ones can be far off).
            a, b, c = x0[-3 * lay.n_teams :].reshape(lay.n_teams, 3).T
            det = a * c - b * b
            lam_g0[-3 * lay.n_teams :] = np.stack([c / det, -2 * b / det, a / det], axis=1).ravel()
        else:
            psi0, pos0 = self._nodes(P, headings, self._rollout(P, headings, S, team_sensors))
            x0 = self._pack(problem, psi0, pos0, p)
            lam_x0 = np.zeros(problem.n_x)
            lam_g0 = np.zeros(problem.n_g)
        t1 = time.perf_counter()
        sol = problem.solver(x0=x0, p=p, lbg=lbg, ubg=ubg, lam_x0=lam_x0, lam_g0=lam_g0)
        solver_time = time.perf_counter() - t1
        stats = problem.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        iterations = int(stats.get("iter_count", 0))
        x = np.array(sol["x"]).ravel()
        objective = -float(sol["f"])
        feasible = _within(x, np.array(sol["g"]).ravel(), lbg, ubg)
        f0, g0 = problem.evaluate(x0, p)
        initial_objective = float(f0)
        start_feasible = _within(x0, np.array(g0).ravel(), lbg, ubg)
        accepted = bool(stats.get("success", False)) and feasible and np.isfinite(objective)
        if not accepted and not feasible and "nfeasib" not in status:
            status = f"{status} (infeasible point)"
        if accepted and start_feasible and np.isfinite(initial_objective) and objective < initial_objective:
            # An interior-point solution can end a hair below a start on the turn bounds:
            # keep the better point, so the plan is never worse than where it started.
            x, objective = x0, initial_objective
            status = f"{status} (start kept)"
        singular = np.zeros(lay.n_teams, dtype=bool)
        if accepted:
            self._previous = ((team_sensors, constraints), x, np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel())
            self._previous_headings = headings.copy()
            psi, trajectory = self._unpack(problem, x)
            heading_traj = wrap_angle(psi)
            # The NLP sees only H steps: the executed state must also leave a turn that keeps out for ever.
            new_p, new_h, constrained = keep_out_step(
                P, headings, psi[0], S[lay.team_of_uav], lay.hard_radii[lay.team_of_uav],
                step_length=lay.step_length, max_turn=lay.max_turn, margin=self.myopic.keep_out_margin, commit_band=0.0,
            )
            fallback = False
        else:
            self._previous = None
            log.info("horizon step fell back to the myopic step: %s", status)
            step = self.myopic._plan(P, headings, S, team_sensors, np.zeros_like(priors))
            new_p, new_h, constrained, singular = step.positions, step.headings, step.keep_out_active, step.singular
            trajectory = np.full((Hn, U, 2), np.nan)
            trajectory[0] = new_p
            heading_traj = np.full((Hn, U), np.nan)
            heading_traj[0] = new_h
            fallback = True
        return HorizonPlan(
            positions=new_p,
            headings=new_h,
            trajectory=trajectory,
            heading_trajectory=heading_traj,
            success=accepted,
            status=status,
            solve_time=time.perf_counter() - t0,
            solver_time=solver_time,
            iterations=iterations,
            fallback=fallback,
            warm_started=warm,
            objective=objective,
            initial_objective=initial_objective,
            keep_out_active=constrained,
            singular=singular,
        )


    def _shift_steps(self, v: np.ndarray, per_node: int, horizon: int) -> np.ndarray:
        """Shift a node-major vector (multipliers) by one step; the tail is kept.

        Single-step nodes move up by one node; a longer node moves by a fraction of itself
        only, so its multipliers stay where they are.
        """
        body, tail = v[: per_node * horizon], v[per_node * horizon :]
        nodes = body.reshape(horizon, per_node).copy()
        fine = next((k for k, m in enumerate(self.blocks) if m > 1), horizon)
        if fine > 1:
            nodes[: fine - 1] = nodes[1:fine]
        return np.concatenate([nodes.ravel(), tail])
