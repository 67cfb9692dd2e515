"""The recorder: it owns a run's output arrays and fills one row per index and per step."""

from __future__ import annotations

import math

import numpy as np

from ..results import SimulationResult
from .stages import Observation, StepPlan
from .state import LoopState


def info_stats(F: np.ndarray) -> tuple[float, float]:
    """``(pi / sqrt(det F), trace F^-1)`` of a 2 x 2 information matrix; ``inf`` where singular."""
    det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    if not det > 1e-14 * (F[0, 0] + F[1, 1]) ** 2 or not math.isfinite(det):
        return math.inf, math.inf
    return math.pi / math.sqrt(det), (F[0, 0] + F[1, 1]) / det


class Recorder:
    """Every array of a :class:`~planner.results.SimulationResult`, filled as the run goes.

    :meth:`team` records what one team measured and estimated at an index, :meth:`index`
    the state of every UAV at that index, :meth:`step` the outcome of a planning step;
    :meth:`result` packs them.
    """

    def __init__(self, steps: int, n_uavs: int, n_teams: int, first_sensors: np.ndarray):
        T, U, N = steps + 1, n_uavs, n_teams
        self.positions = np.zeros((T, U, 2))
        self.headings = np.zeros((T, U))
        self.sensors = np.empty((T, U), dtype="<U4")
        self.estimates = np.zeros((T, N, 2))
        self.area_1sigma = np.zeros((T, N))
        self.crlb_trace = np.zeros((T, N))
        self.instant_area_1sigma = np.zeros((T, N))
        self.instant_crlb_trace = np.zeros((T, N))
        self.squared_error = np.zeros((T, N))
        self.estimator_success = np.zeros((T, N), dtype=bool)
        self.active = np.ones((T, U), dtype=bool)
        self.measured = np.zeros((T, U), dtype=bool)
        self.can_localize = np.ones((T, N), dtype=bool)
        self.planning_time = np.zeros(steps)
        self.allocation_time = np.zeros(T)
        self.keep_out_active = np.zeros((steps, U), dtype=bool)
        self.singular = np.zeros((steps, N), dtype=bool)
        self.solver_status = np.full(steps, "", dtype=object)
        self.solver_iterations = np.zeros(steps, dtype=int)
        self.solver_time = np.zeros(steps)
        self.fallback = np.zeros(steps, dtype=bool)
        self.unsafe = np.zeros((steps, U), dtype=bool)
        # Row 0 of the allocation before any is made; later rows start as a copy of the one
        # before, so a lost UAV keeps the kind it last had.
        self.sensors[0] = first_sensors

    def begin(self, k: int) -> None:
        """Start index ``k``: the allocation row carries the previous one over."""
        if k:
            self.sensors[k] = self.sensors[k - 1]

    def team(self, k: int, i: int, team, observation: Observation | None) -> None:
        """What team ``i`` allocated, measured and estimated at index ``k``."""
        self.can_localize[k, i] = team.can_localize
        if team.can_localize:
            self.sensors[k, team.uavs] = team.allocated
        if observation is None:
            self.instant_area_1sigma[k, i] = self.instant_crlb_trace[k, i] = math.inf
        else:
            self.measured[k, observation.members] = True
            self.instant_area_1sigma[k, i], self.instant_crlb_trace[k, i] = info_stats(observation.fim)
        self.estimator_success[k, i] = team.estimator_ok
        self.area_1sigma[k, i], self.crlb_trace[k, i] = info_stats(team.info_true)

    def index(self, k: int, loop: LoopState, emitters: np.ndarray) -> None:
        """Every UAV's true state and every team's estimate at index ``k``."""
        self.positions[k] = loop.positions
        self.headings[k] = loop.headings
        estimates = loop.estimates
        self.estimates[k] = estimates
        self.squared_error[k] = np.sum((estimates - emitters) ** 2, axis=1)
        self.active[k] = loop.active

    def step(self, k: int, step: StepPlan) -> None:
        """The outcome of the planning step ``k -> k + 1``."""
        self.keep_out_active[k] = step.keep_out_active
        self.singular[k] = step.singular
        self.solver_status[k] = step.status
        self.solver_iterations[k] = step.iterations
        self.solver_time[k] = step.solver_time
        self.fallback[k] = step.fallback
        self.unsafe[k] = step.unsafe
        self.planning_time[k] = step.plan_time

    def result(self, layout, emitters: np.ndarray, metadata: dict, scenario) -> SimulationResult:
        return SimulationResult(
            positions=self.positions,
            headings=self.headings,
            sensors=self.sensors.astype(str),
            estimates=self.estimates,
            area_1sigma=self.area_1sigma,
            squared_error=self.squared_error,
            crlb_trace=self.crlb_trace,
            instant_area_1sigma=self.instant_area_1sigma,
            instant_crlb_trace=self.instant_crlb_trace,
            estimator_success=self.estimator_success,
            planning_time=self.planning_time,
            allocation_time=self.allocation_time,
            keep_out_active=self.keep_out_active,
            singular=self.singular,
            solver_status=self.solver_status.astype(str),
            solver_iterations=self.solver_iterations,
            solver_time=self.solver_time,
            fallback=self.fallback,
            unsafe=self.unsafe,
            active=self.active,
            measured=self.measured,
            can_localize=self.can_localize,
            team_of_uav=layout.team_of_uav.copy(),
            emitters=emitters,
            metadata=metadata,
            scenario=scenario,
        )
