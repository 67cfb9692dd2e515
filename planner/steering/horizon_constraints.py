"""The receding-horizon planner's constraint sets: every keep-out and pair, or those a plan can touch (``"adaptive"``)."""

from __future__ import annotations

import numpy as np

from .horizon_nlp import _all_pairs


def all_constraints(planner) -> tuple:
    """``(keep_uavs, sep_pairs, escape_pairs)`` of ``constraint_set="all"``: every UAV's keep-out, every pair where separation holds."""
    U = planner.layout.n_uavs
    sep = _all_pairs(U) if planner.min_separation > 0 else ()
    return tuple(range(U)), sep, escape_pairs(planner, sep)


def escape_pairs(planner, sep_pairs) -> tuple:
    """The separated pairs whose escape circles node 1 keeps apart: all, where the safety layer checks separation."""
    safety = planner.myopic.safety
    return tuple(sep_pairs) if safety.enforcing and safety.s > 0 else ()


def adaptive_constraints(planner, P, S) -> tuple:
    """The keep-outs and pairs of ``constraint_set="adaptive"``: those the plan can possibly touch.

    Over the planned span a UAV moves at most ``span * v T``; a keep-out or a pair that is
    farther than that (twice that, for a pair) beyond its limit cannot become active. The
    set in force is kept while it covers what is needed (so it rarely changes and the
    solver is rarely rebuilt); otherwise it is recomputed with a 50 % reach margin.
    """
    lay = planner.layout
    reach = planner.reach
    radii = (lay.hard_radii + planner.myopic.keep_out_margin)[lay.team_of_uav]
    to_centre = np.linalg.norm(P - S[lay.team_of_uav], axis=1) - radii
    gaps = np.linalg.norm(P[:, None] - P[None], axis=-1) - planner.min_separation
    pairs = _all_pairs(lay.n_uavs)
    keep_needed = {j for j in range(lay.n_uavs) if to_centre[j] <= reach}
    sep_needed = {(a, b) for a, b in pairs if gaps[a, b] <= 2 * reach} if planner.min_separation > 0 else set()
    if planner._constraints is not None:
        keep, sep, _ = planner._constraints
        if keep_needed <= set(keep) and sep_needed <= set(sep):
            return planner._constraints
    keep = tuple(j for j in range(lay.n_uavs) if to_centre[j] <= 1.5 * reach)
    sep = tuple((a, b) for a, b in pairs if gaps[a, b] <= 3.0 * reach) if planner.min_separation > 0 else ()
    return keep, sep, escape_pairs(planner, sep)
