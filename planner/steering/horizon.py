"""Receding-horizon planner: the NLP of :mod:`planner.steering.horizon_nlp` re-solved every step.

Each call plans ``H`` nodes for every UAV (:mod:`planner.steering.horizon_nlp`), warm-started
from the previous solution shifted by one step (primal and duals); the first call, and any
after a failure, starts from the myopic rollout. Only the first step is executed. If IPOPT
fails, returns an infeasible point, or a point worse than its start, the step falls back to
the myopic step and says so.

What the objective's terms stand for: the information gathered so far, plus every planned
measurement with the allocation in force, plus ``M`` (``terminal_steps``, default three
spans) measurements at the final node that stand for the mission after the horizon; then
the range force of eq. (8) and the soft factors of eq. (19), averaged over the planned
steps and weighted by ``w``, the planned share of the information (so that, as
information accumulates, they keep the weight relative to log det that they have in the
paper's one-step objective).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np

from models._checks import as_float
from models.fim import build_fim

from ..scenario.layout import check_plan_inputs, layout_of
from .horizon_nlp import (
    DEFAULT_IPOPT,
    KM,
    _all_pairs,
    _build,
    _Problem,
    _within,
    default_blocks,
    node_states,
    pack,
    shift_steps,
    step_headings,
    turn_bounds,
    unpack,
)
from .kinematics import keep_out_step, wrap_angle
from .myopic import MyopicPlanner

__all__ = ["DEFAULT_IPOPT", "HorizonPlan", "RecedingHorizonPlanner", "default_blocks"]

log = logging.getLogger(__name__)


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
    safety_changed, unsafe : (U,) bool ndarray
        From :meth:`RecedingHorizonPlanner.plan`: UAVs whose heading the safety layer
        replaced (fallback steps), and UAVs it found no admissible heading for.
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
    safety_changed: np.ndarray | None = None
    unsafe: np.ndarray | None = None


class RecedingHorizonPlanner:
    """Multi-step D-optimal planner for every team, solved by IPOPT and re-planned every step.

    Parameters
    ----------
    scenario : Scenario
    horizon : int
        Planned steps H (default 20).
    gradient : {"exact", "finite-difference"}
        Gradient of the myopic planner used for the initial rollout and the fallback.
    min_separation : float, optional
        Hard minimum distance between any two UAVs at every planned node, m; default the
        scenario's (``0``: no separation constraint).
    hard_threats : bool
        Also make every threat a hard keep-out circle of radius kappa (soft factors stay).
        Threats with a ``hard_radius`` are hard circles of that radius in any case.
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
        min_separation: float | None = None,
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
        self.min_separation = scenario.min_separation if min_separation is None else as_float("min_separation", min_separation, nonnegative=True)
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

    def _hard_radii(self) -> np.ndarray:
        """(T,) m: each threat's hard circle in the NLP (kappa with ``hard_threats``), plus one step for the chords."""
        radii = np.array([t.hard_radius or 0.0 for t in self.scenario.threats], dtype=float)
        if self.hard_threats:
            radii = np.maximum(radii, self.layout.threat_kappas)
        return np.where(radii > 0, radii + self.layout.step_length, 0.0)

    def _hard_circles(self) -> tuple[int, ...]:
        return tuple(int(l) for l in np.flatnonzero(self._hard_radii() > 0))

    def discard_plan(self) -> None:
        """The last plan was not flown (its first step failed certification): do not warm-start from it."""
        self._previous = None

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
        problem = _build(tuple(team_sensors), self.layout.threat_centers.shape[0], self.blocks, self._hard_circles(),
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
        sep_needed = {(a, b) for a, b in pairs if gaps[a, b] <= 2 * reach} if self.min_separation > 0 else set()
        if self._constraints is not None:
            keep, sep = self._constraints
            if keep_needed <= set(keep) and sep_needed <= set(sep):
                return self._constraints
        keep = tuple(j for j in range(lay.n_uavs) if to_centre[j] <= 1.5 * reach)
        sep = tuple((a, b) for a, b in pairs if gaps[a, b] <= 3.0 * reach) if self.min_separation > 0 else ()
        self._constraints = (keep, sep)
        return self._constraints

    def plan(self, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior=None) -> HorizonPlan:
        """Plan H steps for every UAV and return the first, certified by the safety layer.

        Parameters are those of :meth:`MyopicPlanner.plan`; ``fim_prior`` (N, 2, 2) is the
        information gathered so far (zero if omitted). A first step that the safety layer
        (:mod:`planner.steering.safety`) does not certify falls back to the certified myopic
        step, and the plan says so (``fallback``, ``status``).
        """
        args = check_plan_inputs(self.layout, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior)
        t0 = time.perf_counter()
        plan = self._plan(*args)
        return replace(self.certified(plan, *args), solve_time=time.perf_counter() - t0)

    def certified(self, plan: HorizonPlan, P, headings, S, team_sensors, priors, active=None, gps_sigma=None) -> HorizonPlan:
        """``plan`` if the safety layer certifies its first step; else the certified myopic step."""
        safety = self.myopic.safety
        U = plan.positions.shape[0]
        if not safety.enforcing:  # paper mode: nothing beyond the keep-out to certify; flags only
            safe = safety.certify(P, headings, plan.headings, S, active=active, proposed_positions=plan.positions)
            return replace(plan, safety_changed=safe.changed, unsafe=safe.unsafe)
        if not plan.fallback and safety.admissible(P, headings, plan.headings, S, active=active, gps_sigma=gps_sigma, proposed_positions=plan.positions):
            return replace(plan, safety_changed=np.zeros(U, dtype=bool), unsafe=np.zeros(U, dtype=bool))
        status = plan.status
        if not plan.fallback:
            log.info("horizon step failed certification; the certified myopic step instead")
            self.discard_plan()
            step = self.myopic._plan(P, headings, S, team_sensors, np.zeros_like(priors))
            status = f"{status} (failed certification: myopic step)"
            plan = replace(plan, positions=step.positions, headings=step.headings, keep_out_active=step.keep_out_active,
                           singular=step.singular, fallback=True, success=False)
        safe = safety.certify(P, headings, plan.headings, S, active=active, gps_sigma=gps_sigma, proposed_positions=plan.positions)
        trajectory = np.full_like(plan.trajectory, np.nan)
        trajectory[0] = safe.positions
        heading_traj = np.full_like(plan.heading_trajectory, np.nan)
        heading_traj[0] = safe.headings
        return replace(plan, positions=safe.positions, headings=safe.headings, trajectory=trajectory, heading_trajectory=heading_traj,
                       status=status, safety_changed=safe.changed, unsafe=safe.unsafe)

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
            self._hard_radii() / KM,
            np.array([lay.clearance / KM]),
            (lay.hard_radii + self.myopic.keep_out_margin) / KM,
            np.array([max(self.min_separation, 1e-3) / KM]),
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

    def _start_point(self, problem: _Problem, P, headings, S, team_sensors, p, constraints):
        """``(x0, lam_x0, lam_g0, warm)``: the shifted previous solution, or the myopic rollout."""
        lay = self.layout
        U = lay.n_uavs
        # The variables and constraints depend on the constraint set only, so a plan made under
        # another sensor allocation is still a valid warm start (its information multipliers
        # are recomputed below).
        warm = self.warm_start and self._previous is not None and self._previous[0][1] == constraints
        if not warm:
            psi0, pos0 = node_states(self.blocks, lay.step_length, P, headings, self._rollout(P, headings, S, team_sensors))
            return pack(problem, psi0, pos0, p), np.zeros(problem.n_x), np.zeros(problem.n_g), False
        _, x_prev, lam_x_prev, lam_g_prev = self._previous
        node_prev, _ = unpack(problem, x_prev)
        steps_prev = step_headings(self.blocks, self._previous_headings, node_prev)
        # Shift by one step; extend the last step by repeating its turn.
        turn = steps_prev[-1] - steps_prev[-2] if self.span > 1 else np.zeros(U)
        shifted = np.concatenate([steps_prev[1:], (steps_prev[-1] + turn)[None]])
        # Re-express the headings continuously from the current heading.
        shifted = headings + np.cumsum(wrap_angle(np.diff(np.concatenate([headings[None], shifted]), axis=0)), axis=0)
        psi0, pos0 = node_states(self.blocks, lay.step_length, P, headings, shifted)
        x0 = pack(problem, psi0, pos0, p)
        lam_x0 = shift_steps(lam_x_prev, problem.per_step_x, self.blocks)
        lam_g0 = shift_steps(lam_g_prev, problem.per_step_g, self.blocks)
        # The lifted-information constraints' multipliers are the gradient of log det
        # with respect to the lifted entries: set them exactly (the normalisation moves
        # with the prior, so shifted ones can be far off).
        a, b, c = x0[-3 * lay.n_teams :].reshape(lay.n_teams, 3).T
        det = a * c - b * b
        lam_g0[-3 * lay.n_teams :] = np.stack([c / det, -2 * b / det, a / det], axis=1).ravel()
        return x0, lam_x0, lam_g0, True

    def _solve(self, problem: _Problem, x0, lam_x0, lam_g0, p, lbg, ubg) -> dict:
        """One IPOPT solve and the checks of its point: accepted, or why not."""
        t1 = time.perf_counter()
        sol = problem.solver(x0=x0, p=p, lbg=lbg, ubg=ubg, lam_x0=lam_x0, lam_g0=lam_g0)
        solver_time = time.perf_counter() - t1
        stats = problem.solver.stats()
        status = str(stats.get("return_status", "unknown"))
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
        return dict(
            x=x, lam_x=np.array(sol["lam_x"]).ravel(), lam_g=np.array(sol["lam_g"]).ravel(), status=status,
            iterations=int(stats.get("iter_count", 0)), solver_time=solver_time, objective=objective,
            initial_objective=initial_objective, accepted=accepted,
        )

    def _plan(self, P, headings, S, team_sensors, priors) -> HorizonPlan:
        t0 = time.perf_counter()
        lay = self.layout
        U, Hn = lay.n_uavs, self.horizon
        constraints = self._constraint_set(P, S)
        problem = self.problem(team_sensors, constraints)
        self._team_sensors_now = team_sensors
        p = self._parameters(P, headings, S, priors)
        lbg, ubg = turn_bounds(problem, self.blocks, lay.max_turn)
        x0, lam_x0, lam_g0, warm = self._start_point(problem, P, headings, S, team_sensors, p, constraints)
        out = self._solve(problem, x0, lam_x0, lam_g0, p, lbg, ubg)
        singular = np.zeros(lay.n_teams, dtype=bool)
        if out["accepted"]:
            self._previous = ((team_sensors, constraints), out["x"], out["lam_x"], out["lam_g"])
            self._previous_headings = headings.copy()
            psi, trajectory = unpack(problem, out["x"])
            heading_traj = wrap_angle(psi)
            # The NLP sees only H steps: the executed state must also leave a turn that keeps out for ever.
            new_p, new_h, constrained = keep_out_step(
                P, headings, psi[0], S[lay.team_of_uav], lay.hard_radii[lay.team_of_uav],
                step_length=lay.step_length, max_turn=lay.max_turn, margin=self.myopic.keep_out_margin, commit_band=0.0,
            )
        else:
            self._previous = None
            log.info("horizon step fell back to the myopic step: %s", out["status"])
            step = self.myopic._plan(P, headings, S, team_sensors, np.zeros_like(priors))
            new_p, new_h, constrained, singular = step.positions, step.headings, step.keep_out_active, step.singular
            trajectory = np.full((Hn, U, 2), np.nan)
            trajectory[0] = new_p
            heading_traj = np.full((Hn, U), np.nan)
            heading_traj[0] = new_h
        return HorizonPlan(
            positions=new_p,
            headings=new_h,
            trajectory=trajectory,
            heading_trajectory=heading_traj,
            success=out["accepted"],
            status=out["status"],
            solve_time=time.perf_counter() - t0,
            solver_time=out["solver_time"],
            iterations=out["iterations"],
            fallback=not out["accepted"],
            warm_started=warm,
            objective=out["objective"],
            initial_objective=out["initial_objective"],
            keep_out_active=constrained,
            singular=singular,
        )
