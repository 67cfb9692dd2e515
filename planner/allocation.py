"""Sensor allocation (paper eq. 21, Table I): one sensor per UAV per step, by largest det of the FIM."""

from __future__ import annotations

import itertools
from functools import lru_cache

import casadi as ca
import numpy as np

from models._checks import MIN_UAVS, SENSOR_KINDS, as_fim, as_point, as_points, as_sensors, check_ranges
from models.fim import hybrid_fim_sx
from models.noise import NOISE_SIZE, NoiseModel
from models.sensors import measurement_size

# Table I of the paper, in its order (combination C = 1..9).
TABLE_I = (
    ("SC", "SC", "SC"),
    ("AOA", "AOA", "AOA"),
    ("TDOA", "TDOA", "TDOA"),
    ("SC", "SC", "AOA"),
    ("SC", "AOA", "SC"),
    ("AOA", "SC", "SC"),
    ("TDOA", "TDOA", "AOA"),
    ("TDOA", "AOA", "TDOA"),
    ("AOA", "TDOA", "TDOA"),
)


def is_permissible(sensors: tuple[str, ...]) -> bool:
    """Every kind used contributes information and the step yields at least 2 measurements (NOTES.md)."""
    for kind in SENSOR_KINDS:
        if 0 < sensors.count(kind) < MIN_UAVS[kind]:
            return False
    return measurement_size(sensors) >= 2


def permissible_combinations(n_uavs: int) -> tuple[tuple[str, ...], ...]:
    """Permissible sensor combinations of a team of ``n_uavs``.

    Table I for three UAVs; for other sizes every assignment that :func:`is_permissible`
    accepts, in a fixed order (all one kind first: SC, AOA, TDOA; then by product order).
    """
    if isinstance(n_uavs, bool) or not isinstance(n_uavs, (int, np.integer)):
        raise TypeError(f"n_uavs must be a whole number, got {type(n_uavs).__name__} {n_uavs!r}")
    if n_uavs < 2:
        raise ValueError(f"n_uavs must be >= 2: a team of {n_uavs} UAV cannot localize an emitter with any sensor combination")
    return _combinations(int(n_uavs))


@lru_cache(maxsize=None)
def _combinations(n_uavs: int) -> tuple[tuple[str, ...], ...]:
    if n_uavs == 3:
        return TABLE_I
    order = ("SC", "AOA", "TDOA")
    uniform = [tuple([k] * n_uavs) for k in order]
    rest = [c for c in itertools.product(order, repeat=n_uavs) if c not in uniform]
    return tuple(c for c in uniform + rest if is_permissible(c))


@lru_cache(maxsize=None)
def build_allocation(combinations: tuple[tuple[str, ...], ...]) -> ca.Function:
    """Compiled ``allocation_dets(uav_positions, emitter, noise, fim_prior) -> dets`` of every combination."""
    K = len(combinations[0])
    P = ca.SX.sym("uav_positions", K, 2)
    s = ca.SX.sym("emitter", 2)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    prior = ca.SX.sym("fim_prior", 2, 2)
    dets = []
    for combo in combinations:
        F = prior + hybrid_fim_sx(P, s, noise, combo)
        dets.append(F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0])
    return ca.Function(
        "allocation_dets", [P, s, noise, prior], [ca.vertcat(*dets)], ["uav_positions", "emitter", "noise", "fim_prior"], ["dets"]
    )


def allocation_dets(uav_positions, emitter, noise: NoiseModel, combinations, fim_prior=None) -> np.ndarray:
    """det of ``fim_prior`` plus the hybrid FIM of each combination, ``(C,)``."""
    f = build_allocation(tuple(combinations))
    return np.array(f(uav_positions, emitter, noise.as_vector(), as_fim("fim_prior", fim_prior))).ravel()


def allocate(uav_positions, emitter, noise: NoiseModel, combinations=None, *, fim_prior=None) -> tuple[str, ...]:
    """The permissible sensor combination with the largest det of the hybrid FIM.

    Parameters
    ----------
    uav_positions : (K, 2) array, m
        Where the UAVs will measure.
    emitter : (2,) array, m
        The current emitter estimate.
    noise : NoiseModel
    combinations : sequence of sensor tuples, optional
        Candidates; default :func:`permissible_combinations` of the team size (Table I for 3).
    fim_prior : (2, 2) array, optional
        Information already gathered (cumulative mode): the det of the sum is maximised.

    Returns
    -------
    tuple of str
        The sensor of each UAV. Ties go to the first candidate.

    Notes
    -----
    Paper eq. (21).
    """
    if not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    P = as_points("uav_positions", uav_positions)
    s = as_point("emitter", emitter)
    check_ranges(P, s)
    K = P.shape[0]
    if K < 2:
        raise ValueError(f"uav_positions must hold at least 2 UAVs to localize an emitter, got {K}")
    if combinations is None:
        combos = permissible_combinations(K)
    elif isinstance(combinations, (str, bytes)) or not hasattr(combinations, "__iter__"):
        raise TypeError(f"combinations must be a sequence of sensor combinations, got {type(combinations).__name__} {combinations!r}")
    else:
        combos = tuple(as_sensors(c, K, name=f"combinations[{n}]") for n, c in enumerate(combinations))
        if not combos:
            raise ValueError("combinations must hold at least one sensor combination, got none")
    dets = allocation_dets(P, s, noise, combos, fim_prior)
    dets = np.where(np.isfinite(dets), dets, -np.inf)
    return combos[int(np.argmax(dets))]
