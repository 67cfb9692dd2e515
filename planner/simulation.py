"""The closed loop: measure -> estimate -> plan -> move -> allocate, for every team each step."""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, fields

import numpy as np

from models.fim import build_fim
from models.measure import Measurement, build_measurement_model, wrap_angle
from models.sensors import ANGLE_KINDS, value_kinds

from ._structure import layout_of
from .allocation import allocation_dets, permissible_combinations
from .estimation import HybridMLE
from .myopic import GRADIENTS, MyopicPlanner

log = logging.getLogger(__name__)

MODES = ("myopic", "horizon")


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Everything a closed-loop run produced, as plain arrays (U UAVs, N teams, k = 0..steps).

    Attributes
    ----------
    positions : (steps+1, U, 2) ndarray, m
        All UAVs, teams in order, UAVs in team order.
    headings : (steps+1, U) ndarray, rad
        ``headings[k]`` is the direction flown into ``positions[k]``.
    sensors : (steps+1, U) ndarray of str
        The sensor each UAV reported at index k.
    estimates : (steps+1, N, 2) ndarray, m
        Each team's emitter estimate after the measurements up to k.
    area_1sigma : (steps+1, N) ndarray, m^2
        ``pi / sqrt(det)`` of the cumulative Fisher information at the true emitter.
    squared_error : (steps+1, N) ndarray, m^2
        ``||estimate - emitter||^2``.
    crlb_trace : (steps+1, N) ndarray, m^2
        Trace of the inverse cumulative Fisher information at the true emitter.
    instant_area_1sigma, instant_crlb_trace : (steps+1, N) ndarray, m^2
        The same from the measurement of step k alone (``inf`` where it is singular).
    estimator_success : (steps+1, N) bool ndarray
        Whether the MLE converged at k (if not, the previous estimate was kept).
    planning_time : (steps,) ndarray, s
        Wall time of each planning call (all teams).
    keep_out_active : (steps, U) bool ndarray
        Steps where the keep-out rule changed a UAV's heading.
    singular : (steps, N) bool ndarray
        Steps where a team's information was singular and its UAVs held their headings.
    solver_status : (steps,) ndarray of str
        Horizon mode: IPOPT's return status of each step ("" in myopic mode).
    solver_iterations : (steps,) int ndarray
        Horizon mode: IPOPT iterations (0 in myopic mode).
    solver_time : (steps,) ndarray, s
        Horizon mode: IPOPT wall time (0 in myopic mode).
    fallback : (steps,) bool ndarray
        Horizon mode: steps that fell back to the myopic step.
    team_of_uav : (U,) int ndarray
    emitters : (N, 2) ndarray, m
        The true emitters.
    metadata : dict
        mode, seed, steps, gradient, horizon, information, wall time.
    scenario : Scenario or None
        The scenario that was run.
    """

    positions: np.ndarray
    headings: np.ndarray
    sensors: np.ndarray
    estimates: np.ndarray
    area_1sigma: np.ndarray
    squared_error: np.ndarray
    crlb_trace: np.ndarray
    instant_area_1sigma: np.ndarray
    instant_crlb_trace: np.ndarray
    estimator_success: np.ndarray
    planning_time: np.ndarray
    keep_out_active: np.ndarray
    singular: np.ndarray
    solver_status: np.ndarray
    solver_iterations: np.ndarray
    solver_time: np.ndarray
    fallback: np.ndarray
    team_of_uav: np.ndarray
    emitters: np.ndarray
    metadata: dict = field(default_factory=dict)
    scenario: object = None

    # Names of the array fields, in order (what result.npz holds).
    @classmethod
    def array_fields(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls) if f.name not in ("metadata", "scenario"))

    def save(self, out_dir) -> None:
        """Write ``result.npz`` and ``result.json`` into ``out_dir`` (see :mod:`planner.results_io`)."""
        from .results_io import save_result

        save_result(self, out_dir)

    @classmethod
    def load(cls, out_dir) -> "SimulationResult":
        """Read back what :meth:`save` (or ``uavplan run``) wrote into ``out_dir``."""
        from .results_io import load_result

        return load_result(out_dir)

    @property
    def steps(self) -> int:
        return self.positions.shape[0] - 1

    @property
    def rmse(self) -> np.ndarray:
        """``(steps+1, N)`` root of :attr:`squared_error`, m."""
        return np.sqrt(self.squared_error)


def _info_stats(F: np.ndarray) -> tuple[float, float]:
    """``(pi / sqrt(det F), trace F^-1)`` of a 2 x 2 information matrix; ``inf`` where singular."""
    det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    if not det > 1e-14 * (F[0, 0] + F[1, 1]) ** 2:
        return math.inf, math.inf
    return math.pi / math.sqrt(det), (F[0, 0] + F[1, 1]) / det


def _check_steps(steps) -> int:
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)):
        raise TypeError(f"steps must be a whole number, got {type(steps).__name__} {steps!r}")
    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    return int(steps)


def _information_from(covariance: np.ndarray) -> np.ndarray:
    """The information an estimate's covariance stands for (zero where it is not usable)."""
    if not np.all(np.isfinite(covariance)):
        return np.zeros((2, 2))
    try:
        info = np.linalg.inv(covariance)
    except np.linalg.LinAlgError:
        return np.zeros((2, 2))
    info = 0.5 * (info + info.T)
    return info if np.all(np.isfinite(info)) and np.linalg.eigvalsh(info).min() >= 0 else np.zeros((2, 2))


def simulate(
    scenario,
    steps: int = 2000,
    mode: str = "myopic",
    seed=0,
    gradient: str = "exact",
    horizon: int = 20,
    *,
    planner=None,
    progress=None,
) -> SimulationResult:
    """Run the closed loop of the paper for every team.

    At every index ``k = 0..steps`` each UAV measures at ``positions[k]`` with its allocated
    sensor, each team's estimate is updated from all its measurements up to ``k``, then (for
    ``k < steps``) the planner moves every UAV to ``positions[k+1]``. Dynamic teams choose
    the sensors of index ``k`` by eq. (21) at ``positions[k]`` with the estimate of ``k-1``.

    Parameters
    ----------
    scenario : Scenario
    steps : int
        Number of planning steps (``steps + 1`` measurement instants).
    mode : {"myopic", "horizon"}
    seed : int, numpy.random.SeedSequence or numpy.random.Generator
        Seeds the measurement noise.
    gradient : {"exact", "finite-difference"}
        Myopic steering gradient (also the horizon mode's fallback).
    horizon : int
        Horizon length H of the horizon mode.
    planner : MyopicPlanner or RecedingHorizonPlanner, optional
        A planner built for ``scenario`` to reuse (its compiled functions and solver).
    progress : callable, optional
        Called as ``progress(k, steps)`` after each index.

    Returns
    -------
    SimulationResult
    """
    steps = _check_steps(steps)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if gradient not in GRADIENTS:
        raise ValueError(f"gradient must be one of {GRADIENTS}, got {gradient!r}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    if planner is None:
        if mode == "myopic":
            planner = MyopicPlanner(scenario, gradient=gradient)
        else:
            from .horizon import RecedingHorizonPlanner

            planner = RecedingHorizonPlanner(scenario, horizon=horizon, gradient=gradient)
    lay = layout_of(scenario)
    teams = scenario.teams
    U, N = lay.n_uavs, lay.n_teams
    noise = scenario.noise
    noise_vec = lay.noise_vector
    cumulative = scenario.information == "cumulative"

    positions = np.zeros((steps + 1, U, 2))
    headings = np.zeros((steps + 1, U))
    sensors_out = np.empty((steps + 1, U), dtype="<U4")
    estimates = np.zeros((steps + 1, N, 2))
    area = np.zeros((steps + 1, N))
    crlb = np.zeros((steps + 1, N))
    inst_area = np.zeros((steps + 1, N))
    inst_crlb = np.zeros((steps + 1, N))
    sq_err = np.zeros((steps + 1, N))
    est_ok = np.zeros((steps + 1, N), dtype=bool)
    plan_time = np.zeros(steps)
    keep_out = np.zeros((steps, U), dtype=bool)
    singular = np.zeros((steps, N), dtype=bool)
    status = np.full(steps, "", dtype=object)
    iterations = np.zeros(steps, dtype=int)
    solver_time = np.zeros(steps)
    fallback = np.zeros(steps, dtype=bool)

    P = np.array(scenario.uav_positions, dtype=float)
    H = np.array(scenario.uav_headings, dtype=float)
    emitters = np.array([team.emitter for team in teams], dtype=float)
    estimate = np.array([team.initial_guess for team in teams], dtype=float)
    estimators = [HybridMLE(noise, team.initial_guess) for team in teams]
    info_true = np.zeros((N, 2, 2))
    info_est = np.zeros((N, 2, 2))
    fixed = [None if team.sensors == "dynamic" else tuple(team.sensors) for team in teams]
    combos = [permissible_combinations(sl.stop - sl.start) if fixed[i] is None else None for i, sl in enumerate(lay.slices)]
    t_start = time.perf_counter()

    for k in range(steps + 1):
        team_sensors = []
        for i, sl in enumerate(lay.slices):
            if fixed[i] is not None:
                kinds = fixed[i]
            else:
                prior = info_est[i] if cumulative else None
                dets = allocation_dets(P[sl], estimate[i], noise, combos[i], prior)
                kinds = combos[i][int(np.argmax(np.where(np.isfinite(dets), dets, -np.inf)))]
            team_sensors.append(kinds)
            values, cov, _ = build_measurement_model(kinds)(P[sl], emitters[i], noise_vec)
            values = np.array(values).ravel()
            z = values + np.linalg.cholesky(np.array(cov)) @ rng.standard_normal(values.shape[0])
            mask = np.array([kd in ANGLE_KINDS for kd in value_kinds(kinds)])
            z[mask] = wrap_angle(z[mask])
            estimators[i].add(Measurement(P[sl], kinds, z))
            est = estimators[i].update()
            estimate[i] = est.position
            est_ok[k, i] = est.success
            info_est[i] = _information_from(est.covariance)
            F = np.array(build_fim(kinds)(P[sl], emitters[i], noise_vec))
            info_true[i] += F
            area[k, i], crlb[k, i] = _info_stats(info_true[i])
            inst_area[k, i], inst_crlb[k, i] = _info_stats(F)
            sensors_out[k, sl] = kinds
        positions[k] = P
        headings[k] = H
        estimates[k] = estimate
        sq_err[k] = np.sum((estimate - emitters) ** 2, axis=1)
        if k < steps:
            # The horizon objective always counts the information gathered so far.
            priors = info_est if (cumulative or mode == "horizon") else np.zeros((N, 2, 2))
            plan = planner._plan(P, H, estimate.copy(), tuple(team_sensors), priors.copy())
            P, H = plan.positions, plan.headings
            plan_time[k] = plan.solve_time
            keep_out[k] = plan.keep_out_active
            singular[k] = plan.singular
            status[k] = getattr(plan, "status", "")
            iterations[k] = getattr(plan, "iterations", 0)
            solver_time[k] = getattr(plan, "solver_time", 0.0)
            fallback[k] = getattr(plan, "fallback", False)
        if progress is not None:
            progress(k, steps)

    metadata = {
        "mode": mode,
        "seed": seed if isinstance(seed, (int, np.integer)) else None,
        "steps": steps,
        "gradient": gradient,
        "horizon": horizon if mode == "horizon" else None,
        "information": scenario.information,
        "wall_time": time.perf_counter() - t_start,
    }
    return SimulationResult(
        positions=positions,
        headings=headings,
        sensors=sensors_out.astype(str),
        estimates=estimates,
        area_1sigma=area,
        squared_error=sq_err,
        crlb_trace=crlb,
        instant_area_1sigma=inst_area,
        instant_crlb_trace=inst_crlb,
        estimator_success=est_ok,
        planning_time=plan_time,
        keep_out_active=keep_out,
        singular=singular,
        solver_status=status.astype(str),
        solver_iterations=iterations,
        solver_time=solver_time,
        fallback=fallback,
        team_of_uav=lay.team_of_uav.copy(),
        emitters=emitters,
        metadata=metadata,
        scenario=scenario,
    )
