"""Each team planned by its own NLP while no separation row can couple two teams.

The horizon NLP's objective is a sum over teams (each team's information, range force and
soft factors), and its rows are per UAV (keep-out, zones, threats, area) but for the
separation and node-1 escape rows of pairs. A pair of UAVs of different teams farther apart
than twice the planned reach (``span * v T`` each) plus ``min_separation`` cannot meet its
separation row within the plan, and its soft collision factor (scale ``rho``, tens of
metres) is 1 to machine precision at kilometres. While every such pair is that far apart,
the joint NLP is the sum of one NLP per team, and solving them apart gives the same plans
to the solvers' tolerance, with stage dimensions a team's instead of everyone's:
fatrop's Riccati recursion and the callbacks cost much less per iteration, and a team
that has converged stops iterating while the other goes on.

:class:`TeamSplit` decides per call (with hysteresis: the teams plan apart once every
cross-team gap exceeds :data:`SPLIT_FROM` reaches, and together again once one is within
:data:`JOIN_WITHIN`), keeps one
:class:`~planner.steering.horizon.RecedingHorizonPlanner` per team (built on first use, for
the scenario reduced to that team, the same settings) and merges their plans
(:func:`merged`). Each team's planner keeps its own warm start; switching between the joint
and the split plans starts the side switched to cold. The executed step is certified by the
caller's safety layer, for every UAV, as a joint plan's is; where it fails, only the teams
whose own step fails take the myopic step and start afresh
(:func:`~planner.steering.horizon_certify.failed_teams`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..allocation import out_of

SPLIT_FROM, JOIN_WITHIN = 2.6, 2.2
"""The teams plan apart once every cross-team gap exceeds ``SPLIT_FROM`` reaches, together once one is within ``JOIN_WITHIN``."""


class TeamSplit:
    """Whether the teams plan apart, and their planners (see the module docstring)."""

    def __init__(self, planner):
        self.planner = planner
        lay = planner.layout
        self.team_planners = [None] * lay.n_teams
        # cross[a, b]: UAVs a and b belong to different teams.
        self._cross = lay.team_of_uav[:, None] != lay.team_of_uav[None, :]
        self.active = False

    def applies(self, P) -> bool:
        """Plan the teams apart at positions ``P`` (U, 2)? Updates the state and drops the plans it makes stale."""
        hp = self.planner
        reach = hp.reach
        distances = np.linalg.norm(P[:, None] - P[None], axis=-1)
        gap = float(distances[self._cross].min()) - hp.min_separation
        split = gap > (JOIN_WITHIN if self.active else SPLIT_FROM) * reach
        if split != self.active:
            if split:
                hp._previous = None  # the joint plan is not shifted into the teams' NLPs
            else:
                self.discard_plans()
        self.active = split
        return split

    def team_planner(self, i: int):
        """Team ``i``'s planner: the scenario reduced to that team, the same settings, never split."""
        if self.team_planners[i] is None:
            hp = self.planner
            scenario = hp.scenario
            team = scenario.replace(teams=(scenario.teams[i],), events=())
            self.team_planners[i] = type(hp)(team, **{**hp._settings, "split_teams": False, "guide": False})
        return self.team_planners[i]

    def plan(self, P, headings, S, team_sensors, priors, steps_left=None):
        """Every team's plan from its own planner, merged (:func:`merged`)."""
        hp = self.planner
        plans = [self.plan_team(i, P, headings, S, team_sensors, priors, steps_left) for i in range(hp.layout.n_teams)]
        hp.jit_used = all(p.jit_used for p in self.team_planners)
        return merged(plans, hp.layout, [t.name for t in hp.scenario.teams])

    def plan_team(self, i: int, P, headings, S, team_sensors, priors, steps_left=None):
        """Team ``i``'s plan from its own planner (the arguments are every team's, as :meth:`plan` takes them)."""
        hp = self.planner
        sl = hp.layout.slices[i]
        planner = self.team_planner(i)
        planner.sensors_out = out_of(hp.sensors_out, range(sl.start, sl.stop))
        return planner._plan(P[sl], headings[sl], S[i : i + 1], (team_sensors[i],), priors[i : i + 1], steps_left=steps_left)

    def discard_plans(self, teams=None) -> None:
        """No team planner (of ``teams``, default all) warm-starts from its last plan."""
        for i, p in enumerate(self.team_planners):
            if p is not None and (teams is None or i in teams):
                p.discard_plan()

    def reset(self) -> None:
        self.active = False
        for p in self.team_planners:
            if p is not None:
                p.reset()


def merged(plans, layout, names):
    """One plan for every UAV from the teams' ``plans`` (in team order).

    Positions, headings and the per-UAV flags are the teams' side by side; the trajectories
    too, a team with fewer nodes (``circle_horizon``) padded with NaN. The plan succeeded if
    every team's did and falls back if any team's did (that team's step is then the myopic
    one); iterations, solver times and objectives add up; the status is the teams' common
    one, else each team's, named. ``solver`` is ``"ipopt"`` if any team's plan is IPOPT's.
    """
    U = layout.n_uavs
    nodes = max(p.trajectory.shape[0] for p in plans)
    trajectory = np.full((nodes, U, 2), np.nan)
    heading_trajectory = np.full((nodes, U), np.nan)
    for p, sl in zip(plans, layout.slices):
        trajectory[: p.trajectory.shape[0], sl] = p.trajectory
        heading_trajectory[: p.heading_trajectory.shape[0], sl] = p.heading_trajectory
    statuses = [p.status for p in plans]
    status = statuses[0] if len(set(statuses)) == 1 else " | ".join(f"{n}: {s}" for n, s in zip(names, statuses))
    solvers = {p.solver for p in plans}
    fatrop = [p for p in plans if p.solver == "fatrop"]
    return replace(
        plans[0],
        positions=np.concatenate([p.positions for p in plans]),
        headings=np.concatenate([p.headings for p in plans]),
        trajectory=trajectory,
        heading_trajectory=heading_trajectory,
        success=all(p.success for p in plans),
        status=status,
        solve_time=sum(p.solve_time for p in plans),
        solver_time=sum(p.solver_time for p in plans),
        iterations=int(sum(p.iterations for p in plans)),
        fallback=any(p.fallback for p in plans),
        warm_started=all(p.warm_started for p in plans),
        objective=float(sum(p.objective for p in plans)),
        initial_objective=float(sum(p.initial_objective for p in plans)),
        keep_out_active=np.concatenate([p.keep_out_active for p in plans]),
        singular=np.concatenate([p.singular for p in plans]),
        safety_changed=None,
        unsafe=None,
        solver="ipopt" if "ipopt" in solvers else plans[0].solver,
        jit=bool(fatrop) and all(p.jit for p in fatrop),
        nodes=max(p.nodes for p in plans),
    )
