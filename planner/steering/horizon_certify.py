"""What the receding-horizon planner executes: the plan's first step if certified, else the myopic step.

* :func:`myopic_step`: the myopic step that replaces a plan the solver did not give (or
  the safety layer did not certify); :func:`first_node_only` makes it a one-node plan;
* :func:`certified`: a plan whose first step the safety layer
  (:mod:`planner.steering.safety`) certifies, or the certified myopic step, saying so
  (``fallback``, ``status``, ``safety_changed``, ``unsafe``).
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


def certified(planner, plan, P, headings, S, team_sensors, priors, active=None, gps_sigma=None):
    """``plan`` if the safety layer certifies its first step; else the certified myopic step.

    ``planner`` is the :class:`~planner.steering.horizon.RecedingHorizonPlanner` that made
    ``plan``: its myopic planner gives the fallback, and a plan that fails certification is
    discarded (no warm start from it).
    """
    safety = planner.myopic.safety
    U = plan.positions.shape[0]
    if not safety.enforcing:  # paper mode: nothing beyond the keep-out to certify; flags only
        safe = safety.certify(P, headings, plan.headings, S, active=active, proposed_positions=plan.positions)
        return replace(plan, safety_changed=safe.changed, unsafe=safe.unsafe)
    if not plan.fallback and safety.admissible(P, headings, plan.headings, S, active=active, gps_sigma=gps_sigma, proposed_positions=plan.positions):
        return replace(plan, safety_changed=np.zeros(U, dtype=bool), unsafe=np.zeros(U, dtype=bool))
    status = plan.status
    if not plan.fallback:
        log.info("horizon step failed certification; the certified myopic step instead")
        planner.discard_plan()
        step = myopic_step(planner.myopic, P, headings, S, team_sensors, priors)
        status = f"{status} (failed certification: myopic step)"
        plan = replace(plan, positions=step.positions, headings=step.headings, keep_out_active=step.keep_out_active,
                       singular=step.singular, fallback=True, success=False)
    safe = safety.certify(P, headings, plan.headings, S, active=active, gps_sigma=gps_sigma, proposed_positions=plan.positions)
    trajectory, heading_traj = first_node_only(plan.trajectory.shape[0], safe.positions, safe.headings)
    return replace(plan, positions=safe.positions, headings=safe.headings, trajectory=trajectory, heading_trajectory=heading_traj,
                   status=status, safety_changed=safe.changed, unsafe=safe.unsafe)
