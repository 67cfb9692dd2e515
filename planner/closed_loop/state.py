"""What the closed loop knows between steps: each team's UAVs, sensors, estimate and information.

:class:`TeamState` is one team's knowledge; :class:`LoopState` is the whole loop's (true
positions and headings, which UAVs are active, the planner in force). A lost UAV changes
both: :func:`lose_uav` takes it out of its team (which may re-allocate or stop localizing)
and :meth:`LoopState.replan_without_lost` builds a planner for the UAVs that are left.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..allocation import allocate, first_combination, is_permissible
from ..estimation import HybridMLE
from ..scenario import Team
from ..steering import MyopicPlanner


@dataclass
class TeamState:
    """One team: its remaining UAVs, their sensors, its estimator and what it has gathered.

    Attributes
    ----------
    uavs : (K,) int ndarray
        Scenario-wide indices of the team's active UAVs, in team order.
    dynamic : bool
        Whether the kinds are allocated every step (eq. 21).
    kinds : tuple of str or None
        The fixed kinds of ``uavs`` (None for a dynamic team).
    estimator : HybridMLE
    estimate : (2,) ndarray, m
        The current emitter estimate.
    info_true : (2, 2) ndarray
        Fisher information gathered so far at the true emitter (for ``A_1sigma``).
    info_est : (2, 2) ndarray
        The information the estimator's covariance stands for (the planners' prior).
    can_localize : bool
        Whether the remaining UAVs have a permissible combination.
    estimator_ok : bool
        Whether the last estimator update converged.
    allocated : tuple of str
        The kinds allocated at the current index.
    """

    uavs: np.ndarray
    dynamic: bool
    kinds: tuple[str, ...] | None
    estimator: HybridMLE
    estimate: np.ndarray
    emitter: np.ndarray
    info_true: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    info_est: np.ndarray = field(default_factory=lambda: np.zeros((2, 2)))
    can_localize: bool = True
    estimator_ok: bool = False
    allocated: tuple = ()

    @classmethod
    def start(cls, team: Team, uavs: slice, noise, loss: str, loss_scale: float) -> "TeamState":
        return cls(
            uavs=np.arange(uavs.start, uavs.stop),
            dynamic=team.is_dynamic,
            kinds=None if team.is_dynamic else tuple(team.sensors),
            estimator=HybridMLE(noise, team.initial_guess, loss=loss, loss_scale=loss_scale),
            estimate=np.array(team.initial_guess, dtype=float),
            emitter=np.array(team.emitter, dtype=float),
        )


def lose_uav(state: TeamState, u: int, reported: np.ndarray, noise, prior) -> str:
    """Take UAV ``u`` out of its team; return what became of the team."""
    keep = state.uavs != u
    position = int(np.flatnonzero(~keep)[0])
    state.uavs = state.uavs[keep]
    K = state.uavs.size
    if state.dynamic:
        state.can_localize = K >= 2  # two AOA UAVs localize; one UAV cannot
        if not state.can_localize:
            return f"UAV {u} lost; its dynamic team of {K} UAV(s) cannot localize: estimate held, remaining UAVs loiter"
        return f"UAV {u} lost; its dynamic team re-allocates among {K} UAVs"
    kinds = state.kinds[:position] + state.kinds[position + 1 :]
    if K and is_permissible(kinds):
        state.kinds = kinds
        return f"UAV {u} lost; its team goes on with {kinds}"
    if K < 2:
        state.kinds = kinds
        state.can_localize = False
        return f"UAV {u} lost; the remaining {kinds} cannot localize and no combination of {K} UAV(s) can: estimate held, remaining UAVs loiter"
    try:
        state.kinds = allocate(reported[state.uavs], state.estimate, noise, fim_prior=prior)
    except ValueError:  # a UAV on the estimate: no information to choose by
        state.kinds = first_combination(K)
    return f"UAV {u} lost; the remaining {kinds} cannot localize, the team switches to {state.kinds} (eq. 21)"


def planner_like(planner, scenario):
    """A planner of the same kind and settings as ``planner``, built for ``scenario``."""
    if hasattr(planner, "for_scenario"):
        return planner.for_scenario(scenario)
    # type(planner): a subclass keeps its own behaviour (same constructor assumed).
    if isinstance(planner, MyopicPlanner):
        return type(planner)(scenario, gradient=planner.gradient, delta=planner.delta, keep_out_margin=planner.keep_out_margin)
    raise TypeError(f"cannot rebuild a {type(planner).__name__} for the remaining UAVs")


@dataclass
class LoopState:
    """The closed loop's state between steps.

    Attributes
    ----------
    positions, headings : (U, 2), (U,) ndarray
        True positions (m) and headings (rad) of every UAV.
    active : (U,) bool ndarray
        False once a UAV is lost.
    teams : list of TeamState
    planner : MyopicPlanner or RecedingHorizonPlanner or None
        The planner of the UAVs still planned (None when no team can localize).
    template : planner
        The planner the run started with (its settings rebuild ``planner`` after a loss).
    plan_teams, plan_uavs : int ndarrays
        Which teams and UAVs ``planner`` plans.
    safety : SafetyLayer
        Certifies every executed step (:mod:`planner.steering.safety`).
    full_plan : bool
        ``planner`` plans every UAV (no UAV lost yet).
    """

    scenario: object
    positions: np.ndarray
    headings: np.ndarray
    active: np.ndarray
    teams: list
    planner: object
    template: object
    plan_teams: np.ndarray
    plan_uavs: np.ndarray
    safety: object = None
    full_plan: bool = True
    held_steps: int = 0
    jit_steps: int = 0
    event_log: list = field(default_factory=list)

    @property
    def estimates(self) -> np.ndarray:
        """(N, 2) every team's current estimate."""
        return np.array([team.estimate for team in self.teams])

    def priors(self, use: bool) -> np.ndarray:
        """(N, 2, 2) the estimator information of every team, or zeros where ``use`` is False."""
        if not use:
            return np.zeros((len(self.teams), 2, 2))
        return np.array([team.info_est for team in self.teams])

    def replan_without_lost(self, layout) -> None:
        """Rebuild the planner for the UAVs of the teams that can still localize."""
        teams, team_ids, uavs = [], [], []
        for i, (team, state) in enumerate(zip(self.scenario.teams, self.teams)):
            if not state.can_localize:
                continue
            local = state.uavs - layout.slices[i].start
            # The start positions of the remaining UAVs passed the team's checks once: a subset
            # of them passes again. Only the planner's structure (sizes, betas, radii) matters.
            teams.append(
                Team(
                    emitter=team.emitter,
                    initial_guess=team.initial_guess,
                    uav_positions=team.uav_positions[local],
                    sensors="dynamic" if state.dynamic else state.kinds,
                    beta=team.beta,
                    hard_radius=team.hard_radius,
                    uav_headings=team.uav_headings[local],
                    name=team.name,
                )
            )
            team_ids.append(i)
            uavs.extend(state.uavs.tolist())
        self.full_plan = False
        if not teams:
            self.planner, self.plan_teams, self.plan_uavs = None, np.zeros(0, dtype=int), np.zeros(0, dtype=int)
            return
        reduced = self.scenario.replace(teams=tuple(teams), events=())
        self.planner = planner_like(self.template, reduced)
        self.plan_teams, self.plan_uavs = np.array(team_ids, dtype=int), np.array(uavs, dtype=int)
