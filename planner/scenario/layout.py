"""Plain-array views of a scenario that the planners share, and validation of planning inputs."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models._checks import as_fim, as_points, as_sensors

from .model import Scenario


@dataclass(frozen=True, eq=False)
class Layout:
    """Arrays the planners need from a :class:`~planner.scenario.Scenario`, computed once."""

    team_sizes: tuple[int, ...]
    slices: tuple[slice, ...]
    team_of_uav: np.ndarray  # (U,)
    betas: np.ndarray  # (N,)
    hard_radii: np.ndarray  # (N,)
    threat_centers: np.ndarray  # (T, 2)
    threat_kappas: np.ndarray  # (T,)
    noise_vector: np.ndarray  # (5,)
    step_length: float
    max_turn: float  # rad per step
    clearance: float

    @property
    def n_uavs(self) -> int:
        return int(sum(self.team_sizes))

    @property
    def n_teams(self) -> int:
        return len(self.team_sizes)


def layout_of(scenario) -> Layout:
    """The :class:`Layout` of ``scenario``."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario must be a planner.Scenario (see load_scenario), got {type(scenario).__name__} {scenario!r}")
    return Layout(
        team_sizes=tuple(team.n_uavs for team in scenario.teams),
        slices=tuple(scenario.team_slices),
        team_of_uav=scenario.team_of_uav,
        betas=np.array([float(team.beta) for team in scenario.teams]),
        hard_radii=np.array([float(team.hard_radius) for team in scenario.teams]),
        threat_centers=scenario.threat_centers,
        threat_kappas=scenario.threat_kappas,
        noise_vector=scenario.noise.as_vector(),
        step_length=float(scenario.step_length),
        max_turn=float(scenario.max_turn),
        clearance=float(scenario.clearance),
    )


def check_plan_inputs(layout: Layout, uav_positions, uav_headings, emitter_estimates, sensors, fim_prior):
    """Validate the arguments of a ``plan`` call; return them as arrays and per-team sensor tuples."""
    U, N = layout.n_uavs, layout.n_teams
    P = as_points("uav_positions", uav_positions, rows=U)
    try:
        headings = np.array(uav_headings, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"uav_headings must be an array of {U} headings (rad), got {type(uav_headings).__name__} {uav_headings!r}") from exc
    if headings.shape != (U,):
        raise ValueError(f"uav_headings must have shape ({U},), got shape {headings.shape}")
    if not np.isfinite(headings).all():
        raise ValueError(f"uav_headings must be finite, got {headings.tolist()}")
    S = as_points("emitter_estimates", emitter_estimates, rows=N)
    if sensors is None or isinstance(sensors, str) or not hasattr(sensors, "__len__") or len(sensors) != U:
        raise ValueError(f"sensors must name one sensor kind per UAV ({U}), got {sensors!r}")
    team_sensors = _team_sensors(layout.team_sizes, layout.slices, tuple(sensors))
    if fim_prior is None:
        priors = np.zeros((N, 2, 2))
    else:
        try:
            arr = np.array(fim_prior, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"fim_prior must be an ({N}, 2, 2) array, got {type(fim_prior).__name__} {fim_prior!r}") from exc
        if arr.shape != (N, 2, 2):
            raise ValueError(f"fim_prior must have shape ({N}, 2, 2), got shape {arr.shape}")
        priors = np.stack([as_fim(f"fim_prior[{i}]", arr[i]) for i in range(N)])
    d = P - S[layout.team_of_uav]
    ranges = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2)
    if ranges.min() < 1e-6:
        j = int(np.argmin(ranges))
        raise ValueError(f"uav_positions[{j}] coincides with emitter_estimates[{int(layout.team_of_uav[j])}]")
    return P, headings, S, team_sensors, priors


def _team_sensors(sizes: tuple[int, ...], slices, sensors: tuple) -> tuple[tuple[str, ...], ...]:
    """Per-team validated sensor tuples; the valid ones are remembered (a plan call is hot)."""
    try:
        return _TEAM_SENSORS[(sizes, sensors)]
    except (KeyError, TypeError):
        pass
    teams = tuple(as_sensors(tuple(sensors[sl]), sl.stop - sl.start, name=f"sensors of team {i}") for i, sl in enumerate(slices))
    if len(_TEAM_SENSORS) < 4096:
        try:
            _TEAM_SENSORS[(sizes, sensors)] = teams
        except TypeError:  # unhashable kinds: validated, just not remembered
            pass
    return teams


_TEAM_SENSORS: dict = {}
