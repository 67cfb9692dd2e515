"""Hybrid Fisher information matrix (paper eq. 9) as cached, compiled CasADi functions."""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ._checks import COMPILED_CACHE_SIZE
from ._inputs import team_inputs
from .noise import NOISE_SIZE, NoiseModel
from .sensors import measurement_blocks


def block_fim(h: ca.SX, cov: ca.SX, s: ca.SX) -> ca.SX:
    """``J^T Sigma^-1 J`` of one block, with ``J = dh/ds`` from the graph."""
    jac = ca.jacobian(h, s)
    if cov.shape == (1, 1):
        return jac.T @ jac / cov
    return jac.T @ ca.solve(cov, jac)


def hybrid_fim_sx(P: ca.SX, s: ca.SX, noise: ca.SX, sensors: tuple[str, ...]) -> ca.SX:
    """Symbolic hybrid FIM: the sum of the independent blocks' information.

    Parameters
    ----------
    P : SX (K, 2)
        UAV positions, m.
    s : SX (2, 1)
        Emitter position, m.
    noise : SX (5, 1)
        Noise parameters as in :meth:`NoiseModel.as_vector`.
    sensors : tuple of str
        The sensor kind of each UAV.
    """
    fim = ca.SX.zeros(2, 2)
    for block in measurement_blocks(P, s, noise, sensors):
        fim += block_fim(block.h, block.cov, s)
    return 0.5 * (fim + fim.T)


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def build_fim(sensors: tuple[str, ...]) -> ca.Function:
    """Compiled ``hybrid_fim(uav_positions, emitter, noise) -> fim`` for one sensor combination."""
    K = len(sensors)
    P = ca.SX.sym("uav_positions", K, 2)
    s = ca.SX.sym("emitter", 2)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    return ca.Function(
        "hybrid_fim",
        [P, s, noise],
        [hybrid_fim_sx(P, s, noise, sensors)],
        ["uav_positions", "emitter", "noise"],
        ["fim"],
    )


def hybrid_fim(uav_positions, sensors, emitter, noise: NoiseModel) -> np.ndarray:
    """Hybrid Fisher information matrix of one step's measurements.

    Parameters
    ----------
    uav_positions : (K, 2) array, m
        Positions of the team's UAVs, in team order.
    sensors : sequence of {"AOA", "TDOA", "SC"}, length K
        The sensor each UAV reports.
    emitter : (2,) array, m
        Emitter location at which the information is evaluated.
    noise : NoiseModel

    Returns
    -------
    (2, 2) ndarray, 1/m^2

    Notes
    -----
    Paper eq. (9), with the covariances of eqs. (12), (15) and TAES 2012 eq. (17).
    """
    P, s, kinds, noise_vector = team_inputs(uav_positions, sensors, emitter, noise)
    return np.array(build_fim(kinds)(P, s, noise_vector))
