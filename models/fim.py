"""Hybrid Fisher information matrix (paper eq. 9) as cached, compiled CasADi functions."""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from ._checks import COMPILED_CACHE_SIZE
from ._inputs import team_inputs
from .noise import GAMMA, NOISE_SIZE, SCAN_RATE, SIGMA_AOA, SIGMA_SC, SIGMA_TDOA, NoiseModel
from .sensors import BLOCK_ORDER, measurement_blocks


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


def sensor_masks(sensors) -> np.ndarray:
    """``(K, 3)`` 0/1 membership of each UAV in each kind (columns in :data:`~models.sensors.BLOCK_ORDER`)."""
    kinds = tuple(sensors)
    unknown = sorted(set(kinds) - set(BLOCK_ORDER))
    if unknown:
        raise ValueError(f"unknown sensor kinds {unknown}; expected some of {BLOCK_ORDER}")
    return np.array([[float(k == kind) for kind in BLOCK_ORDER] for k in kinds]).reshape(-1, 3)


def _offset_free(vectors, weights, members) -> ca.SX:
    """``sum w v v^T - (sum w v)(sum w v)^T / sum w`` over the members (0 with none).

    The information of raw observations of variance ``1/w`` and gradient ``v`` that share an
    unknown offset: that of the differences TDOA and SC report (``docs/paper-notes.md``).
    """
    wv = [w * v for w, v in zip(weights, vectors)]
    total_w = ca.sum1(ca.vertcat(*weights))
    total_wv = sum(wv[1:], wv[0])
    outer = sum((a @ v.T for a, v in zip(wv[1:], vectors[1:])), wv[0] @ vectors[0].T)
    # With no member every sum is 0; the guard on the (parameter) count keeps 0/0 out.
    denominator = ca.if_else(ca.sum1(members) > 0.5, total_w, 1.0)
    return outer - total_wv @ total_wv.T / denominator


def masked_fim_sx(P: ca.SX, s: ca.SX, noise: ca.SX, masks: ca.SX) -> ca.SX:
    """Symbolic hybrid FIM with the kinds as inputs: ``masks`` (K, 3), 0/1 per UAV and kind.

    Equal to :func:`hybrid_fim_sx` of the kinds the masks select (tested): AOA is the sum of
    its bearings' information, TDOA and SC the offset-free sums of :func:`_offset_free` (the
    closed forms of ``docs/paper-notes.md``; a kind with one member gives nothing). The
    kinds can then change between calls, or between the nodes of a plan, without a new
    expression.
    """
    K = P.shape[0]
    gamma = noise[GAMMA]
    bearing, sight, w_aoa, w_tdoa, w_sc = [], [], [], [], []
    for j in range(K):
        dx, dy = s[0] - P[j, 0], s[1] - P[j, 1]
        r2 = dx**2 + dy**2
        r = ca.sqrt(r2)
        rg = r**gamma
        bearing.append(ca.vertcat(-dy, dx) / r2)
        sight.append(ca.vertcat(dx, dy) / r)
        w_aoa.append(masks[j, 0] / (noise[SIGMA_AOA] ** 2 * rg))
        w_tdoa.append(masks[j, 1] / (noise[SIGMA_TDOA] ** 2 * rg))
        w_sc.append(masks[j, 2] / ((noise[SCAN_RATE] * noise[SIGMA_SC]) ** 2 * rg))
    aoa = sum((w * g @ g.T for w, g in zip(w_aoa[1:], bearing[1:])), w_aoa[0] * bearing[0] @ bearing[0].T)
    fim = aoa + _offset_free(sight, w_tdoa, masks[:, 1]) + _offset_free(bearing, w_sc, masks[:, 2])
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
