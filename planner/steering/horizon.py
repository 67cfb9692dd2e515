"""Receding-horizon planner: a multi-step NLP re-solved every step, its first step flown.

Each call plans ``H`` nodes for every UAV, warm-started from the previous solution shifted
by one step; the first call, and any after a failure, starts from the myopic rollout. The
NLP is solved in one of two forms (:mod:`planner.steering.horizon_forms`):

* ``solver="fatrop"`` (default): the stage-wise NLP of :mod:`planner.steering.stagewise_nlp`,
  solved by fatrop's Riccati recursion, optionally with its callbacks compiled (``jit``);
  its cold starts go to IPOPT on the lifted NLP first (``cold_start``);
* ``solver="ipopt"``: the lifted multiple-shooting NLP of :mod:`planner.steering.horizon_nlp`,
  solved by IPOPT with primal and dual warm starts.

Both carry every hard constraint of the scenario at every node: turn rate and speed (the
dynamics), the keep-out circles, the separation, hard threat circles, no-fly zones and the
operating area (:mod:`planner.steering.nlp_geometry`), and at the first node the escape
circles the safety layer certifies, so that a converged plan's first step is certifiable.
Only the first step is executed; if the solver fails, returns an infeasible point or a
point worse than its start, or the safety layer does not certify the step, the step falls
back to the certified myopic step and says so.

What the objective's terms stand for: the information gathered so far, plus every planned
measurement with the allocation in force, plus ``M`` measurements at the final node that stand
for the mission after the horizon (``terminal="fixed"``: ``terminal_steps``, default 4.5
spans, :data:`~planner.steering.horizon_settings.TERMINAL_SPANS`; ``terminal="time_left"``: ``max(steps_left - span, 0)``, what the rest of the mission
will gather there, :meth:`RecedingHorizonPlanner.terminal_count`); then the range force of
eq. (8) and the soft factors of eq. (19), averaged over the planned steps and weighted by
``w``, the planned share of the information (so that they keep the weight relative to log
det that they have in the paper's one-step objective).

Adaptive effort (``circle_horizon``): a shorter horizon on the circles; far-out teams may fly a coarse plan first (``guide``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, replace

import numpy as np

from ..scenario.layout import check_plan_inputs, layout_of
from .horizon_certify import certified, first_node_only, myopic_step
from .horizon_compile import compile_callbacks
from .horizon_constraints import adaptive_constraints, all_constraints, escape_pairs
from .horizon_forms import NOTHING_TO_RELAX, LiftedForm, StagewiseForm, certified_start, from_escape, myopic_rollout, planned_masks
from .horizon_nlp import DEFAULT_IPOPT, _build, default_blocks, pack
from .horizon_parameters import HorizonParameters
from .horizon_settings import TERMINALS, horizon_settings, terminal_count
from .guide import MissionGuide
from .horizon_split import TeamSplit
from .kinematics import keep_out_step, wrap_angle
from .myopic import MyopicPlanner
from .nlp_geometry import geometry_of
from .nlp_parameters import MASKED
from .stagewise_nlp import SOLVERS, build_stagewise
from .watchdog import SolveWatchdog

__all__ = ["DEFAULT_IPOPT", "SOLVERS", "TERMINALS", "HorizonPlan", "RecedingHorizonPlanner", "default_blocks"]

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
        The planned nodes (NaN beyond the first on a fallback step).
    heading_trajectory : (H, U) ndarray, rad
    success : bool
        The solver's point was accepted (converged, or stopped early at a feasible point no
        worse than its start).
    status : str
        The solver's return status (or the reason the plan was rejected).
    solve_time : float, s
        Wall time of the whole planning call.
    solver_time : float, s
        Wall time inside the solver.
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
    solver : str
        ``"fatrop"`` or ``"ipopt"``.
    jit : bool
        The NLP's callbacks were compiled code.
    nodes : int
        Planned nodes of this call (``horizon``, or ``circle_horizon`` while circling).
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
    solver: str = "fatrop"
    jit: bool = False
    nodes: int = 0


class RecedingHorizonPlanner:
    """Multi-step D-optimal planner for every team, re-planned every step.

    Parameters
    ----------
    scenario : Scenario
    horizon : int
        Planned nodes H (default 20).
    solver : {"fatrop", "ipopt"}
        fatrop on the stage-wise NLP (default), or IPOPT on the lifted NLP.
    solver_options : dict, optional
        Overrides of the chosen solver's options (fatrop:
        :data:`~planner.steering.stagewise_nlp.STAGEWISE_FATROP`; IPOPT:
        :data:`DEFAULT_IPOPT`), e.g. ``{"max_iter": 1}`` to inject failures.
    jit : {"auto", True, False}
        fatrop only: the callbacks compiled by the C compiler, cached on disk
        (:mod:`planner.steering.jit`). ``"auto"`` (default): where cached, else the virtual
        machine while they compile in the background (the same numbers); ``True``: compile
        first and wait (or :meth:`compile`); ``False``, or ``UAVPLAN_JIT=off``: never.
    gradient : {"exact", "finite-difference"}
        Gradient of the myopic planner used for the initial rollout and the fallback.
    min_separation : float, optional
        Hard minimum distance between any two UAVs at every planned node, m; default the
        scenario's (``0``: no separation constraint).
    hard_threats : bool
        Also make every threat a hard keep-out circle of radius kappa (soft factors stay).
        Threats with a ``hard_radius`` are hard circles of that radius in any case.
    warm_start : bool
        Start each solve from the previous solution shifted by one step.
    blocks : sequence of int, optional
        Steps per planning node, the first 1; default :func:`default_blocks` (``(1,) * H``
        plans every step).
    terminal_steps : float, optional
        Measurements counted at the final node for the mission beyond the horizon; default
        4.5 times the planned span (360 at H = 20; :data:`~planner.steering.horizon_settings.TERMINAL_SPANS`). ``terminal="fixed"`` only.
    terminal : {"fixed", "time_left"}
        What the final node's measurements count: ``"fixed"``, ``terminal_steps``; or
        ``"time_left"``, the steps the mission has left after the horizon (``plan`` then needs
        ``steps_left``, which the closed loop passes). Only the value of the NLP's terminal
        parameter differs: both NLP forms take it as it is.
    ipopt_options : dict, optional
        Overrides of IPOPT's options (:data:`DEFAULT_IPOPT`): of the solver with
        ``solver="ipopt"`` (as ``solver_options``), of the rescue with fatrop.
    circle_horizon : int, optional
        Adaptive effort: plan ``circle_horizon`` nodes (:func:`default_blocks`) instead of
        ``horizon`` while every UAV is within ``circle_distance`` (m) of its keep-out circle.
    circle_distance : float, m
    constraint_set : {"all", "adaptive"}, optional
        ``"all"``: every keep-out and pair at every node, one NLP structure for the run (one
        JIT compilation); ``"adaptive"``: only those the plan can reach (rebuilt when that
        changes). Default ``"all"`` for fatrop, ``"adaptive"`` for IPOPT.
    rescue : bool
        fatrop only: a failed solve retried from the same start by fatrop on the bounds
        relaxed to the start (the smooth geometry rows it violates kept no worse; status
        ``"...; relaxed: ..."``), then by IPOPT on the lifted NLP, then the start itself where
        it meets the relaxed bounds (fatrop has no feasibility restoration). Not the retry of
        a failed cold start from the safety layer's escape (``"...; escape: ..."``,
        :func:`~planner.steering.horizon_forms.from_escape`), which runs either way.
    cold_start : {"ipopt", "fatrop"}
        fatrop only: the solver of a cold start (the first plan, and every plan after a
        fallback, a ``reset`` or a change of constraint set). ``"ipopt"`` (default): IPOPT on
        the lifted NLP, within its wall-time limit, from the myopic rollout; where it accepts
        no plan, fatrop then solves from the same start (and the rescue skips IPOPT). Warm
        starts go to fatrop either way. A cold fatrop solve far from its solution can stay in
        fatrop's inertia correction without end (fatrop 1.1.8; README, "When things go
        wrong"); IPOPT bounds its time and has a feasibility restoration.
    proximal : float, optional
        fatrop only: a fatrop solve minimises ``proximal / 2 * |u - u_start|^2`` besides the
        objective (``u``: the node turns, rad; ``u_start``: its start's), which bounds its
        steps along the NLP's nearly flat directions (default
        :data:`~planner.steering.horizon_settings.DEFAULT_PROXIMAL`; 0: none); not in the
        rescue's relaxed retry. Plans report the objective without it.
    split_teams : bool
        Plan each team with its own NLP while no separation row can couple two teams (every
        pair of UAVs of different teams more than ``SPLIT_FROM`` = 2.6 planned reaches apart
        beyond ``min_separation``; together again within ``JOIN_WITHIN`` = 2.2): the same plans to the solvers'
        tolerance at a fraction of the cost (:mod:`~planner.steering.horizon_split`). A
        split plan's iterations and solver times add up over the teams, its status is
        theirs (named where they differ), and it falls back where any team's does.
        ``False``: one NLP for every team always.
    terminal_allocation : {"final", "nodes", "current"}
        The kinds of a dynamic team's planned measurements, parameters of the NLP (its kinds are
        :data:`~planner.steering.nlp_parameters.MASKED` in the structure, so a new allocation
        builds nothing): ``"final"`` (default), the terminal ones (those the final node stands
        for beyond its own) of eq. (21)'s allocation at the previous plan's final node, where
        they would be made, every node's own of the step's allocation; ``"nodes"``, every
        node's too of eq. (21) at the previous plan's node nearest in time; ``"current"``, the
        step's allocation everywhere (:func:`~planner.steering.horizon_forms.planned_masks`).
        The planned allocations avoid the kinds in :attr:`sensors_out` (UAV -> the kinds it
        cannot report, None: all; the closed loop sets it from its sensor-dropout events).
        Fixed teams are the same either way.
    criterion : {"sum", "steps"}
        The NLP's information term: ``"sum"`` (default), ``log det`` of all the information
        the plan gathers (the nodes' and the terminal measurements together) with the prior;
        ``"steps"``, the paper's instantaneous criterion (eq. 10) over the horizon: the mean
        over the planned steps (terminal ones included) of each step's own ``log det``, without
        the prior; ``information = "instantaneous"`` only.
    solve_timeout : float, optional
        fatrop only: s, the longest a fatrop solve may take, each run in a child process
        (:mod:`planner.steering.watchdog`; status ``"Timeout (watchdog) after T s"``, then the
        rescue). Default None: in-process, no limit (README, "Known defect").
    guide : bool
        Fly each fixed team by the mission guide while it is far out (:mod:`~planner.steering.guide`).
    """

    def __init__(
        self,
        scenario,
        horizon: int = 20,
        *,
        solver: str = "fatrop",
        solver_options: dict | None = None,
        jit: bool | str = "auto",
        gradient: str = "exact",
        min_separation: float | None = None,
        hard_threats: bool = False,
        warm_start: bool = True,
        blocks=None,
        terminal_steps: float | None = None,
        terminal: str = "fixed",
        ipopt_options: dict | None = None,
        circle_horizon: int | None = None,
        circle_distance: float = 3000.0,
        constraint_set: str | None = None,
        rescue: bool = True,
        cold_start: str = "ipopt",
        proximal: float | None = None,
        split_teams: bool = True,
        terminal_allocation: str = "final",
        criterion: str = "sum",
        solve_timeout: float | None = None,
        guide: bool = False,
    ):
        self.layout = layout_of(scenario)
        self.myopic = MyopicPlanner(scenario, gradient=gradient)
        settings = horizon_settings(
            scenario, horizon, solver=solver, solver_options=solver_options, jit=jit, gradient=gradient, min_separation=min_separation,
            hard_threats=hard_threats, warm_start=warm_start, blocks=blocks, terminal_steps=terminal_steps, terminal=terminal,
            ipopt_options=ipopt_options, circle_horizon=circle_horizon, circle_distance=circle_distance, constraint_set=constraint_set,
            rescue=rescue, cold_start=cold_start, proximal=proximal, split_teams=split_teams, terminal_allocation=terminal_allocation,
            criterion=criterion, solve_timeout=solve_timeout, guide=guide,
        )
        self.scenario = scenario
        self._settings = settings.arguments
        self.horizon, self.solver, self.jit, self.constraint_set = settings.horizon, settings.solver, settings.jit, settings.constraint_set
        self.min_separation, self.hard_threats, self.warm_start = settings.min_separation, settings.hard_threats, settings.warm_start
        self.circle_horizon, self.circle_distance = settings.circle_horizon, settings.circle_distance
        self.terminal, self.terminal_steps, self._fixed_terminal = settings.terminal, settings.terminal_steps, settings.fixed_terminal
        self._full = self._config(settings.blocks)
        self._reduced = None if settings.circle_blocks is None else self._config(settings.circle_blocks)
        self._use(self._full)
        self._steps_left = None  # of the call in progress (terminal="time_left")
        self.geometry = geometry_of(scenario, hard_threats=self.hard_threats)
        counts = self.geometry.counts()
        self.geometry_counts = tuple(sorted(counts.items()))
        self._geometry_p = self.geometry.parameters(**counts)
        self._vector = HorizonParameters(self.layout, self.myopic, self._geometry_p)
        options = dict(DEFAULT_IPOPT)
        options.update(ipopt_options or {})
        if solver == "ipopt":
            options.update(solver_options or {})
            self._form = LiftedForm(self)
        else:
            self._form = StagewiseForm(self, solver_options, self.jit)
        # IPOPT on the lifted NLP: fatrop's rescue, and its cold starts (cold_start="ipopt").
        self.cold_start, self.proximal = settings.cold_start, settings.proximal
        self._lifted = LiftedForm(self) if solver == "fatrop" and (rescue or self.cold_start == "ipopt") else None
        self.rescue = solver == "fatrop" and bool(rescue)
        self._ipopt_items = tuple(sorted(options.items()))
        self._previous = None  # ((team_sensors, constraints), x, lam_x, lam_g) of the last accepted solve
        self._previous_problem = self._previous_blocks = self._previous_headings = self._form_of_previous = None
        self._constraints = None  # (keep_uavs, sep_pairs) in force
        self._team_sensors_now = self._masks_now = None
        self.terminal_allocation, self.criterion = settings.terminal_allocation, settings.criterion
        # fatrop in a child process with a time limit (solve_timeout); one per planner, its teams' planners their own.
        self.watchdog = None if settings.solve_timeout is None else SolveWatchdog(settings.solve_timeout)
        self._planned_nodes = None  # (blocks, (H, U, 2) nodes) of the last accepted plan (planned_masks)
        # UAV -> the kinds it cannot report (None: all), which the planned allocations avoid;
        # the closed loop sets it from its sensor-dropout events before every call.
        self.sensors_out: dict = {}
        self.builds = 0
        self.jit_used = False  # the last solve ran compiled callbacks
        self.split_teams = settings.split_teams
        self._split = TeamSplit(self) if self.split_teams and self.layout.n_teams > 1 else None
        self.guide, self._guide = settings.guide, (MissionGuide(self, HorizonPlan) if settings.guide else None)

    def for_scenario(self, scenario) -> "RecedingHorizonPlanner":
        """A planner of the same settings for another scenario (the closed loop's re-plans after a UAV is lost)."""
        return type(self)(scenario, **self._settings)

    # ------------------------------------------------------------------ configuration

    @staticmethod
    def _config(blocks) -> tuple:
        blocks = tuple(blocks)
        return blocks, len(blocks), np.cumsum(blocks) - 1, int(sum(blocks))

    def _use(self, config) -> None:
        # The nodes in use (``horizon`` stays the configured number); _ends: the step index
        # (0-based) at which each node ends.
        self.blocks, self._nodes, self._ends, self.span = config

    def circling(self, P, S) -> bool:
        """Every UAV is within ``circle_distance`` of its team's keep-out circle."""
        lay = self.layout
        radii = (lay.hard_radii + self.myopic.keep_out_margin)[lay.team_of_uav]
        gap = np.linalg.norm(P - S[lay.team_of_uav], axis=1) - radii
        return bool(np.all(gap <= self.circle_distance))

    def compile(self, progress=None) -> list:
        """Compile now the callbacks of every NLP this planner starts with (:func:`~planner.steering.horizon_compile.compile_callbacks`)."""
        return compile_callbacks(self, progress)

    def team_planners(self) -> list:
        """The per-team planners of ``split_teams`` (built now where they were not); ``[]`` where the planner never splits."""
        if self._split is None:
            return []
        return [self._split.team_planner(i) for i in range(self.layout.n_teams)]

    @property
    def reach(self) -> float:
        """The farthest a UAV flies over the full horizon (``span * v T`` of ``horizon`` nodes), m."""
        return self._full[3] * self.layout.step_length

    @property
    def planned_apart(self) -> bool:
        """The last call planned each team with its own NLP (``split_teams``)."""
        return self._split is not None and self._split.active

    def discard_plan(self, teams=None) -> None:
        """The last plan was not flown (its first step failed certification): do not warm-start from it.

        ``teams``: where the last plan was made team by team (:attr:`planned_apart`), only
        these teams' plans (indices) were not flown; default every team's.
        """
        self._previous = self._planned_nodes = None
        if self._split is not None:
            self._split.discard_plans(teams)

    def reset(self) -> None:
        """Forget the previous solution: the next call starts cold from the myopic rollout."""
        self._previous = self._planned_nodes = None
        self._constraints = None
        self._use(self._full)
        if self._split is not None:
            self._split.reset()
        if self._guide is not None:
            self._guide.reset()

    def problem(self, team_sensors, constraints=None):
        """The compiled NLP for one sensor pattern and constraint set (built on first use, then cached).

        ``constraints`` is ``(keep_uavs, sep_pairs, escape_pairs)``: the UAVs whose keep-out
        and the pairs whose separation the NLP constrains, and the pairs whose escape circles
        it keeps apart at node 1 (default: the set in force, else all). A dynamic team's kinds
        are the NLP's parameters (:meth:`structure_sensors`), so its allocation can change
        without a new NLP. The result is a :class:`~planner.steering.stagewise_nlp.StagewiseNLP` (fatrop) or the
        lifted NLP (IPOPT).
        """
        if constraints is None:
            constraints = self._constraints or all_constraints(self)
        if len(constraints) == 2:
            constraints = (*constraints, escape_pairs(self, constraints[1]))
        builder = build_stagewise if self.solver == "fatrop" else _build
        info = builder.cache_info()
        problem = self._form.problem(self.structure_sensors(team_sensors), constraints)
        if builder.cache_info().misses > info.misses:
            self.builds += 1
        return problem

    def structure_sensors(self, team_sensors) -> tuple:
        """Each team's kinds as the NLP's structure: a dynamic team's all :data:`~planner.steering.nlp_parameters.MASKED`."""
        return tuple((MASKED,) * len(kinds) if team.is_dynamic else tuple(kinds) for team, kinds in zip(self.scenario.teams, team_sensors))

    def _constraint_set(self, P, S) -> tuple:
        """Keep-out and separation constraints of the NLP.

        ``"all"``: every UAV and pair. ``"adaptive"``: those the plan can possibly touch
        (:func:`~planner.steering.horizon_constraints.adaptive_constraints`).
        """
        self._constraints = all_constraints(self) if self.constraint_set == "all" else adaptive_constraints(self, P, S)
        return self._constraints

    # ------------------------------------------------------------------ planning

    def terminal_count(self, steps_left=None) -> float:
        """Measurements the NLP counts at the final node (its terminal parameter ``M``).

        ``terminal="fixed"``: ``terminal_steps`` (default 4.5 spans of the nodes in use).
        ``terminal="time_left"``: ``max(steps_left - span, 0)``, the measurements the mission
        takes after the planned span (``steps_left``: those it has left from the current
        state, ``steps - k`` at index ``k`` of a run of ``steps``).
        """
        return terminal_count(self.terminal, self.terminal_steps if self._fixed_terminal else None, self.span, steps_left)

    def plan(self, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior=None, steps_left=None) -> HorizonPlan:
        """Plan H steps for every UAV and return the first, certified by the safety layer.

        Parameters are those of :meth:`MyopicPlanner.plan`; ``fim_prior`` (N, 2, 2) is the
        information gathered so far (zero if omitted); ``steps_left``, the steps the mission
        has left (needed with ``terminal="time_left"``, ignored otherwise). A first step that
        the safety layer (:mod:`planner.steering.safety`) does not certify falls back to the
        certified myopic step, and the plan says so (``fallback``, ``status``).
        """
        args = check_plan_inputs(self.layout, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior)
        self.terminal_count(steps_left)  # a missing or bad steps_left fails before any work
        t0 = time.perf_counter()
        plan = self._plan(*args, steps_left=steps_left)
        return replace(self.certified(plan, *args), solve_time=time.perf_counter() - t0)

    def certified(self, plan: HorizonPlan, P, headings, S, team_sensors, priors, active=None, gps_sigma=None) -> HorizonPlan:
        """``plan`` if the safety layer certifies its first step; else the certified myopic step."""
        return certified(self, plan, P, headings, S, team_sensors, priors, active=active, gps_sigma=gps_sigma)

    def _parameters(self, P, headings, S, priors, sides=None, steps_left=None) -> np.ndarray:
        """The NLP's parameter vector (same for both forms): state, information, weights, limits, geometry, sides.

        ``sides`` (U,) ``+1`` / ``-1``: the loiter side of each UAV's escape circle at node 1
        (default: the sides the current state is committed to). ``steps_left``: see
        :meth:`terminal_count` (default: that of the call in progress).
        """
        if sides is None:
            sides = self.myopic.safety.escape_sides(P, headings, S)
        return self._with_sides(*self._parameter_base(P, headings, S, priors, steps_left), sides)

    def _parameter_base(self, P, headings, S, priors, steps_left=None) -> tuple[np.ndarray, np.ndarray]:
        """The parameter vector with the escape radii and sides left zero, and the loiter clearances ``now`` they take.

        Everything but the last ``2 U`` entries (:meth:`_with_sides` fills them in): the start
        of a solve (the rollout, the lifted information) does not depend on them, so a call
        builds this once and the sides are chosen after the start is known
        (:class:`~planner.steering.horizon_parameters.HorizonParameters`).
        """
        terminal = self.terminal_count(self._steps_left if steps_left is None else steps_left)
        masks = self._masks_now
        if masks is None or masks.shape[1] != 3 * (len(self.blocks) + 1):  # no call in progress: the step's kinds everywhere
            masks = planned_masks(self, self._team_sensors_now, S, priors, previous=False)
        return self._vector.base(P, headings, S, priors, self._team_sensors_now, self.span, terminal, self.min_separation, masks)

    def _with_sides(self, base, now, sides) -> np.ndarray:
        """``base`` (from :meth:`_parameter_base`) with the escape radii of ``sides`` and the sides themselves."""
        return self._vector.with_sides(base, now, sides)

    def _rollout(self, P, headings, S, team_sensors) -> np.ndarray:
        """Per-step headings (span, U) of the myopic planner flown over the horizon (:func:`~planner.steering.horizon_forms.myopic_rollout`)."""
        return myopic_rollout(self, P, headings, S, team_sensors)

    def _plan(self, P, headings, S, team_sensors, priors, steps_left=None) -> HorizonPlan:
        t0 = time.perf_counter()
        if self._guide is not None and self._guide.active and self._guide.update(P, S):
            return replace(self._guide.plan(P, headings, S, team_sensors, priors, steps_left), solve_time=time.perf_counter() - t0)
        if self._split is not None and self._split.applies(P):
            plan = self._split.plan(P, headings, S, team_sensors, priors, steps_left=steps_left)
            return replace(plan, solve_time=time.perf_counter() - t0)
        self._steps_left = steps_left
        if self._reduced is not None:
            self._use(self._reduced if self.circling(P, S) else self._full)
        Hn = self._nodes
        constraints = self._constraint_set(P, S)
        problem = self.problem(team_sensors, constraints)
        self._team_sensors_now, self._masks_now = team_sensors, planned_masks(self, team_sensors, S, priors)
        base, now = self._parameter_base(P, headings, S, priors)
        warm = self.warm_start and self._previous is not None and self._previous[0][1] == constraints
        # The start (rollout, lifted information) does not depend on the sides: they are chosen after it.
        x0, lam_x0, lam_g0 = self._form.start(problem, P, headings, S, team_sensors, base, warm)
        # The escape rows keep node 1's loiter circles on fixed sides: those that make the
        # start's node 1 safe (where the solver starts), else the current state's.
        start_psi, start_pos = self._form.nodes(problem, x0)
        sides = self.myopic.safety.state_sides(start_pos[0], start_psi[0], S)
        if sides is None:
            sides = self.myopic.safety.escape_sides(P, headings, S)
        p = self._with_sides(base, now, sides)
        form, solver, primary = self._form, self.solver, problem
        cold = None
        if not warm and self._lifted is not None and self.cold_start == "ipopt":
            cold, lifted = self._lifted_solve(team_sensors, constraints, start_psi, start_pos, p)
            if cold.accepted:
                form, problem, solver, out = self._lifted, lifted, "ipopt", cold
            else:  # fatrop and the rescue from the rollout certified at every step, where it helps
                x0, start_psi, start_pos = certified_start(self, problem, x0, team_sensors, p, P, headings, S) or (x0, start_psi, start_pos)
        if cold is None or not cold.accepted:
            out = form.solve(problem, x0, lam_x0, lam_g0, p, proximal=self.proximal)
            self.jit_used = out.jit
            if cold is not None:  # IPOPT's cold solve failed: fatrop's from the certified rollout follows
                log.info("cold IPOPT solve failed (%s); fatrop: %s", cold.status, out.status)
                out.status, out.iterations, out.solver_time = (f"ipopt (cold): {cold.status}; fatrop: {out.status}", out.iterations + cold.iterations,
                                                               out.solver_time + cold.solver_time)
            if not out.accepted and self.rescue:
                out, form, problem, solver = self._rescued(out, form, problem, team_sensors, constraints, x0, start_psi, start_pos, p,
                                                           ipopt_failed=cold is not None)
        if not out.accepted and not warm:
            out, form, problem, solver = from_escape(self, out, (form, problem, solver), primary, base, now, P, headings, S)
        if out.accepted:
            self._previous = ((team_sensors, constraints), out.x, out.lam_x, out.lam_g)
            self._previous_headings = headings.copy()
            self._previous_problem, self._previous_blocks, self._form_of_previous = problem, self.blocks, form
            new_p, new_h, constrained, singular, trajectory, heading_traj = self._executed(form, problem, out.x, P, headings, S)
            self._planned_nodes = (self.blocks, trajectory.copy())
        else:
            self._previous = self._planned_nodes = None
            log.info("horizon step fell back to the myopic step: %s", out.status)
            step = myopic_step(self.myopic, P, headings, S, team_sensors, priors)
            new_p, new_h, constrained, singular = step.positions, step.headings, step.keep_out_active, step.singular
            trajectory, heading_traj = first_node_only(Hn, new_p, new_h)
        return HorizonPlan(
            positions=new_p,
            headings=new_h,
            trajectory=trajectory,
            heading_trajectory=heading_traj,
            success=out.accepted,
            status=out.status,
            solve_time=time.perf_counter() - t0,
            solver_time=out.solver_time,
            iterations=out.iterations,
            fallback=not out.accepted,
            warm_started=warm,
            objective=out.objective,
            initial_objective=out.initial_objective,
            keep_out_active=constrained,
            singular=singular,
            solver=solver,
            jit=out.jit and solver == "fatrop",
            nodes=Hn,
        )

    def _rescued(self, out, form, problem, team_sensors, constraints, x0, start_psi, start_pos, p, ipopt_failed=False):
        """A failed fatrop solve retried from the same start: by fatrop on bounds relaxed to the start, then by IPOPT.

        The relaxed retry (:meth:`StagewiseForm.solve` with ``relax``) asks no smooth geometry
        row (zones, area, hard circles) to be better than the start has it, and runs only where
        the start violates one; if it accepts nothing, IPOPT (with its feasibility restoration)
        solves the lifted NLP; if that fails too, the start itself is the plan (it meets the
        relaxed bounds, :meth:`StagewiseForm.start_plan`). Returns ``(solution, form, problem,
        solver)``: the rescue's solution (its status, iterations and solver time include
        fatrop's), and the form, problem and solver name of the plan. ``ipopt_failed``: IPOPT
        already failed from this start (a cold start), so it is not asked again.
        """
        relaxed = form.solve(problem, x0, None, None, p, relax=True)  # no proximal term: its start is one to leave
        if relaxed.status != NOTHING_TO_RELAX:
            relaxed.status, relaxed.iterations, relaxed.solver_time = (f"{out.status}; relaxed: {relaxed.status}", relaxed.iterations + out.iterations,
                                                                       relaxed.solver_time + out.solver_time)
            if relaxed.accepted:
                return relaxed, form, problem, self.solver
            out = relaxed
        if not ipopt_failed:
            rescued, lifted = self._lifted_solve(team_sensors, constraints, start_psi, start_pos, p)
            log.info("fatrop failed (%s); IPOPT on the lifted NLP: %s", out.status, rescued.status)
            rescued.status = f"{out.status}; ipopt: {rescued.status}"
            rescued.iterations += out.iterations
            rescued.solver_time += out.solver_time
            if rescued.accepted:
                return rescued, self._lifted, lifted, "ipopt"
            out = rescued
        return form.start_plan(problem, x0, p, out, relaxed.initial_objective), form, problem, self.solver

    def _lifted_solve(self, team_sensors, constraints, start_psi, start_pos, p):
        """IPOPT on the lifted NLP from the nodes ``(start_psi, start_pos)``, no dual start (a cold start, the rescue): ``(solution, problem)``."""
        lifted = self._lifted.problem(self.structure_sensors(team_sensors), constraints)
        return self._lifted.solve(lifted, pack(lifted, start_psi, start_pos, p), np.zeros(lifted.n_x), np.zeros(lifted.n_g), p), lifted

    def _executed(self, form, problem, x, P, headings, S):
        """The first step of an accepted solution ``x``, kept out of the keep-out for ever, and the planned nodes.

        Returns ``(positions, headings, keep_out_active, singular, trajectory, heading_trajectory)``.
        """
        lay = self.layout
        psi, trajectory = form.nodes(problem, x)
        heading_traj = wrap_angle(psi)
        # The NLP sees only H steps: the executed state must also leave a turn that keeps out for ever.
        new_p, new_h, constrained = keep_out_step(
            P, headings, psi[0], S[lay.team_of_uav], lay.hard_radii[lay.team_of_uav],
            step_length=lay.step_length, max_turn=lay.max_turn, margin=self.myopic.keep_out_margin, commit_band=0.0,
        )
        return new_p, new_h, constrained, np.zeros(lay.n_teams, dtype=bool), trajectory, heading_traj
