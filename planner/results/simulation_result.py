"""The result of a closed-loop run: every array it produced, its metadata and its scenario."""

from __future__ import annotations

import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .files import read_result, read_result_file, write_result, write_result_file

__all__ = ["SimulationResult", "save_result", "load_result", "save_result_file", "load_result_file"]


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Everything a closed-loop run produced, as plain arrays (U UAVs, N teams, k = 0..steps).

    Attributes
    ----------
    positions : (steps+1, U, 2) ndarray, m
        All UAVs, teams in order, UAVs in team order (true positions; a lost UAV stays where
        it was lost).
    headings : (steps+1, U) ndarray, rad
        ``headings[k]`` is the direction flown into ``positions[k]``.
    sensors : (steps+1, U) ndarray of str
        The sensor allocated to each UAV at index k (a lost UAV keeps its last one; whether
        it actually measured is :attr:`measured`).
    estimates : (steps+1, N, 2) ndarray, m
        Each team's emitter estimate after the measurements up to k.
    area_1sigma : (steps+1, N) ndarray, m^2
        ``pi / sqrt(det)`` of the cumulative Fisher information at the true emitter
        (``inf`` while it is singular).
    squared_error : (steps+1, N) ndarray, m^2
        ``||estimate - emitter||^2``.
    crlb_trace : (steps+1, N) ndarray, m^2
        Trace of the inverse cumulative Fisher information at the true emitter.
    instant_area_1sigma, instant_crlb_trace : (steps+1, N) ndarray, m^2
        The same from the measurement of step k alone (``inf`` where it is singular or
        there was none).
    estimator_success : (steps+1, N) bool ndarray
        Whether the MLE converged at k (if not, the previous estimate was kept; at a step
        without any measurement, the previous step's flag).
    planning_time : (steps,) ndarray, s
        Wall time of each planning call (all teams).
    allocation_time : (steps+1,) ndarray, s
        Wall time of the sensor allocation (eq. 21) at each index, all dynamic teams
        together (0 where no team allocates).
    keep_out_active : (steps, U) bool ndarray
        Steps where the keep-out rule changed a UAV's heading.
    singular : (steps, N) bool ndarray
        Steps where a team's information was singular and its UAVs held their headings
        (also every step at which the team cannot localize at all).
    solver_status : (steps,) ndarray of str
        Horizon mode: IPOPT's return status of each step ("" in myopic mode).
    solver_iterations : (steps,) int ndarray
        Horizon mode: IPOPT iterations (0 in myopic mode).
    solver_time : (steps,) ndarray, s
        Horizon mode: IPOPT wall time (0 in myopic mode).
    fallback : (steps,) bool ndarray
        Horizon mode: steps that fell back to the myopic step (a failed solve, or a first
        step the safety layer did not certify).
    unsafe : (steps, U) bool ndarray
        Steps where the safety layer found no admissible heading for the UAV and it took
        the heading that maximised its worst clearance instead (:mod:`planner.steering.safety`;
        in paper mode, ``min_separation = 0`` and no zones: steps whose chord entered a
        keep-out circle or left no loiter circle clear of it).
    active : (steps+1, U) bool ndarray
        False from the index at which a UAV is lost (``UavLost`` event) on.
    measured : (steps+1, U) bool ndarray
        Whether the UAV's measurement of index k reached its team's estimator (False when
        lost, in a sensor dropout, when the rest of its kind could not measure with it, or
        at a degenerate geometry: the UAV exactly on the emitter or on its estimate).
    can_localize : (steps+1, N) bool ndarray
        Whether the team's remaining UAVs have a permissible sensor combination at k. A team
        that cannot localize keeps its estimate, and its UAVs loiter (turn at the limit).
    team_of_uav : (U,) int ndarray
    emitters : (N, 2) ndarray, m
        The true emitters.
    metadata : dict
        mode, seed, steps, gradient, horizon, information, loss, wall time, the events
        injected (``events``), what the loop did about them (``event_log``: a list of
        ``{"step", "message"}``) and ``held_steps`` (UAV-steps whose plan was not finite
        and whose heading was held instead); in horizon mode also the planner's settings,
        ``jit`` (the last solve ran compiled callbacks) and ``jit_steps`` (the steps whose
        plan did).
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
    allocation_time: np.ndarray
    keep_out_active: np.ndarray
    singular: np.ndarray
    solver_status: np.ndarray
    solver_iterations: np.ndarray
    solver_time: np.ndarray
    fallback: np.ndarray
    unsafe: np.ndarray
    active: np.ndarray
    measured: np.ndarray
    can_localize: np.ndarray
    team_of_uav: np.ndarray
    emitters: np.ndarray
    metadata: dict = field(default_factory=dict)
    scenario: object = None

    # Fields where +inf is a value ("no information yet"); every other number must be finite
    # to be saved, and NaN never is.
    UNBOUNDED_FIELDS = ("area_1sigma", "crlb_trace", "instant_area_1sigma", "instant_crlb_trace")

    # Names of the array fields, in order (what result.npz holds).
    @classmethod
    def array_fields(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls) if f.name not in ("metadata", "scenario"))

    @classmethod
    def expected_shapes(cls, steps: int, n_uavs: int, n_teams: int) -> dict[str, tuple[tuple[int, ...], str]]:
        """Shape and dtype kind (numpy ``dtype.kind``) of every array field of a run of this size."""
        T, S, U, N = steps + 1, steps, n_uavs, n_teams
        shapes = {
            "positions": ((T, U, 2), "f"), "headings": ((T, U), "f"), "sensors": ((T, U), "U"),
            "estimates": ((T, N, 2), "f"), "area_1sigma": ((T, N), "f"), "squared_error": ((T, N), "f"),
            "crlb_trace": ((T, N), "f"), "instant_area_1sigma": ((T, N), "f"), "instant_crlb_trace": ((T, N), "f"),
            "estimator_success": ((T, N), "b"), "planning_time": ((S,), "f"), "allocation_time": ((T,), "f"),
            "keep_out_active": ((S, U), "b"), "unsafe": ((S, U), "b"),
            "singular": ((S, N), "b"), "solver_status": ((S,), "U"), "solver_iterations": ((S,), "i"),
            "solver_time": ((S,), "f"), "fallback": ((S,), "b"), "active": ((T, U), "b"), "measured": ((T, U), "b"),
            "can_localize": ((T, N), "b"), "team_of_uav": ((U,), "i"), "emitters": ((N, 2), "f"),
        }
        assert set(shapes) == set(cls.array_fields())
        return shapes

    def save(self, out_dir) -> None:
        """Write ``result.npz`` and ``result.json`` into ``out_dir`` (see :mod:`planner.results.files`)."""
        write_result(self, out_dir)

    @classmethod
    def load(cls, out_dir) -> "SimulationResult":
        """Read back what :meth:`save` (or ``uavplan run``) wrote into ``out_dir``."""
        return read_result(out_dir, cls)

    @property
    def steps(self) -> int:
        return self.positions.shape[0] - 1

    @property
    def rmse(self) -> np.ndarray:
        """``(steps+1, N)`` root of :attr:`squared_error`, m."""
        return np.sqrt(self.squared_error)

    def time_to_area(self, target_area: float) -> np.ndarray:
        """``(N,)`` first time (s) each team's :attr:`area_1sigma` is at or below ``target_area`` (m^2); ``inf`` if never."""
        dt = float(self.scenario.dt) if self.scenario is not None else 1.0
        below = np.asarray(self.area_1sigma) <= target_area
        first = np.argmax(below, axis=0).astype(float)
        first[~below.any(axis=0)] = np.inf
        return first * dt


def save_result(result: SimulationResult, out_dir: str | os.PathLike) -> Path:
    """Write ``result.npz`` and ``result.json`` into ``out_dir`` (created if needed); returns ``out_dir``."""
    return write_result(result, out_dir)


def load_result(out_dir: str | os.PathLike) -> SimulationResult:
    """Read a result written by :func:`save_result` (or ``uavplan run``): arrays, dtypes, metadata and scenario as saved.

    Raises ``FileNotFoundError`` if ``out_dir`` does not hold ``result.npz`` and
    ``result.json``; :class:`~planner.results.files.ResultFileError` (a ``ValueError``)
    naming the file and the reason if one is damaged, not a uavplan result, or if its arrays
    do not fit the saved scenario (UAV count, team count, step count, dtypes).
    """
    return read_result(out_dir, SimulationResult)


def save_result_file(result: SimulationResult, path: str | os.PathLike, *, with_scenario: bool = False, extra: dict | None = None) -> Path:
    """Write ``result`` as one ``.npz`` holding its arrays and its JSON document (see :func:`planner.results.files.write_result_file`)."""
    return write_result_file(result, path, with_scenario=with_scenario, extra=extra)


def load_result_file(path: str | os.PathLike, scenario=None) -> tuple[SimulationResult, dict]:
    """Read a file written by :func:`save_result_file`: ``(result, extra)``."""
    return read_result_file(path, SimulationResult, scenario=scenario)
