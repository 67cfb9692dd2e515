"""Constant-speed, turn-rate-limited moves and the hard keep-out circle around an emitter estimate.

A UAV flies ``step_length = v T`` per step; its heading changes by at most
``max_turn = turn_rate T`` per step. Turning at the limit every step traces a regular
polygon whose vertices lie on a circle of radius ``turn_radius = L / (2 sin(max_turn / 2))``
centred at ``p + turn_radius * n(psi +/- max_turn / 2)`` (``n`` the left normal). That centre
does not move while the UAV keeps turning at the limit, which gives the keep-out rule below
its guarantee.

Keep-out rule (replacing the projection of paper eq. 20, which breaks the speed and turn
limits): a state ``(p, psi)`` is *safe* for a keep-out circle ``(c, d)`` when one of its two
limit-turn circles lies wholly outside the circle inflated by ``margin``:
``||centre_side - c|| >= d + margin + turn_radius``. From a safe state, turning at the limit
towards that side keeps the UAV on a circle outside the keep-out for ever, so a safe
successor heading always exists. Each step the planner takes the turn-limited heading the
objective asks for if its successor is safe; otherwise the safe admissible heading closest
to the keep-out circle's tangent in the sense of the objective's tangential component.
UAVs pulled towards the emitter therefore slide along the keep-out circle in the direction
the objective prefers, loop outwards where it asks them to reverse, and circle the emitter
(paper Fig. 1c).
"""

from __future__ import annotations

import numpy as np

from models.measure import wrap_angle

# |sin| of the angle from the radial below which the objective's along-circle sense is ignored.
TANGENT_DEADBAND = np.sin(np.deg2rad(1.0))


def unit(headings) -> np.ndarray:
    """Unit vectors ``(..., 2)`` of headings in radians from +x."""
    headings = np.asarray(headings, dtype=float)
    return np.stack([np.cos(headings), np.sin(headings)], axis=-1)


def left_normal(headings) -> np.ndarray:
    """Left normals ``(..., 2)`` of headings."""
    headings = np.asarray(headings, dtype=float)
    return np.stack([-np.sin(headings), np.cos(headings)], axis=-1)


def turn_radius(step_length: float, max_turn: float) -> float:
    """Radius of the circle a UAV traces when it turns at the limit every step, m."""
    return step_length / (2.0 * np.sin(0.5 * max_turn))


def limit_turn(headings, desired, max_turn: float) -> np.ndarray:
    """The headings closest to ``desired`` that turn at most ``max_turn`` from ``headings``."""
    headings = np.asarray(headings, dtype=float)
    delta = np.clip(wrap_angle(np.asarray(desired, dtype=float) - headings), -max_turn, max_turn)
    return wrap_angle(headings + delta)


def advance(positions, headings, step_length: float) -> np.ndarray:
    """Positions after one step of ``step_length`` along ``headings``."""
    return np.asarray(positions, dtype=float) + step_length * unit(headings)


def turn_centres(positions, headings, radius: float, max_turn: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres of the left and right limit-turn circles of states ``(positions, headings)``."""
    positions = np.asarray(positions, dtype=float)
    headings = np.asarray(headings, dtype=float)
    left = positions + radius * left_normal(headings + 0.5 * max_turn)
    right = positions - radius * left_normal(headings - 0.5 * max_turn)
    return left, right


def safety_slack(positions, headings, centres, radii, step_length: float, max_turn: float, margin: float) -> np.ndarray:
    """How far (m) the better limit-turn circle of each state clears its keep-out circle.

    ``>= 0`` means the state is safe. Shapes broadcast: ``positions (..., 2)``,
    ``headings (...)``, ``centres (..., 2)``, ``radii (...)``.
    """
    radius = turn_radius(step_length, max_turn)
    left, right = turn_centres(positions, headings, radius, max_turn)
    clear_left = np.linalg.norm(left - centres, axis=-1)
    clear_right = np.linalg.norm(right - centres, axis=-1)
    return np.maximum(clear_left, clear_right) - (np.asarray(radii) + margin + radius)


def keep_out_step(
    positions,
    headings,
    desired,
    centres,
    radii,
    *,
    step_length: float,
    max_turn: float,
    margin: float,
    commit_band: float | None = None,
    n_candidates: int = 64,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One constant-speed, turn-limited step per UAV that respects its keep-out circle.

    Parameters
    ----------
    positions : (U, 2) array, m
    headings : (U,) array, rad
        Current headings (direction flown into ``positions``).
    desired : (U,) array, rad
        The headings the objective asks for (before the turn limit).
    centres : (U, 2) array, m
        Keep-out centre of each UAV (its team's emitter estimate).
    radii : (U,) array, m
        Keep-out radius of each UAV (its team's hard radius).
    step_length, max_turn, margin : float
        ``v T`` (m), ``turn_rate T`` (rad) and the extra clearance kept for estimate drift (m).
    commit_band : float, optional
        Slack (m) below which a UAV pulled inwards follows the circle rule even where its
        wanted heading is still safe; default two turn diameters. ``0`` applies the rule only
        where the wanted heading is unsafe (for plans that already respect the keep-out).

    Returns
    -------
    new_positions : (U, 2) ndarray
    new_headings : (U,) ndarray
    constrained : (U,) bool ndarray
        True where the keep-out rule chose the heading.
    """
    positions = np.asarray(positions, dtype=float)
    headings = np.asarray(headings, dtype=float)
    centres = np.asarray(centres, dtype=float)
    radii = np.asarray(radii, dtype=float)
    desired = np.broadcast_to(np.asarray(desired, dtype=float), headings.shape)
    wanted = limit_turn(headings, desired, max_turn)
    slack = safety_slack(advance(positions, wanted, step_length), wanted, centres, radii, step_length, max_turn, margin)
    # Inside a band of two turn diameters around the keep-out, a UAV the objective pulls
    # inwards follows the circle rule below even where its wanted heading is still safe:
    # that commits it to a loop once started, instead of dithering outwards.
    band = 4.0 * turn_radius(step_length, max_turn) if commit_band is None else float(commit_band)
    inward = np.sum(unit(desired) * (positions - centres), axis=-1) < 0.0
    ok = (slack >= 0.0) & ~((slack < band) & inward)
    new_headings = wanted.copy()
    bad = np.flatnonzero(~ok)
    if bad.size:
        # Admissible headings of the constrained UAVs, both limits included exactly.
        offsets = np.linspace(-max_turn, max_turn, 2 * (n_candidates // 2) + 1)
        cand = wrap_angle(headings[bad, None] + offsets[None, :])
        cand_pos = positions[bad, None, :] + step_length * unit(cand)
        cand_slack = safety_slack(
            cand_pos, cand, centres[bad, None, :], radii[bad, None], step_length, max_turn, margin
        )
        # Where the wanted heading is unsafe the UAV follows the keep-out circle in the
        # sense of the objective's tangential component (the projection of eq. 20 made
        # speed- and turn-compliant); if that sense is behind it, the closest safe
        # headings turn it outwards through a loop.
        radial = positions[bad] - centres[bad]
        tangent = left_normal(np.arctan2(radial[:, 1], radial[:, 0]))  # counter-clockwise
        along = np.sum(unit(desired[bad]) * tangent, axis=1)
        moving = np.sum(unit(headings[bad]) * tangent, axis=1)
        # Within a degree of straight in (or out), keep the sense it is flying: a reversal
        # costs a loop, and round-off must not trigger one.
        sense = np.where(np.abs(along) > TANGENT_DEADBAND, np.sign(along), np.where(moving >= 0.0, 1.0, -1.0))
        # Aim along the tangent line to the (inflated) keep-out circle on that side: inwards
        # from afar, along the circle once on it.
        rho = np.linalg.norm(radial, axis=1)
        inward = np.arctan2(-radial[:, 1], -radial[:, 0])
        target = inward - sense * np.arcsin(np.minimum(1.0, (radii[bad] + margin) / rho))
        distance = np.abs(wrap_angle(cand - target[:, None]))
        score = np.where(cand_slack >= 0.0, distance, np.inf)
        best = np.argmin(score, axis=1)
        infeasible = ~np.isfinite(score[np.arange(bad.size), best])
        if np.any(infeasible):
            # No safe successor (the estimate jumped towards the UAV): recover as fast as
            # the turn limit allows. Among the waypoints outside the keep-out take the one
            # whose turn circle clears it most; if every waypoint is inside, the farthest out.
            outside = np.linalg.norm(cand_pos - centres[bad, None, :], axis=-1) - radii[bad, None]
            recover = np.where(
                np.any(outside >= 0.0, axis=1),
                np.argmax(np.where(outside >= 0.0, cand_slack, -np.inf), axis=1),
                np.argmax(outside, axis=1),
            )
            best = np.where(infeasible, recover, best)
        new_headings[bad] = cand[np.arange(bad.size), best]
    new_positions = advance(positions, new_headings, step_length)
    return new_positions, new_headings, ~ok
