"""Symbolic measurement functions and noise covariances of AOA, TDOA and SC sensors.

Everything here builds CasADi SX expressions from symbolic UAV positions ``P`` (K x 2),
emitter ``s`` (2 x 1) and the noise vector of :meth:`NoiseModel.as_vector`. Numbers go in
later, through the compiled functions of :mod:`models.fim`, :mod:`models.objective` and
:mod:`models.measure`.

Conventions (``docs/paper-notes.md``): ``d_j = s - p_j``, bearing ``theta_j = atan2(d_j)``;
TDOA reference = the first TDOA UAV in team order; an SC measurement is the signed, wrapped
angle between consecutive SC UAVs in team order, ``alpha_m = wrap(theta_{m+1} - theta_m)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from .noise import GAMMA, SCAN_RATE, SIGMA_AOA, SIGMA_SC, SIGMA_TDOA

# Measurement blocks are stacked in this order wherever they are concatenated.
BLOCK_ORDER = ("AOA", "TDOA", "SC")
# Kinds whose measurements are angles (residuals and differences must be wrapped).
ANGLE_KINDS = frozenset({"AOA", "SC"})


@dataclass(frozen=True)
class Block:
    """One sensor kind's measurements: symbolic values ``h`` (n x 1) and covariance ``cov`` (n x n)."""

    kind: str
    uavs: tuple[int, ...]
    h: ca.SX
    cov: ca.SX


def uav_indices(sensors: tuple[str, ...], kind: str) -> tuple[int, ...]:
    """Indices, in team order, of the UAVs that carry ``kind``."""
    return tuple(j for j, k in enumerate(sensors) if k == kind)


def measurement_size(sensors: tuple[str, ...]) -> int:
    """Number of scalar measurements one step of ``sensors`` yields."""
    n_aoa = sensors.count("AOA")
    n_tdoa = sensors.count("TDOA")
    n_sc = sensors.count("SC")
    return n_aoa + max(n_tdoa - 1, 0) + max(n_sc - 1, 0)


def value_kinds(sensors: tuple[str, ...]) -> tuple[str, ...]:
    """The kind of each stacked measurement value, in :data:`BLOCK_ORDER`."""
    out: list[str] = []
    for kind in BLOCK_ORDER:
        n = sensors.count(kind)
        out += [kind] * (n if kind == "AOA" else max(n - 1, 0))
    return tuple(out)


def _offsets(P: ca.SX, s: ca.SX, uavs: tuple[int, ...]) -> list[tuple[ca.SX, ca.SX]]:
    return [(s[0] - P[j, 0], s[1] - P[j, 1]) for j in uavs]


def _range(d: tuple[ca.SX, ca.SX]) -> ca.SX:
    return ca.sqrt(d[0] ** 2 + d[1] ** 2)


def aoa_block(P: ca.SX, s: ca.SX, noise: ca.SX, uavs: tuple[int, ...]) -> Block:
    """AOA bearings ``theta_j`` and ``Sigma_A = sigma_A^2 diag(r_j^gamma)`` (eqs. 11-12)."""
    ds = _offsets(P, s, uavs)
    h = ca.vertcat(*[ca.atan2(d[1], d[0]) for d in ds])
    var = ca.vertcat(*[noise[SIGMA_AOA] ** 2 * _range(d) ** noise[GAMMA] for d in ds])
    return Block("AOA", uavs, h, ca.diag(var))


def tdoa_block(P: ca.SX, s: ca.SX, noise: ca.SX, uavs: tuple[int, ...]) -> Block:
    """Range differences ``r_j - r_1`` and eq. (15) covariance with the shared reference."""
    ranges = [_range(d) for d in _offsets(P, s, uavs)]
    h = ca.vertcat(*[r - ranges[0] for r in ranges[1:]])
    n = len(ranges) - 1
    ref = ranges[0] ** noise[GAMMA]
    own = ca.vertcat(*[r ** noise[GAMMA] for r in ranges[1:]])
    cov = noise[SIGMA_TDOA] ** 2 * (ref * ca.SX.ones(n, n) + ca.diag(own))
    return Block("TDOA", uavs, h, cov)


def sc_block(P: ca.SX, s: ca.SX, noise: ca.SX, uavs: tuple[int, ...]) -> Block:
    """Signed subtended angles of consecutive SC UAVs and the tridiagonal covariance.

    ``alpha_m = atan2(d_m x d_{m+1}, d_m . d_{m+1})`` equals ``wrap(theta_{m+1} - theta_m)``
    and is smooth through 0 and pi, where the paper's ``acos`` form is 0/0. Consecutive angles
    share one UAV's timing noise with opposite signs (TAES 2012 eq. 17).
    """
    ds = _offsets(P, s, uavs)
    h = ca.vertcat(
        *[
            ca.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])
            for a, b in zip(ds[:-1], ds[1:])
        ]
    )
    n = len(ds) - 1
    rg = [_range(d) ** noise[GAMMA] for d in ds]
    scale = noise[SCAN_RATE] ** 2 * noise[SIGMA_SC] ** 2
    cov = ca.SX.zeros(n, n)
    for m in range(n):
        cov[m, m] = rg[m] + rg[m + 1]
        if m + 1 < n:
            cov[m, m + 1] = -rg[m + 1]
            cov[m + 1, m] = -rg[m + 1]
    return Block("SC", uavs, h, scale * cov)


_BUILDERS = {"AOA": aoa_block, "TDOA": tdoa_block, "SC": sc_block}


def measurement_blocks(P: ca.SX, s: ca.SX, noise: ca.SX, sensors: tuple[str, ...]) -> list[Block]:
    """The blocks that ``sensors`` yields, in :data:`BLOCK_ORDER`; kinds too few to measure are skipped."""
    blocks = []
    for kind in BLOCK_ORDER:
        uavs = uav_indices(sensors, kind)
        if len(uavs) >= (1 if kind == "AOA" else 2):
            blocks.append(_BUILDERS[kind](P, s, noise, uavs))
    return blocks
