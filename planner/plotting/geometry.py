"""What the figures measure in a result: cumulative information, error ellipses, angular gaps, closest approaches, threat clearances."""

from __future__ import annotations

import math

import numpy as np

from models import build_fim

from ..scenario.geometry import point_segment_distance, points_in_polygon, polygon_edges, segment_clearance, segment_segment_distance, signed_distance
from ..steering.safety import chord_separation
from .style import _check_result, _index, _indices, _scenario_of, _team_indices


def cumulative_fim(result, team: int, k: int = -1, *, scenario=None) -> np.ndarray:
    """Fisher information a team gathered over indices ``0..k``, at the TRUE emitter.

    Parameters
    ----------
    result : SimulationResult
    team : int
        Team index (0-based).
    k : int
        Last time index included (negative counts from the end).
    scenario : Scenario, optional
        Default ``result.scenario`` (for the noise model).

    Returns
    -------
    (2, 2) ndarray, 1/m^2
        ``sum_{j <= k} Phi_H(positions[j], sensors[j])`` (paper eq. 9 summed over steps);
        ``pi / sqrt(det)`` of it is ``result.area_1sigma[k, team]``.
    """
    scenario = _scenario_of(_check_result(result), scenario)
    (team,) = _team_indices(result, [team])
    k = _index(result, k)
    uavs = np.flatnonzero(result.team_of_uav == team)
    noise = scenario.noise.as_vector()
    emitter = result.emitters[team]
    measured = getattr(result, "measured", None)
    if measured is None or np.size(measured) == 0:
        measured = np.ones(result.sensors.shape, dtype=bool)
    # Only the UAVs that reported at a step count (faults: lost UAVs, dropouts).
    keys = []
    for j in range(k + 1):
        who = uavs[np.asarray(measured[j, uavs], dtype=bool)]
        keys.append((tuple(int(u) for u in who), tuple(str(kd) for kd in result.sensors[j, who])))
    total = np.zeros((2, 2))
    # Dynamic teams change kinds; group the steps by combination and evaluate each group with
    # one mapped call (columns of P are [x_0 y_0 x_1 y_1 ...] for the mapped steps).
    for who, kinds in sorted(set(keys)):
        if not who:
            continue
        steps = np.array([j for j, key in enumerate(keys) if key == (who, kinds)])
        P = result.positions[steps][:, list(who)]  # (n, K, 2)
        P_cat = np.transpose(P, (1, 0, 2)).reshape(len(who), 2 * steps.size)
        fim = np.array(build_fim(kinds).map(steps.size)(P_cat, emitter, noise))  # (2, 2n)
        total += fim.reshape(2, steps.size, 2).sum(axis=1)
    return 0.5 * (total + total.T)


def error_ellipse(fim, scale: float = 1.0) -> tuple[float, float, float]:
    """The 1-sigma error ellipse of the CRLB ``fim^-1``.

    Parameters
    ----------
    fim : (2, 2) array, 1/m^2
        Positive definite Fisher information.
    scale : float
        Magnification of both semi-axes.

    Returns
    -------
    semi_major, semi_minor : float, m (times ``scale``)
        ``scale * sqrt`` of the eigenvalues of ``fim^-1``; ``pi a b = pi sqrt(det CRLB) scale^2``.
    angle : float, rad
        Direction of the major axis from +x (east), in (-pi/2, pi/2].

    Raises
    ------
    ValueError
        If ``fim`` is not a finite positive definite 2 x 2 matrix.
    """
    F = np.array(fim, dtype=float)
    if F.shape != (2, 2) or not np.all(np.isfinite(F)):
        raise ValueError(f"fim must be a finite (2, 2) matrix, got shape {F.shape}")
    if not (isinstance(scale, (int, float, np.floating)) and math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale!r}")
    F = 0.5 * (F + F.T)
    lam, vec = np.linalg.eigh(F)  # ascending: the smallest information is the major axis
    if not lam[0] > 0:
        raise ValueError(f"fim must be positive definite, got eigenvalues {lam.tolist()}")
    angle = math.atan2(vec[1, 0], vec[0, 0])
    if angle <= -math.pi / 2:
        angle += math.pi
    elif angle > math.pi / 2:
        angle -= math.pi
    return scale / math.sqrt(lam[0]), scale / math.sqrt(lam[1]), angle


def auto_ellipse_scale(semi_major: float, target: float) -> float:
    """A round magnification (1, 2 or 5 times a power of ten) that makes ``semi_major`` (m) about ``target`` (m).

    Rounds down, so the magnified semi-axis lies in ``(target / 2.5, target]``; never below 1.

    >>> auto_ellipse_scale(2.06e-3, 1667.0)
    500000.0
    """
    if not (semi_major > 0 and math.isfinite(semi_major)):
        return 1.0
    want = target / semi_major
    if want <= 1.0:
        return 1.0
    power = 10.0 ** math.floor(math.log10(want))
    mantissa = max(m for m in (1.0, 2.0, 5.0) if m * power <= want * (1 + 1e-12))
    return mantissa * power


def angular_separations(result, team: int, k: int = -1) -> np.ndarray:
    """Angular gaps between a team's UAVs as seen from its TRUE emitter, at index ``k``.

    The UAVs' bearings from the emitter are sorted around the circle; the gaps between
    neighbours (the last one wrapping round) are returned sorted, in degrees. They sum to 360:
    three UAVs 120 degrees apart give ``[120, 120, 120]``; an AOA team at 60 degrees
    ``[60, 60, 240]``; an SC pair on opposite sides with an AOA UAV at 90 degrees ``[90, 90, 180]``.

    Returns
    -------
    (K,) ndarray, deg, ascending
    """
    (team,) = _team_indices(_check_result(result), [team])
    k = _index(result, k)
    uavs = np.flatnonzero(result.team_of_uav == team)
    d = result.positions[k, uavs] - result.emitters[team]
    bearings = np.sort(np.mod(np.degrees(np.arctan2(d[:, 1], d[:, 0])), 360.0))
    if bearings.size < 2:
        return np.array([360.0])
    gaps = np.diff(np.append(bearings, bearings[0] + 360.0))
    return np.sort(gaps)


def _last_quarter(result) -> slice:
    n = result.positions.shape[0]
    return slice(min(n - 1, (3 * (n - 1)) // 4), None)


def mean_bearings(result, team: int, steps=None) -> tuple[np.ndarray, np.ndarray]:
    """Each UAV's circular-mean bearing from its team's TRUE emitter over time, and its spread.

    Parameters
    ----------
    result : SimulationResult
    team : int
        Team index (0-based).
    steps : None, int or slice
        Time indices averaged over (as in :func:`~planner.plotting.plot_trajectories`: an int
        ``k`` is ``0..k``, a slice a slice of ``0..steps``); default the last quarter of the run.

    Returns
    -------
    bearings : (K,) ndarray, deg in [0, 360)
        The direction of the mean of each UAV's unit bearing vectors.
    spread : (K,) ndarray, deg
        Circular standard deviation ``sqrt(-2 ln R)`` of each UAV's bearing (R the length of
        that mean vector): a few degrees for a UAV that loops in place on the hard circle,
        large for one that goes round the emitter.
    """
    (team,) = _team_indices(result, [team])
    ks = _indices(result, _last_quarter(result) if steps is None else steps)
    uavs = np.flatnonzero(result.team_of_uav == team)
    d = result.positions[ks][:, uavs] - result.emitters[team]  # (n, K, 2)
    th = np.arctan2(d[..., 1], d[..., 0])
    c, s = np.cos(th).mean(axis=0), np.sin(th).mean(axis=0)
    length = np.clip(np.hypot(c, s), 1e-300, 1.0)
    return np.mod(np.degrees(np.arctan2(s, c)), 360.0), np.degrees(np.sqrt(-2.0 * np.log(length)))


def mean_angular_separations(result, team: int, steps=None) -> np.ndarray:
    """Angular gaps (deg, ascending) between a team's UAVs' mean bearings over time.

    The geometry a team holds on its hard circle. It differs from the mean of the sorted
    instantaneous gaps of :func:`angular_separations`: sorting before averaging biases the
    smallest gap low and the largest high by about the UAVs' swing (keep-out loops move each
    UAV's bearing back and forth), even when the mean geometry is exact. Meaningful while the
    UAVs hold their stations (small ``spread`` in :func:`mean_bearings`) or go round the
    emitter together as a rigid formation (then every mean vector turns by the same angle).

    Parameters
    ----------
    result : SimulationResult
    team : int
    steps : None, int or slice
        As in :func:`mean_bearings` (default the last quarter of the run).

    Returns
    -------
    (K,) ndarray, deg, ascending, summing to 360

    Notes
    -----
    Three UAVs swinging sinusoidally by +-10 degrees about 120-degree stations, out of phase
    with each other, hold the mean geometry 120, 120, 120 exactly, while their sorted
    instantaneous gaps average to about 106, 120, 134 (``tests/test_plotting.py``).
    """
    bearings, _ = mean_bearings(result, team, steps)
    b = np.sort(bearings)
    if b.size < 2:
        return np.array([360.0])
    return np.sort(np.diff(np.append(b, b[0] + 360.0)))


def threat_clearances(result, scenario=None) -> list[dict]:
    """How close any UAV came to each threat of the scenario.

    Parameters
    ----------
    result : SimulationResult
    scenario : Scenario, optional
        Default ``result.scenario`` (the threats).

    Returns
    -------
    list of dict, one per threat, in the scenario's order
        ``distance`` (m), ``kappa`` (m), ``ratio`` (``distance / kappa``), ``k`` (time
        index), ``uav`` (UAV index, across teams) and ``team`` (0-based).

    Notes
    -----
    The threat factor of paper eq. (19), ``1 - exp(-r / kappa)``, is 0.63 at ``r = kappa``,
    0.86 at ``2 kappa`` and 0.95 at ``3 kappa``: a threat whose closest approach is many
    kappa never shaped a path.
    """
    scenario = _scenario_of(result, scenario)
    out = []
    for threat in scenario.threats:
        d = np.linalg.norm(result.positions - np.asarray(threat.center), axis=-1)  # (T, U)
        k, u = np.unravel_index(int(np.argmin(d)), d.shape)
        dist = float(d[k, u])
        out.append(
            {"distance": dist, "kappa": float(threat.kappa), "ratio": dist / float(threat.kappa),
             "k": int(k), "uav": int(u), "team": int(result.team_of_uav[u])}
        )
    return out


def closest_approach(result, teams: tuple[int, int] | None = None) -> dict:
    """The closest two UAVs of different teams ever came (at the same time index).

    Parameters
    ----------
    result : SimulationResult
    teams : (int, int), optional
        The two teams to compare; default every pair of different teams.

    Returns
    -------
    dict
        ``k`` (time index), ``uavs`` (the two UAV indices), ``distance`` (m),
        ``midpoint`` ((2,) m). ``distance`` is ``inf`` when there is only one team.
    """
    team_of = _check_result(result).team_of_uav
    if teams is not None:
        a, b = _team_indices(result, list(teams))
        if a == b:
            raise ValueError(f"teams must name two different teams, got {teams!r}")
        keep = (team_of == a) | (team_of == b)
    else:
        keep = np.ones(team_of.shape, dtype=bool)
    P = result.positions  # (T, U, 2)
    D = np.linalg.norm(P[:, :, None, :] - P[:, None, :, :], axis=-1)  # (T, U, U)
    other = (team_of[:, None] != team_of[None, :]) & keep[:, None] & keep[None, :]
    D = np.where(other[None], D, np.inf)
    flat = int(np.argmin(D))
    k, u, v = np.unravel_index(flat, D.shape)
    dist = float(D[k, u, v])
    return {
        "k": int(k),
        "uavs": (int(min(u, v)), int(max(u, v))),
        "distance": dist,
        "midpoint": 0.5 * (P[k, u] + P[k, v]),
    }



def separation_series(result) -> np.ndarray:
    """(steps,) closest approach of any two active UAVs over each step, on their chords, m.

    Both UAVs move linearly along their chords (:func:`planner.steering.safety.chord_separation`);
    ``inf`` where fewer than two UAVs are active.
    """
    P = np.asarray(result.positions, dtype=float)
    active = np.asarray(result.active, dtype=bool)
    both = active[:-1] & active[1:]
    out = np.full(P.shape[0] - 1, np.inf)
    for u in range(P.shape[1]):
        for v in range(u + 1, P.shape[1]):
            d = chord_separation(P[:-1, u], P[1:, u], P[:-1, v], P[1:, v])
            out = np.minimum(out, np.where(both[:, u] & both[:, v], d, np.inf))
    return out


def boundary_clearance_series(result, scenario=None) -> dict[str, np.ndarray]:
    """Per step, the closest any active UAV's chord comes to each kind of hard boundary, m (< 0: inside).

    Keys present only for what the scenario has: ``"no-fly zones"``, ``"hard threat circles"``,
    ``"operating area"``; ``"keep-out"`` (each team's circle around its estimate of the
    step) always.
    """
    scenario = _scenario_of(result, scenario)
    P = np.asarray(result.positions, dtype=float)
    active = np.asarray(result.active, dtype=bool)
    moving = active[:-1] & active[1:]
    T = P.shape[0] - 1
    series: dict[str, np.ndarray] = {}

    def worst(name, per_uav):
        series[name] = np.minimum(series.get(name, np.full(T, np.inf)), np.where(moving[:, per_uav[0]], per_uav[1], np.inf))

    for u in range(P.shape[1]):
        P0, P1 = P[:-1, u], P[1:, u]
        for zone in getattr(scenario, "no_fly_zones", ()):
            worst("no-fly zones", (u, segment_clearance(P0, P1, zone.vertices)))
        for threat in scenario.threats:
            if getattr(threat, "hard_radius", None):
                worst("hard threat circles", (u, point_segment_distance(threat.center[None], P0, P1)[0] - threat.hard_radius))
        area = getattr(scenario, "operating_area", None)
        if area is not None:
            A, B = polygon_edges(area)
            gap = segment_segment_distance(P0, P1, A, B).min(axis=1)
            inside = points_in_polygon(P0, area) & points_in_polygon(P1, area)
            worst("operating area", (u, np.where(inside, gap, -np.abs(np.minimum(signed_distance(P0, area), signed_distance(P1, area))))))
        team = int(result.team_of_uav[u])
        S = np.asarray(result.estimates, dtype=float)[:-1, team]
        e = P1 - P0
        t = np.clip(np.sum((S - P0) * e, axis=1) / np.maximum(np.sum(e * e, axis=1), 1e-300), 0.0, 1.0)
        worst("keep-out", (u, np.hypot(*(P0 + t[:, None] * e - S).T) - scenario.teams[team].hard_radius))
    return series
