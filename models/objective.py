"""The steering objective ``log J_C`` (paper eqs. 8, 10, 19) and its exact gradient.

``log J_C = log det(fim_prior + Phi_H)                       (D-optimality, eqs. 3, 10)
          - log sum_j ||p_j - s||^beta                        (range force, eq. 8)
          + sum_{j,l} log(1 - exp(-||p_j - c_l|| / kappa_l))  (threats, eq. 19)
          + sum_{j<m} log(1 - exp(-||p_j - p_m|| / rho))      (intra-team collisions)
          + sum_{j,q} log(1 - exp(-||p_j - o_q|| / rho))      (other teams' UAVs o_q)``

Working in logs keeps products of tiny factors and ``r**beta`` in range and leaves the
per-UAV normalised gradient of eq. (6) unchanged.
"""

from __future__ import annotations

import math
from functools import lru_cache

import casadi as ca
import numpy as np

from ._checks import COMPILED_CACHE_SIZE, as_fim, as_float, as_point, as_points
from ._inputs import team_inputs
from .fim import hybrid_fim_sx
from .noise import NOISE_SIZE, NoiseModel

# det(F) at or below this fraction of trace(F)^2 is treated as singular (a 1e7 axis ratio).
SINGULAR_RATIO = 1e-14


def log_det_sx(F: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(log det F, det F)`` of a symbolic 2 x 2 matrix."""
    det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    return ca.log(det), det


def _distance(a, b) -> ca.SX:
    return ca.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2)


def _log_clear(distance: ca.SX, scale) -> ca.SX:
    """``log(1 - exp(-distance/scale))``, accurate both near 0 and far away."""
    return ca.log(-ca.expm1(-distance / scale))


def range_force_sx(P: ca.SX, s: ca.SX, beta: ca.SX) -> ca.SX:
    """``log sum_j ||p_j - s||^beta``, as a log-sum-exp so ``r**beta`` never overflows."""
    logs = ca.vertcat(*[ca.log(_distance(P[j, :], s)) for j in range(P.shape[0])])
    return ca.logsumexp(beta * logs)


def soft_factors_sx(P: ca.SX, threat_centers: ca.SX, threat_kappas: ca.SX, other_uavs: ca.SX, clearance) -> ca.SX:
    """Sum of the log threat, intra-team and inter-team collision factors of eq. (19)."""
    K = P.shape[0]
    total = ca.SX(0)
    for j in range(K):
        p = P[j, :]
        for l in range(threat_centers.shape[0]):
            total += _log_clear(_distance(p, threat_centers[l, :]), threat_kappas[l])
        for m in range(j + 1, K):
            total += _log_clear(_distance(p, P[m, :]), clearance)
        for q in range(other_uavs.shape[0]):
            total += _log_clear(_distance(p, other_uavs[q, :]), clearance)
    return total


def log_objective_sx(P, s, noise, sensors, beta, threat_centers, threat_kappas, other_uavs, clearance, fim_prior):
    """Symbolic ``(log J_C, fim_prior + Phi_H)`` for one team."""
    F = fim_prior + hybrid_fim_sx(P, s, noise, sensors)
    logdet, _ = log_det_sx(F)
    value = logdet - range_force_sx(P, s, beta) + soft_factors_sx(P, threat_centers, threat_kappas, other_uavs, clearance)
    return value, F


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def build_log_objective(sensors: tuple[str, ...], n_threats: int, n_other: int) -> ca.Function:
    """Compiled ``log_objective`` with its exact gradient, for one structure.

    Inputs: ``uav_positions`` (K, 2), ``emitter`` (2), ``noise`` (5), ``beta``,
    ``threat_centers`` (n_threats, 2), ``threat_kappas`` (n_threats), ``other_uavs``
    (n_other, 2), ``clearance``, ``fim_prior`` (2, 2). Outputs: ``value``, ``gradient``
    (K, 2), ``det``, ``trace``.
    """
    K = len(sensors)
    P = ca.SX.sym("uav_positions", K, 2)
    s = ca.SX.sym("emitter", 2)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    beta = ca.SX.sym("beta")
    centers = ca.SX.sym("threat_centers", n_threats, 2)
    kappas = ca.SX.sym("threat_kappas", n_threats)
    other = ca.SX.sym("other_uavs", n_other, 2)
    rho = ca.SX.sym("clearance")
    prior = ca.SX.sym("fim_prior", 2, 2)
    value, F = log_objective_sx(P, s, noise, sensors, beta, centers, kappas, other, rho, prior)
    _, det = log_det_sx(F)
    return ca.Function(
        "log_objective",
        [P, s, noise, beta, centers, kappas, other, rho, prior],
        [value, ca.gradient(value, P), det, ca.trace(F)],
        ["uav_positions", "emitter", "noise", "beta", "threat_centers", "threat_kappas", "other_uavs", "clearance", "fim_prior"],
        ["value", "gradient", "det", "trace"],
    )


def as_threats(threats) -> tuple[np.ndarray, np.ndarray]:
    """``threats`` as ``(centers (n, 2), kappas (n,))``; accepts ``(center_xy, kappa)`` pairs or objects with ``center``/``kappa``."""
    if threats is None or isinstance(threats, (str, bytes)) or not hasattr(threats, "__iter__"):
        raise TypeError(f"threats must be a sequence of (center_xy, kappa) pairs, got {type(threats).__name__} {threats!r}")
    centers, kappas = [], []
    for l, threat in enumerate(threats):
        if hasattr(threat, "center") and hasattr(threat, "kappa"):
            center, kappa = threat.center, threat.kappa
        else:
            try:
                center, kappa = threat
            except (TypeError, ValueError) as exc:
                raise TypeError(f"threats[{l}] must be a (center_xy, kappa) pair, got {threat!r}") from exc
        centers.append(as_point(f"threats[{l}] center", center))
        kappas.append(as_float(f"threats[{l}] kappa", kappa, positive=True))
    return np.reshape(np.array(centers, dtype=float), (-1, 2)), np.array(kappas, dtype=float)


def _evaluate(uav_positions, sensors, emitter, noise, beta, threats, other_uavs, clearance, fim_prior):
    P, s, kinds, noise_vector = team_inputs(uav_positions, sensors, emitter, noise)
    beta = as_float("beta", beta, nonnegative=True)
    centers, kappas = as_threats(threats)
    other = as_points("other_uavs", other_uavs, allow_empty=True)
    clearance = as_float("clearance", clearance, positive=True)
    prior = as_fim("fim_prior", fim_prior)
    f = build_log_objective(kinds, centers.shape[0], other.shape[0])
    out = f(P, s, noise_vector, beta, centers, kappas, other, clearance, prior)
    value, grad, det, trace = float(out[0]), np.array(out[1]), float(out[2]), float(out[3])
    singular = not det > SINGULAR_RATIO * trace**2
    return value, grad, singular


def log_objective(
    uav_positions,
    sensors,
    emitter,
    noise: NoiseModel,
    *,
    beta: float = 0.0,
    threats=(),
    other_uavs=(),
    clearance: float = 20.0,
    fim_prior=None,
) -> float:
    """The team's steering objective ``log J_C``.

    Parameters
    ----------
    uav_positions : (K, 2) array, m
    sensors : sequence of {"AOA", "TDOA", "SC"}, length K
    emitter : (2,) array, m
        The emitter estimate the information is evaluated at.
    noise : NoiseModel
    beta : float
        Range-force exponent of eq. (8), ``>= 0``.
    threats : sequence of (center_xy, kappa)
        Threat centres (m) and avoidance parameters kappa (m).
    other_uavs : (M, 2) array, m
        Other teams' UAV positions (inter-team collision terms).
    clearance : float
        Collision clearance rho, m.
    fim_prior : (2, 2) array, optional
        Information already gathered (cumulative mode); zero by default.

    Returns
    -------
    float
        ``log J_C``; ``-inf`` where the information is singular or a UAV sits on a threat or
        another UAV.

    Notes
    -----
    Paper eqs. (8), (10) and (19), in log form.
    """
    value, _, singular = _evaluate(uav_positions, sensors, emitter, noise, beta, threats, other_uavs, clearance, fim_prior)
    if singular or not math.isfinite(value):
        return -math.inf
    return value


def log_objective_gradient(
    uav_positions,
    sensors,
    emitter,
    noise: NoiseModel,
    *,
    beta: float = 0.0,
    threats=(),
    other_uavs=(),
    clearance: float = 20.0,
    fim_prior=None,
) -> np.ndarray:
    """Exact gradient of :func:`log_objective` with respect to ``uav_positions``.

    Returns
    -------
    (K, 2) ndarray, 1/m

    Raises
    ------
    ValueError
        Where the objective is ``-inf`` (singular information, or a UAV on a threat or on
        another UAV): there is no gradient to follow.
    """
    value, grad, singular = _evaluate(uav_positions, sensors, emitter, noise, beta, threats, other_uavs, clearance, fim_prior)
    if singular:
        raise ValueError(
            "the hybrid Fisher information is singular at this geometry (e.g. every UAV "
            "collinear with the emitter, or too few measurements): log det is -inf and has no gradient"
        )
    if not math.isfinite(value) or not np.all(np.isfinite(grad)):
        raise ValueError(
            "log_objective is -inf here (a UAV sits on a threat centre or on another UAV): it has no gradient"
        )
    return grad
