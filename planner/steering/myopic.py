"""The paper's myopic gradient steering (eqs. 1, 5-8, 19, 20), all teams in one call.

Each UAV heads along its own gradient of its team's ``log J_C`` (eq. 6 normalises every
UAV's gradient to the step length ``v T``, so only its direction matters), turned at most
``turn_rate * T`` from its current heading, and kept out of its team's hard radius by the
turn-compliant rule of :mod:`planner.steering.kinematics`. Inter-team collision terms use the other
teams' current positions (centralised planning).
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from dataclasses import dataclass, replace
from functools import lru_cache

import casadi as ca
import numpy as np

from models._checks import COMPILED_CACHE_SIZE, as_float
from models.noise import NOISE_SIZE
from models.objective import SINGULAR_RATIO, log_det_sx, log_objective_sx

from ..scenario.layout import Layout, check_plan_inputs, layout_of
from .._kernel import BufferedFunction
from .kinematics import keep_out_step, turn_radius
from .safety import SafetyLayer

log = logging.getLogger(__name__)

GRADIENTS = ("exact", "finite-difference")


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def build_steering(team_sensors: tuple[tuple[str, ...], ...], n_threats: int) -> ca.Function:
    """Compiled objective of every team and its exact gradient, in one function.

    Team ``i``'s ``log J_C`` depends on its own rows of ``uav_positions`` and, through the
    inter-team collision terms, on the other teams' rows of ``frozen_positions`` (the same
    numbers at call time): the gradient with respect to ``uav_positions`` is then, row by
    row, each UAV's gradient of its own team's objective.

    Inputs: ``uav_positions`` (U, 2), ``frozen_positions`` (U, 2), ``emitter_estimates``
    (N, 2), ``noise`` (5), ``betas`` (N), ``threat_centers`` (T, 2), ``threat_kappas`` (T),
    ``clearance``, ``fim_priors`` (2, 2N) side by side. Outputs: ``values`` (N), ``gradient``
    (U, 2), ``dets`` (N), ``traces`` (N).
    """
    sizes = [len(s) for s in team_sensors]
    U, N = sum(sizes), len(sizes)
    P = ca.SX.sym("uav_positions", U, 2)
    Q = ca.SX.sym("frozen_positions", U, 2)
    S = ca.SX.sym("emitter_estimates", N, 2)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    betas = ca.SX.sym("betas", N)
    centers = ca.SX.sym("threat_centers", n_threats, 2)
    kappas = ca.SX.sym("threat_kappas", n_threats)
    rho = ca.SX.sym("clearance")
    priors = ca.SX.sym("fim_priors", 2, 2 * N)
    values, dets, traces = [], [], []
    start = 0
    for i, sensors in enumerate(team_sensors):
        rows = list(range(start, start + sizes[i]))
        others = [r for r in range(U) if r not in rows]
        other = Q[others, :] if others else ca.SX(0, 2)
        prior = priors[:, 2 * i : 2 * i + 2]
        value, F = log_objective_sx(P[rows, :], S[i, :].T, noise, sensors, betas[i], centers, kappas, other, rho, prior)
        values.append(value)
        dets.append(log_det_sx(F)[1])
        traces.append(ca.trace(F))
        start += sizes[i]
    values = ca.vertcat(*values)
    return ca.Function(
        "steering",
        [P, Q, S, noise, betas, centers, kappas, rho, priors],
        [values, ca.gradient(ca.sum1(values), P), ca.vertcat(*dets), ca.vertcat(*traces)],
        ["uav_positions", "frozen_positions", "emitter_estimates", "noise", "betas", "threat_centers", "threat_kappas", "clearance", "fim_priors"],
        ["values", "gradient", "dets", "traces"],
    )


def _wrap_sx(x):
    return ca.atan2(ca.sin(x), ca.cos(x))


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def build_steering_step(team_sensors: tuple[tuple[str, ...], ...], n_threats: int) -> ca.Function:
    """The whole unconstrained planning step of every UAV in one compiled function.

    Evaluates :func:`build_steering` and, from its gradient, each UAV's turn-limited heading,
    the waypoint it leads to, and whether the keep-out rule of :mod:`planner.steering.kinematics`
    leaves that heading alone (``clear``). Where every UAV is clear and every team's
    information regular, this is the planning step: one call, no numpy work.

    Inputs: ``uav_positions`` (U, 2), ``uav_headings`` (U), ``emitter_estimates`` (N, 2),
    ``fim_priors`` (2, 2N), then the fixed ``noise``, ``betas``, ``threat_centers``,
    ``threat_kappas``, ``clearance``, ``keep_out_radii`` (U), ``team_of_uav_onehot`` (U, N),
    ``step_length``, ``max_turn``, ``margin``, ``band``. Outputs: ``values``, ``gradient``,
    ``dets``, ``traces``, ``headings``, ``positions``, ``clear``.
    """
    sizes = [len(s) for s in team_sensors]
    U, N = sum(sizes), len(sizes)
    steering = build_steering(team_sensors, n_threats)
    P = ca.SX.sym("uav_positions", U, 2)
    H = ca.SX.sym("uav_headings", U)
    S = ca.SX.sym("emitter_estimates", N, 2)
    priors = ca.SX.sym("fim_priors", 2, 2 * N)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    betas = ca.SX.sym("betas", N)
    centers = ca.SX.sym("threat_centers", n_threats, 2)
    kappas = ca.SX.sym("threat_kappas", n_threats)
    rho = ca.SX.sym("clearance")
    radii = ca.SX.sym("keep_out_radii", U)
    onehot = ca.SX.sym("team_of_uav_onehot", U, N)
    L = ca.SX.sym("step_length")
    phi = ca.SX.sym("max_turn")
    margin = ca.SX.sym("margin")
    band = ca.SX.sym("band")
    values, grad, dets, traces = steering(P, P, S, noise, betas, centers, kappas, rho, priors)
    desired = ca.atan2(grad[:, 1], grad[:, 0])
    turn = ca.fmin(ca.fmax(_wrap_sx(desired - H), -phi), phi)
    wanted = _wrap_sx(H + turn)
    new_p = P + L * ca.horzcat(ca.cos(wanted), ca.sin(wanted))
    C = onehot @ S  # each UAV's keep-out centre
    R = L / (2 * ca.sin(phi / 2))
    left = new_p + R * ca.horzcat(-ca.sin(wanted + phi / 2), ca.cos(wanted + phi / 2))
    right = new_p - R * ca.horzcat(-ca.sin(wanted - phi / 2), ca.cos(wanted - phi / 2))
    clear_l = ca.sqrt(ca.sum2((left - C) ** 2))
    clear_r = ca.sqrt(ca.sum2((right - C) ** 2))
    slack = ca.fmax(clear_l, clear_r) - (radii + margin + R)
    inward = ca.sum2(ca.horzcat(ca.cos(desired), ca.sin(desired)) * (P - C)) < 0
    clear = ca.logic_and(slack >= 0, ca.logic_not(ca.logic_and(slack < band, inward)))
    return ca.Function(
        "steering_step",
        [P, H, S, priors, noise, betas, centers, kappas, rho, radii, onehot, L, phi, margin, band],
        [values, grad, dets, traces, wanted, new_p, clear],
        ["uav_positions", "uav_headings", "emitter_estimates", "fim_priors", "noise", "betas", "threat_centers",
         "threat_kappas", "clearance", "keep_out_radii", "team_of_uav_onehot", "step_length", "max_turn", "margin", "band"],
        ["values", "gradient", "dets", "traces", "headings", "positions", "clear"],
    )


@dataclass(frozen=True, eq=False)
class MyopicPlan:
    """One myopic planning step for every UAV.

    Attributes
    ----------
    positions : (U, 2) ndarray, m
        Next waypoints.
    headings : (U,) ndarray, rad
        Headings flown into them.
    gradients : (U, 2) ndarray, 1/m
        Each UAV's gradient of its team's ``log J_C`` (exact or finite-difference).
    objective : (N,) ndarray
        Each team's ``log J_C`` at the current positions (``-inf`` where singular).
    singular : (N,) bool ndarray
        Teams whose information is singular: their UAVs hold their headings (within the
        keep-out rule) until the geometry gives information again.
    keep_out_active : (U,) bool ndarray
        UAVs whose heading the keep-out rule changed.
    solve_time : float, s
        Wall time of the planning call.
    safety_changed : (U,) bool ndarray
        UAVs whose heading the safety layer replaced (:meth:`MyopicPlanner.plan` only).
    unsafe : (U,) bool ndarray
        UAVs for which the safety layer found no admissible heading (:meth:`MyopicPlanner.plan` only).
    """

    positions: np.ndarray
    headings: np.ndarray
    gradients: np.ndarray
    objective: np.ndarray
    singular: np.ndarray
    keep_out_active: np.ndarray
    solve_time: float
    safety_changed: np.ndarray | None = None
    unsafe: np.ndarray | None = None


class MyopicPlanner:
    """The paper's gradient steering for every team of a scenario.

    Parameters
    ----------
    scenario : Scenario
    gradient : {"exact", "finite-difference"}
        ``"exact"`` differentiates the CasADi graph; ``"finite-difference"`` is the paper's
        forward difference of eq. (7) with step ``delta``, taken on ``log J_C`` (its
        direction differs from that of ``J_C``'s only at second order in ``delta``).
    delta : float
        Finite-difference step, m (paper: 1 m).
    keep_out_margin : float, optional
        Extra clearance (m) the keep-out rule keeps for the drift of the estimate between
        steps; default one step length.

    Examples
    --------
    >>> plan = MyopicPlanner(scenario).plan(positions, headings, estimates, sensors)  # doctest: +SKIP
    """

    def __init__(self, scenario, gradient: str = "exact", delta: float = 1.0, keep_out_margin: float | None = None):
        self.layout: Layout = layout_of(scenario)
        if not isinstance(gradient, str) or gradient not in GRADIENTS:
            raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
        self.scenario = scenario
        self.gradient = gradient
        self.delta = as_float("delta", delta, positive=True)
        self.keep_out_margin = self.layout.step_length if keep_out_margin is None else as_float("keep_out_margin", keep_out_margin, nonnegative=True)
        self._kernels: OrderedDict = OrderedDict()  # at most COMPILED_CACHE_SIZE sensor patterns
        self._safety: SafetyLayer | None = None

    def plan(self, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior=None) -> MyopicPlan:
        """Next waypoint of every UAV.

        Parameters
        ----------
        uav_positions : (U, 2) array, m
            All UAVs, teams in order.
        uav_headings : (U,) array, rad
            Current headings.
        emitter_estimates : (N, 2) array, m
            Each team's current emitter estimate.
        sensors : sequence of str, length U
            The sensor each UAV reports (the allocation in force).
        fim_prior : (N, 2, 2) array, optional
            Information already gathered per team (cumulative mode).

        Returns
        -------
        MyopicPlan
            The gradient step passed through the scenario's safety layer
            (:mod:`planner.steering.safety`): with ``min_separation > 0``, no-fly zones, hard
            threat circles or an operating area, every waypoint is certified on its chord.
        """
        args = check_plan_inputs(self.layout, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior)
        t0 = time.perf_counter()
        plan = self._plan(*args)
        safe = self.safety.certify(args[0], args[1], plan.headings, args[2], proposed_positions=plan.positions)
        return replace(plan, positions=safe.positions, headings=safe.headings, safety_changed=safe.changed, unsafe=safe.unsafe,
                       solve_time=time.perf_counter() - t0)

    @property
    def safety(self) -> SafetyLayer:
        """The safety layer of this planner's scenario (built on first use)."""
        if self._safety is None:
            self._safety = SafetyLayer(self.scenario, keep_out_margin=self.keep_out_margin)
        return self._safety

    # The simulation calls this with inputs it has already validated.
    def _kernel(self, team_sensors) -> BufferedFunction:
        kernel = self._kernels.get(team_sensors)
        if kernel is None:
            lay = self.layout
            kernel = BufferedFunction(build_steering_step(team_sensors, lay.threat_centers.shape[0]))
            onehot = np.zeros((lay.n_uavs, lay.n_teams))
            onehot[np.arange(lay.n_uavs), lay.team_of_uav] = 1.0
            fixed = [lay.noise_vector, lay.betas, lay.threat_centers, lay.threat_kappas, lay.clearance,
                     lay.hard_radii[lay.team_of_uav], onehot, lay.step_length, lay.max_turn, self.keep_out_margin,
                     4.0 * turn_radius(lay.step_length, lay.max_turn)]
            for index, value in enumerate(fixed, start=4):
                kernel.set(index, value)
            self._kernels[team_sensors] = kernel
            while len(self._kernels) > COMPILED_CACHE_SIZE:
                self._kernels.popitem(last=False)
        else:
            self._kernels.move_to_end(team_sensors)
        return kernel

    def _plan(self, P, headings, S, team_sensors, priors) -> MyopicPlan:
        t0 = time.perf_counter()
        lay = self.layout
        prior_block = priors.transpose(1, 0, 2).reshape(2, -1)
        values, grad, dets, traces, wanted, new_p, clear = self._kernel(team_sensors)(P, headings, S, prior_block)
        singular = ~(dets > SINGULAR_RATIO * traces**2) | ~np.isfinite(values)
        if self.gradient == "exact" and clear.all() and not singular.any() and np.isfinite(grad).all() and (grad != 0).any(axis=1).all():
            # The fast path: no UAV near its keep-out, every team's information regular.
            return MyopicPlan(new_p, wanted, grad, values, singular, np.zeros(lay.n_uavs, dtype=bool), time.perf_counter() - t0)
        if self.gradient == "finite-difference":
            grad = self._finite_difference(P, S, team_sensors, priors, values)
        desired = np.arctan2(grad[:, 1], grad[:, 0])
        hold = singular[lay.team_of_uav] | ~np.all(np.isfinite(grad), axis=1) | (np.hypot(*grad.T) == 0.0)
        desired = np.where(hold, headings, desired)
        if np.any(hold):
            log.debug("holding headings of UAVs %s (no usable gradient)", np.flatnonzero(hold).tolist())
        new_p, new_h, constrained = keep_out_step(
            P,
            headings,
            desired,
            S[lay.team_of_uav],
            lay.hard_radii[lay.team_of_uav],
            step_length=lay.step_length,
            max_turn=lay.max_turn,
            margin=self.keep_out_margin,
        )
        values = np.where(singular, -np.inf, values)
        return MyopicPlan(new_p, new_h, grad, values, singular, constrained, time.perf_counter() - t0)

    def _finite_difference(self, P, S, team_sensors, priors, base_values) -> np.ndarray:
        """Forward differences of eq. (7): one coordinate of one UAV per team perturbed at a time."""
        lay = self.layout
        grad = np.zeros_like(P)
        for local in range(max(lay.team_sizes)):
            for axis in range(2):
                moved = P.copy()
                rows = [sl.start + local for sl in lay.slices if sl.start + local < sl.stop]
                moved[rows, axis] += self.delta
                f = build_steering(team_sensors, lay.threat_centers.shape[0])
                prior_block = np.concatenate(list(priors), axis=1)
                out = f(moved, P, S, lay.noise_vector, lay.betas, lay.threat_centers, lay.threat_kappas, lay.clearance, prior_block)
                values = np.array(out[0]).ravel()
                grad[rows, axis] = (values[lay.team_of_uav[rows]] - base_values[lay.team_of_uav[rows]]) / self.delta
        return grad
