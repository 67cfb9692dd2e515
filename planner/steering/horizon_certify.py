"""What the receding-horizon planner executes: the plan's first step if certified, else the myopic step.

* :func:`myopic_step`: the myopic step that replaces a plan the solver did not give (or
  the safety layer did not certify); :func:`first_node_only` makes it a one-node plan;
* :func:`certified`: a plan whose first step the safety layer
  (:mod:`planner.steering.safety`) certifies, or the certified myopic step, saying so
  (``fallback``, ``status``, ``safety_changed``, ``unsafe``);
* :func:`failed_teams`: where a plan made team by team (``split_teams``) fails as a whole,
  the teams whose own step fails. Only they take the myopic step and lose their warm start;
  the other teams fly their plans. The teams are then too far apart for any pair row of
  the safety layer to couple them (:mod:`planner.steering.horizon_split`), so each team's
  step is judged alone; the mixed step is then certified as a whole, as every step is.
"""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np

log = logging.getLogger("planner.steering.horizon")


def first_node_only(nodes: int, positions, headings) -> tuple[np.ndarray, np.ndarray]:
    """A trajectory (nodes, U, 2) and heading trajectory (nodes, U) of NaN but for ``positions`` and ``headings`` at node 0."""
    trajectory = np.full((nodes, *np.shape(positions)), np.nan)
    trajectory[0] = positions
    heading_traj = np.full((nodes, *np.shape(headings)), np.nan)
    heading_traj[0] = headings
    return trajectory, heading_traj


def myopic_step(myopic, P, headings, S, team_sensors, priors):
    """The myopic planner's step from the current state (the information gathered left out, as the rollout does)."""
    return myopic._plan(P, headings, S, team_sensors, np.zeros_like(priors))


def failed_teams(planner, admissible_alone) -> np.ndarray | None:
    """(N,) bool: the teams whose own first step fails certification, where a split plan failed as a whole.

    ``admissible_alone(i)`` says whether team ``i``'s step is admissible with the other
    planned teams' UAVs left out (asked, not committed). None where every team takes the
    myopic step: the plan was not made team by team, every team's step fails, or every
    team's passes alone (what failed then couples the teams).
    """
    if not planner.planned_apart:
        return None
    failed = np.array([not admissible_alone(i) for i in range(planner.layout.n_teams)])
    return failed if failed.any() and not failed.all() else None


def others_left_out(layout, i: int, active, uavs=None) -> np.ndarray:
    """``active`` without the UAVs of the planned teams other than ``i`` (``layout`` the planner's).

    ``uavs``: where the planner's UAVs stand in ``active`` (default: ``active`` is the planner's own).
    """
    keep = np.asarray(active, dtype=bool).copy()
    others = layout.team_of_uav != i
    keep[others if uavs is None else np.asarray(uavs)[others]] = False
    return keep


def discard_changed(planner, kept, changed, team_of) -> np.ndarray:
    """Drop the warm start of each team whose kept plan the safety layer ``changed``; ``kept`` without its UAVs.

    ``team_of``: each UAV's team in the planner (-1 for a UAV it does not plan).
    """
    teams = np.unique(team_of[kept & changed])
    if teams.size:  # its plan's first step was not flown
        planner.discard_plan(teams)
    return kept & ~np.isin(team_of, teams)


def failure_note(status: str, planner, failed) -> str:
    """The status of a step that failed certification: which teams took the myopic step."""
    if failed is None:
        return f"{status} (failed certification: myopic step)"
    names = ", ".join(planner.scenario.teams[i].name for i in np.flatnonzero(failed))
    return f"{status} (failed certification, {names}: myopic step)"


def certified(planner, plan, P, headings, S, team_sensors, priors, active=None, gps_sigma=None):
    """``plan`` if the safety layer certifies its first step; else the certified myopic step.

    ``planner`` is the :class:`~planner.steering.horizon.RecedingHorizonPlanner` that made
    ``plan``: its myopic planner gives the fallback, and a plan that fails certification is
    discarded (no warm start from it). A plan made team by team keeps the step of every
    team whose own step passes (:func:`failed_teams`).
    """
    safety = planner.myopic.safety
    U = plan.positions.shape[0]
    if not safety.enforcing:  # paper mode: nothing beyond the keep-out to certify; flags only
        safe = safety.certify(P, headings, plan.headings, S, active=active, proposed_positions=plan.positions)
        return replace(plan, safety_changed=safe.changed, unsafe=safe.unsafe)
    if not plan.fallback and safety.admissible(P, headings, plan.headings, S, active=active, gps_sigma=gps_sigma, proposed_positions=plan.positions):
        return replace(plan, safety_changed=np.zeros(U, dtype=bool), unsafe=np.zeros(U, dtype=bool))
    status = plan.status
    trajectory, heading_traj = plan.trajectory.copy(), plan.heading_trajectory.copy()
    kept = np.zeros(U, dtype=bool)
    if not plan.fallback:
        log.info("horizon step failed certification; the certified myopic step instead")
        act = np.ones(U, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        layout = planner.layout
        failed = failed_teams(planner, lambda i: safety.admissible(
            P, headings, plan.headings, S, active=others_left_out(layout, i, act), gps_sigma=gps_sigma,
            proposed_positions=plan.positions, commit=False))
        planner.discard_plan(None if failed is None else np.flatnonzero(failed))
        step = myopic_step(planner.myopic, P, headings, S, team_sensors, priors)
        status = failure_note(status, planner, failed)
        if failed is not None:
            kept = ~failed[layout.team_of_uav]
        mine = ~kept
        plan = replace(plan, positions=np.where(mine[:, None], step.positions, plan.positions),
                       headings=np.where(mine, step.headings, plan.headings),
                       keep_out_active=np.where(mine, step.keep_out_active, plan.keep_out_active),
                       singular=step.singular if failed is None else np.where(failed, step.singular, plan.singular),
                       fallback=True, success=False)
    safe = safety.certify(P, headings, plan.headings, S, active=active, gps_sigma=gps_sigma, proposed_positions=plan.positions)
    kept = discard_changed(planner, kept, safe.changed, planner.layout.team_of_uav)
    first, first_heading = first_node_only(trajectory.shape[0], safe.positions, safe.headings)
    trajectory[:, ~kept], heading_traj[:, ~kept] = first[:, ~kept], first_heading[:, ~kept]
    trajectory[0], heading_traj[0] = safe.positions, safe.headings
    return replace(plan, positions=safe.positions, headings=safe.headings, trajectory=trajectory, heading_trajectory=heading_traj,
                   status=status, safety_changed=safe.changed, unsafe=safe.unsafe)
