"""The two ways the receding-horizon planner solves its NLP: what differs between them.

* :class:`LiftedForm` (``solver="ipopt"``): the multiple-shooting NLP with the information
  lifted into variables (:mod:`planner.steering.horizon_nlp`), solved by IPOPT with shifted
  primal and dual warm starts. On this NLP IPOPT is faster than on the stage-wise form (whose
  KKT system is larger; measured on replayed warm starts while choosing the forms).
* :class:`StagewiseForm` (``solver="fatrop"``): the stage-wise NLP
  (:mod:`planner.steering.stagewise_nlp`) whose structure fatrop detects and solves by a
  Riccati recursion. fatrop takes a primal warm start only (CasADi's interface ignores
  ``lam_x0`` / ``lam_g0``), so the shifted plan is re-rolled through the exact dynamics and
  the previous multipliers enter as row weights (:mod:`planner.steering.row_weights`); a
  solve that stopped early at a feasible point no worse than a feasible start is used.

Both offer ``problem(team_sensors, constraints)``, ``start(...) -> (x0, lam_x0, lam_g0,
warm)``, ``solve(...) -> Solution`` and ``nodes(problem, x) -> (headings (H, U), positions
(H, U, 2))``; :class:`~planner.steering.horizon.RecedingHorizonPlanner` does the rest
(parameters, constraint sets, acceptance of the point, fallback, certification).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from models.fim import sensor_masks

from ..allocation import allocate_avoiding, out_of
from .horizon_nlp import _build, _within, consistent, node_states, pack, shift_steps, step_headings, turn_bounds, unpack
from .kinematics import wrap_angle
from .row_weights import row_weights
from .stagewise_bounds import relaxed_bounds, violation_of
from .stagewise_nlp import ACCEPTED, BACKOFF, FATROP_STATUS, FEASIBILITY_TOL, INEQUALITY_SCALE, SUBOPTIMAL, build_stagewise
from .watchdog import TIMEOUT_STATUS


NOTHING_TO_RELAX = "nothing to relax"
"""The status of a relaxed retry whose start violates no smooth geometry row (no solve)."""


@dataclass
class Solution:
    """One solve: the point, its multipliers, what the solver said, whether the plan is taken."""

    x: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    status: str
    iterations: int
    solver_time: float
    objective: float
    initial_objective: float
    accepted: bool
    jit: bool = False


def myopic_rollout(planner, P, headings, S, team_sensors, certified: bool = False) -> np.ndarray:
    """Per-step headings (span, U) of ``planner``'s myopic planner flown over its horizon, estimates held: a cold start.

    The first step is the myopic step as the safety layer would fly it (a fallback's
    step): where the layer turns the myopic heading away, a cold start begins from the
    admissible one, not from a first node no plan near it can certify. With ``certified``
    every step is (the layer asked without committing): a flight whose chords clear every
    obstacle and whose states stay safe (:func:`certified_start`).
    """
    myopic = planner.myopic
    psi = np.zeros((planner.span, P.shape[0]))
    zero = np.zeros((planner.layout.n_teams, 2, 2))
    for k in range(planner.span):
        step = myopic._plan(P, headings, S, team_sensors, zero)
        new_h, new_p = step.headings, step.positions
        if k == 0 or certified:
            safe = myopic.safety.preview(P, headings, new_h, S, proposed_positions=new_p)
            new_h, new_p = safe.headings, safe.positions
        # Unwrapped, so that consecutive headings differ by the turn actually flown.
        headings = headings + wrap_angle(new_h - headings)
        P = new_p
        psi[k] = headings
    return psi


def escape_start(planner, problem, base, now, P, headings, S):
    """``(x, p)``: the safety layer's escape as a start that meets every row, or None where it does not.

    Every UAV turning at the limit towards its committed side (``escape_sides``) keeps its
    loiter circle, which the rows are relaxed to
    (:meth:`~planner.steering.horizon_parameters.HorizonParameters.separation_kept`,
    :meth:`~planner.steering.horizon_parameters.HorizonParameters.loiter_clearances`). A
    cold start whose solves failed from the myopic rollout (:func:`myopic_rollout`, certified
    at its first step only: where it brings two UAVs loitering at their circle closer than
    the rows allow later on, both solvers can fail from it, and a failed cold start is
    followed by another) is retried from here.
    """
    form = planner._form
    sides = planner.myopic.safety.escape_sides(P, headings, S)
    rollout = headings[None, :] + np.arange(1, planner.span + 1)[:, None] * planner.layout.max_turn * sides[None, :]
    p = planner._with_sides(base, now, sides)
    x = form.from_rollout(problem, P, headings, rollout, p)
    return (x, p) if form.violation(problem, x, p) <= FEASIBILITY_TOL else None


def certified_start(planner, problem, x0, team_sensors, p, P, headings, S) -> tuple | None:
    """``(x, node headings, node positions)`` of the myopic rollout certified at every step, where a cold start ``x0`` whose IPOPT solve failed violates a smooth geometry row; else None.

    The rollout a cold start begins from (:func:`myopic_rollout`) is certified at its first
    step only; beyond it the myopic step can fly into a zone's buffer (``lookahead_pocket``'s
    AOA UAV up to 0.84 km deep), from where IPOPT finds the NLP infeasible and the rescue's
    relaxed retry, which keeps every smooth row the start violates no worse than there
    (:func:`~planner.steering.stagewise_bounds.relaxed_bounds`), gives plans the safety layer
    refuses: 65 fallbacks in 2000 steps. Every step of the certified rollout is admissible,
    so the smooth rows it violates are violated only by their buffers and smooth forms
    (0.13 km there), and the relaxed retry's plans from it certify: 1 fallback. Where the
    start meets every smooth row (what it violates are separation or keep-out rows, which
    no retry relaxes) it is kept: starting those chains from the certified rollout instead
    tripled ``lookahead_threat``'s fallbacks. ``problem`` and ``p``: the primary form's NLP
    and parameters (node 1, and so the escape sides, is the plain rollout's).
    """
    g = np.array(problem.constraints(x0, p)).ravel()[problem.smooth_rows]
    lbg, ubg, scale = problem.lbg[problem.smooth_rows], problem.ubg[problem.smooth_rows], problem.row_scale[problem.smooth_rows]
    if not np.any(scale * np.maximum(lbg - g, g - ubg) > FEASIBILITY_TOL):
        return None
    psi = myopic_rollout(planner, P, headings, S, team_sensors, certified=True)
    x = planner._form.from_rollout(problem, P, headings, psi, p)
    return (x, *planner._form.nodes(problem, x))


def from_escape(planner, out, taken, primary, base, now, P, headings, S):
    """A failed cold start ``out`` retried once from the escape (:func:`escape_start`), where that meets the rows.

    ``taken``: ``(form, problem, solver)`` of ``out``; ``primary``: the planner's own form's
    problem. Returns the solution and its ``(form, problem, solver)``, the status
    ``"<out's>; escape: <the retry's>"``; the retry is taken only where it converged.
    """
    start = escape_start(planner, primary, base, now, P, headings, S)
    if start is None:
        return (out, *taken)
    again = planner._form.solve(primary, start[0], np.zeros(primary.n_x), np.zeros(primary.n_g), start[1], proximal=planner.proximal)
    # Only a converged retry: a feasible point the solver stopped at early is mostly the
    # escape itself, which the myopic step beats.
    converged = again.accepted and again.status in ACCEPTED
    said = again.status if converged else again.status.replace("(feasible, accepted)", "(feasible, not taken)")
    kept = again if converged else out
    kept.status, kept.iterations, kept.solver_time = (f"{out.status}; escape: {said}", out.iterations + again.iterations,
                                                      out.solver_time + again.solver_time)
    return (again, planner._form, primary, planner.solver) if converged else (out, *taken)


def planned_masks(planner, team_sensors, S, priors, previous: bool = True):
    """``(U, 3 (H + 1))`` each UAV's 0/1 kinds at each node and at the terminal, or None where no team is dynamic.

    The NLP's ``sensor_masks`` (:mod:`~planner.steering.nlp_parameters`). A fixed team's, and
    any team's with ``terminal_allocation="current"`` or without a previous plan, are the
    step's kinds everywhere. ``"final"``: a dynamic team's terminal measurements are eq. (21)'s
    allocation (:func:`planner.allocation.allocate`, with the gathered information as its
    prior in cumulative mode, as the closed loop allocates) at the previous plan's final
    node, where the measurements the terminal count stands for would be made. ``"nodes"``:
    each node's own too, at the previous plan's node that ends nearest to it in time. Both
    avoid the kinds that are out (``planner.sensors_out``, which the closed loop sets from
    its sensor-dropout events) as the step's allocation does
    (:func:`~planner.allocation.allocate_avoiding`). ``previous=False``: the step's kinds everywhere.
    """
    scenario = planner.scenario
    dynamic = [team.is_dynamic for team in scenario.teams]
    if not any(dynamic):
        return None
    H = len(planner.blocks)
    step = sensor_masks([k for kinds in team_sensors for k in kinds])
    masks = np.tile(step, (1, H + 1))
    planned = planner._planned_nodes
    if planner.terminal_allocation == "current" or planned is None or not previous:
        return masks
    prev_blocks, trajectory = planned
    # The previous plan began a step earlier: node j of this one ends where it ended at t_j + 1.
    ends_prev = np.cumsum(prev_blocks)
    ends_now = np.cumsum(planner.blocks) + 1
    source = [len(ends_prev) - 1] * (H + 1)  # each column's node of the previous plan
    if planner.terminal_allocation == "nodes":
        source[:H] = [int(np.argmin(np.abs(ends_prev - t))) for t in ends_now]
    # The gathered information as the allocation's prior in cumulative mode only: with it in
    # instantaneous mode too (as the closed loop's step allocation had it in horizon mode before 2026-12-23),
    # dynamic12 reached 1e-3 m^2 after 497 s instead of 487 (600 steps, seed 0) and fig2's
    # team 2 after 784 s instead of 769 (2000 steps).
    prior = scenario.information == "cumulative"
    columns = range(H + 1) if planner.terminal_allocation == "nodes" else (H,)
    for i, sl in enumerate(planner.layout.slices):
        if not dynamic[i]:
            continue
        chosen = {}
        out = out_of(planner.sensors_out, range(sl.start, sl.stop))
        for n in columns:
            node = source[n]
            if node not in chosen:
                chosen[node] = _allocated(trajectory[node][sl], S[i], scenario.noise, priors[i] if prior else None, out)
            if chosen[node] is not None:
                masks[sl, 3 * n : 3 * n + 3] = chosen[node]
    return masks


def _allocated(P, s, noise, prior, out):
    """eq. (21)'s kinds at ``P`` (avoiding ``out``) as masks, or None (a node not finite, or on the estimate: nothing to choose by)."""
    if not np.all(np.isfinite(P)):
        return None
    try:
        return sensor_masks(allocate_avoiding(P, s, noise, out, fim_prior=prior))
    except ValueError:
        return None


def _shifted_headings(planner, headings) -> np.ndarray:
    """The previous plan's per-step headings shifted by one step, from the current headings."""
    prev_blocks = planner._previous_blocks or planner.blocks
    node_prev, _ = planner._form_of_previous.nodes(planner._previous_problem, planner._previous[1])
    steps_prev = step_headings(prev_blocks, planner._previous_headings, node_prev)
    turn = steps_prev[-1] - steps_prev[-2] if len(steps_prev) > 1 else np.zeros(headings.shape[0])
    # Shift by one step; extend to this plan's span by repeating the last turn.
    extra = max(1, planner.span - len(steps_prev) + 1)
    tail = steps_prev[-1] + turn * np.arange(1, extra + 1)[:, None]
    shifted = np.concatenate([steps_prev[1:], tail])[: planner.span]
    # Re-express the headings continuously from the current heading.
    return headings + np.cumsum(wrap_angle(np.diff(np.concatenate([headings[None], shifted]), axis=0)), axis=0)


class LiftedForm:
    """IPOPT on the lifted multiple-shooting NLP."""

    name = "ipopt"

    def __init__(self, planner):
        self.planner = planner

    def problem(self, team_sensors, constraints):
        pl = self.planner
        return _build(tuple(team_sensors), pl.layout.threat_centers.shape[0], pl.blocks, pl.geometry_counts, pl._ipopt_items, *constraints,
                      criterion=pl.criterion)

    def nodes(self, problem, x):
        return unpack(problem, x)

    def from_rollout(self, problem, P, headings, rollout, p) -> np.ndarray:
        """The point of per-step headings ``rollout`` (span, U) flown from ``(P, headings)``."""
        psi0, pos0 = node_states(self.planner.blocks, self.planner.layout.step_length, P, headings, rollout)
        return pack(problem, psi0, pos0, p)

    def violation(self, problem, x, p) -> float:
        """Largest violation of the rows and turn bounds at ``x`` (0 where feasible)."""
        lbg, ubg = turn_bounds(problem, self.planner.blocks, self.planner.layout.max_turn)
        g = np.asarray(problem.evaluate(x, p)[1]).ravel()
        return float(np.max(np.maximum(lbg - g, g - ubg), initial=0.0))

    def start(self, problem, P, headings, S, team_sensors, p, warm: bool):
        pl, lay = self.planner, self.planner.layout
        if not warm:
            return self.from_rollout(problem, P, headings, pl._rollout(P, headings, S, team_sensors), p), np.zeros(problem.n_x), np.zeros(problem.n_g)
        psi0, pos0 = node_states(pl.blocks, lay.step_length, P, headings, _shifted_headings(pl, headings))
        x0 = pack(problem, psi0, pos0, p)
        if pl._previous_blocks != pl.blocks:  # the previous plan had other nodes: its duals do not map
            return x0, np.zeros(problem.n_x), np.zeros(problem.n_g)
        _, _, lam_x_prev, lam_g_prev = pl._previous
        lam_x0 = shift_steps(lam_x_prev, problem.per_step_x, pl.blocks)
        lam_g0 = shift_steps(lam_g_prev, problem.per_step_g, pl.blocks)
        # The lifted-information constraints' multipliers are the gradient of log det with
        # respect to the lifted entries: set them exactly (the normalisation moves with the
        # prior, so shifted ones can be far off).
        N = lay.n_teams
        a, b, c = x0[-3 * N :].reshape(N, 3).T
        det = a * c - b * b
        lam_g0[-3 * N :] = np.stack([c / det, -2 * b / det, a / det], axis=1).ravel()
        return x0, lam_x0, lam_g0

    def solve(self, problem, x0, lam_x0, lam_g0, p, proximal: float = 0.0) -> Solution:
        """IPOPT from ``x0`` with the multipliers ``lam_x0, lam_g0`` (``proximal`` must be 0: the lifted NLP has no proximal term)."""
        if proximal:
            raise ValueError("the lifted NLP has no proximal term")
        lbg, ubg = turn_bounds(problem, self.planner.blocks, self.planner.layout.max_turn)
        t1 = time.perf_counter()
        sol = problem.solver(x0=x0, p=p, lbg=lbg, ubg=ubg, lam_x0=lam_x0, lam_g0=lam_g0)
        solver_time = time.perf_counter() - t1
        stats = problem.solver.stats()
        status = str(stats.get("return_status", "unknown"))
        x = np.array(sol["x"]).ravel()
        # The lifted information entries, made exactly what the trajectory gathers (as `pack`
        # makes them): they reach 1e10 with a weak prior, where IPOPT's point meets their
        # equality rows only to round-off of that size (2e-5 at fig1a's step 1200, prior 1e-6 I),
        # beyond the check below, which is then of the rows that constrain the flight.
        x = consistent(problem, x, p)
        f, g = problem.evaluate(x, p)
        objective = float(f)
        feasible = _within(x, np.array(g).ravel(), lbg, ubg)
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
        return Solution(x, np.array(sol["lam_x"]).ravel(), np.array(sol["lam_g"]).ravel(), status,
                        int(stats.get("iter_count", 0)), solver_time, objective, initial_objective, accepted)


class StagewiseForm:
    """fatrop on the stage-wise NLP."""

    name = "fatrop"

    def __init__(self, planner, solver_options: dict | None, jit: bool | str):
        self.planner = planner
        self.options = dict(solver_options or {})
        self.jit = jit if jit == "auto" else bool(jit)

    def problem(self, team_sensors, constraints):
        pl = self.planner
        return build_stagewise(tuple(team_sensors), pl.blocks, pl.layout.threat_centers.shape[0], keep_uavs=tuple(constraints[0]),
                               sep_pairs=tuple(constraints[1]), escape_pairs=tuple(constraints[2]), jit=self.jit, inequality_scale=INEQUALITY_SCALE,
                               criterion=pl.criterion, **dict(pl.geometry_counts))

    def nodes(self, problem, x):
        psi, pos, _ = problem.states_of(x)
        return psi, pos

    def from_rollout(self, problem, P, headings, rollout, p) -> np.ndarray:
        """The point of per-step headings ``rollout`` (span, U) flown from ``(P, headings)``."""
        return problem.from_nodes(headings, rollout[self.planner._ends], p)

    def violation(self, problem, x, p) -> float:
        """Largest violation of the rows and turn bounds at ``x`` (0 where feasible)."""
        return float(problem.violation(x, p, *problem.bounds(self.planner.layout.max_turn)))

    def start(self, problem, P, headings, S, team_sensors, p, warm: bool):
        pl, lay = self.planner, self.planner.layout
        zeros = np.zeros(problem.n_x), np.zeros(problem.n_g)
        if not warm:
            return (self.from_rollout(problem, P, headings, pl._rollout(P, headings, S, team_sensors), p), *zeros)
        node_psi = _shifted_headings(pl, headings)[pl._ends]
        # A shifted plan can ask one turn more than a long node allows: clip into the bounds,
        # then roll the states out through the exact dynamics (a dynamically feasible start).
        limit = np.array(pl.blocks, dtype=float)[:, None] * lay.max_turn
        u0 = np.clip(np.diff(np.concatenate([headings[None], node_psi]), axis=0), -limit, limit)
        # The previous solve's multipliers weight the rows (row_weights), node by node where the
        # nodes are the same. Unshifted: shifting the 1-step nodes' by one node took more
        # iterations (fig1a 3000 steps, JIT: 24 639 against 23 099).
        same = pl._form_of_previous is self and pl._previous_problem is problem and pl._previous_blocks == pl.blocks
        return problem.roll(u0.T, p), zeros[0], pl._previous[3] if same else zeros[1]

    def solve(self, problem, x0, lam_x0, lam_g0, p, relax: bool = False, proximal: float = 0.0) -> Solution:
        """fatrop from ``x0``; with ``relax``, on the bounds relaxed to the start (:func:`~planner.steering.stagewise_bounds.relaxed_bounds`).

        ``proximal``: the weight of the proximal term on the turns about ``x0``'s
        (:func:`~planner.steering.row_weights.weighted_nlp`); the solution's ``objective`` is
        the NLP's, without it.

        A relaxed solve is a retry: a plan it accepts is no worse than the start in every
        relaxed row and in the objective (and where it accepts none, the start itself may be
        such a plan: :meth:`start_plan`). Where the start violates no smooth geometry row there
        is nothing to relax: no solve, not accepted.
        """
        watchdog = self.planner.watchdog
        if relax and watchdog is not None and watchdog.last_timed_out:  # that start just hung fatrop: IPOPT's rescue next
            return Solution(x0, np.zeros(problem.n_x), np.zeros(problem.n_g), NOTHING_TO_RELAX, 0, 0.0, -np.inf, -np.inf, False)
        solver = problem.solver_kernel("fatrop", self.options) if watchdog is None else watchdog.kernel(problem, self.options)
        weights = row_weights(lam_g0, problem.equality)
        lbx, ubx = problem.bounds(self.planner.layout.max_turn)
        bounds, moved = None, 0
        if relax:
            bounds, (lbg, ubg), moved = relaxed_bounds(problem, x0, p, BACKOFF)
            if moved == 0:
                return Solution(x0, np.zeros(problem.n_x), np.zeros(problem.n_g), NOTHING_TO_RELAX, 0, 0.0, -np.inf, -np.inf, False)
        else:
            lbg, ubg = problem.solver_bounds(BACKOFF)
        t1 = time.perf_counter()
        controls = problem.control_index.ravel()
        u_start, rho = np.asarray(x0, dtype=float).ravel()[controls], np.full(controls.size, float(proximal))
        x, f, g, _, lam_g, _ = solver(x0, problem.solver_parameters(p, weights, u_start, rho), lbx, ubx, lbg * weights, ubg * weights)
        jit = problem.jit_used("fatrop") if watchdog is None else solver.jit
        if watchdog is not None and solver.timed_out:  # given up: nothing to accept
            return Solution(x0, np.zeros(problem.n_x), np.zeros(problem.n_g), f"{TIMEOUT_STATUS} after {watchdog.timeout:g} s", 0,
                            time.perf_counter() - t1, -np.inf, -np.inf, False, jit=jit)
        f = f - 0.5 * float(rho @ (x[controls] - u_start) ** 2)  # the objective without the proximal term
        solver_time = time.perf_counter() - t1
        g, lam_g = g / weights, lam_g * weights  # the unweighted rows and their multipliers
        stats = solver.stats()
        # The C interface returns 1 for both an acceptable point and the iteration limit; the
        # solver's own flag tells them apart.
        status = FATROP_STATUS.get(int(stats.get("fatrop", {}).get("return_flag", 6)), "Unknown")
        objective = -float(f.item())
        violation = violation_of(g, problem, x, lbx, ubx, bounds)
        if np.any((x < lbx) | (x > ubx)):
            # fatrop relaxes its bounds by a hair: turns just beyond the limit are clipped to
            # it and the states re-rolled, so the turn limit holds exactly.
            x = np.clip(x, lbx, ubx)
            violation = np.inf
        if violation > FEASIBILITY_TOL:
            x = problem.polish(x, p)  # states re-rolled from the controls: the dynamics hold exactly
            objective, g = problem.objective_and_rows(x, p, "fatrop")
            violation = violation_of(g, problem, x, lbx, ubx, bounds)
        initial_objective = problem.objective_value(x0, p, "fatrop")
        feasible = violation <= FEASIBILITY_TOL and np.isfinite(objective)
        # The start's violation, evaluated only where a decision needs it (most solves end
        # converged and better than their start).
        start = {}

        def start_violation() -> float:
            if "v" not in start:
                start["v"] = problem.violation(x0, p, lbx, ubx, bounds)
            return start["v"]

        accepted = status in ACCEPTED and feasible
        if not accepted and status in SUBOPTIMAL and feasible and (start_violation() > FEASIBILITY_TOL or objective >= initial_objective):
            # Not converged, but a feasible plan no worse than a feasible start: better than the
            # myopic fallback.
            accepted = True
            status = f"{status} (feasible, accepted)"
        if not accepted and not feasible:
            status = f"{status} (infeasible point)"
        if accepted and np.isfinite(initial_objective) and objective < initial_objective and start_violation() <= FEASIBILITY_TOL:
            x, objective = x0, initial_objective
            status = f"{status} (start kept)"
        return Solution(x, np.zeros(problem.n_x), lam_g, status, int(stats.get("iter_count", 0)), solver_time,
                        objective, initial_objective, accepted, jit=jit)

    def start_plan(self, problem, x0, p, failed: Solution, objective: float) -> Solution:
        """The start ``x0`` (objective ``objective``) as the plan, after the solves of ``failed`` accepted nothing.

        The start meets the bounds relaxed to it (:func:`~planner.steering.stagewise_bounds.relaxed_bounds`) by
        construction, unless it is not finite: accepted then, its first step is certified as
        any plan's. ``failed`` gives the status, iterations and solver time so far.
        """
        lbx, ubx = problem.bounds(self.planner.layout.max_turn)
        bounds, _, _ = relaxed_bounds(problem, x0, p, BACKOFF)
        ok = np.isfinite(objective) and problem.violation(x0, p, lbx, ubx, bounds) <= FEASIBILITY_TOL
        return Solution(x0, np.zeros(problem.n_x), np.zeros(problem.n_g), f"{failed.status}; start kept", failed.iterations,
                        failed.solver_time, objective, objective, bool(ok), jit=problem.jit_used("fatrop"))
