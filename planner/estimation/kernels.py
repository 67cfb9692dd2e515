"""Compiled CasADi kernels of the hybrid MLE, built once per sensor combination.

Every kernel takes one measurement record per column: the UAV positions flattened column
major (x_1..x_K, y_1..y_K), the values (m), the whitening matrix ``G = chol(Sigma)^-1``
(lower triangular, so ``G^T G = Sigma^-1``) flattened column major (m*m), and the emitter
(2), broadcast to all columns. Calling a CasADi Function with N columns evaluates it N
times in one call.
"""

from __future__ import annotations

import math
from functools import lru_cache

import casadi as ca

from models._checks import COMPILED_CACHE_SIZE
from models.noise import NOISE_SIZE
from models.sensors import ANGLE_KINDS, measurement_blocks, value_kinds

from .._kernel import BufferedFunction, thread_kernels

# Order of the Taylor summary of the incremental estimator (the cost of the summarised
# measurements is kept as a cubic in the offset from the linearisation point); the next
# order is kept too, to bound the truncation error.
TAYLOR_ORDER = 3

# Every kernel takes one measurement record per column: the UAV positions flattened column
# major (x_1..x_K, y_1..y_K), the values (m), the whitening matrix ``G = chol(Sigma)^-1``
# (lower triangular, so ``G^T G = Sigma^-1``) flattened column major (m*m), and the emitter
# (2), broadcast to all columns. Calling a CasADi Function with N columns evaluates it N
# times in one call.


def _symbols(sensors: tuple[str, ...]):
    K = len(sensors)
    p = ca.SX.sym("uav_positions", 2 * K)
    s = ca.SX.sym("emitter", 2)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    blocks = measurement_blocks(ca.reshape(p, K, 2), s, noise, sensors)
    h = ca.vertcat(*[b.h for b in blocks])
    cov = ca.diagcat(*[b.cov for b in blocks])
    return p, s, noise, h, cov


def _residual_sx(z: ca.SX, h: ca.SX, sensors: tuple[str, ...]) -> ca.SX:
    """``z - h`` with the angle entries wrapped into (-pi, pi]; d e / d s = -d h / d s exactly."""
    d = z - h
    parts = []
    for i, kind in enumerate(value_kinds(sensors)):
        if kind in ANGLE_KINDS:
            # floor has a zero derivative, so the wrap leaves the Jacobian untouched; for a
            # small residual the correction is exactly zero and costs no precision.
            parts.append(d[i] + 2 * math.pi * ca.floor((math.pi - d[i]) / (2 * math.pi)))
        else:
            parts.append(d[i])
    return ca.vertcat(*parts)


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def _build_covariance(sensors: tuple[str, ...]) -> ca.Function:
    """``mle_covariance(uav_positions, covariance_at, noise) -> covariance`` (m*m, column major)."""
    p, c, noise, _, cov = _symbols(sensors)  # the covariance evaluated at the point c
    return ca.Function(
        "mle_covariance", [p, c, noise], [ca.densify(ca.vec(cov))], ["uav_positions", "covariance_at", "noise"], ["covariance"]
    )


def _normal_sx(sensors: tuple[str, ...]):
    p, s, _, h, _ = _symbols(sensors)
    m = h.shape[0]
    z = ca.SX.sym("values", m)
    w = ca.SX.sym("whitening", m * m)
    G = ca.reshape(w, m, m)
    v = G @ _residual_sx(z, h, sensors)  # standardised residuals, independent N(0, 1)
    Jv = G @ ca.jacobian(h, s)
    chi2 = ca.dot(v, v)
    b = Jv.T @ v
    F = Jv.T @ Jv
    return p, s, z, w, v, Jv, chi2, b, F


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def _build_normal_terms(sensors: tuple[str, ...]) -> ca.Function:
    """``mle_normal_terms(uav_positions, values, whitening, emitter) -> terms`` (6).

    ``terms = [e^T W e, b_x, b_y, F_xx, F_xy, F_yy]`` with ``W = Sigma^-1``, ``b = J^T W e``
    (minus half the cost gradient) and ``F = J^T W J`` (the record's Fisher information),
    ``J = dh/ds``.
    """
    p, s, z, w, _, _, chi2, b, F = _normal_sx(sensors)
    terms = ca.vertcat(chi2, b, F[0, 0], F[0, 1], F[1, 1])
    return ca.Function(
        "mle_normal_terms", [p, z, w, s], [ca.densify(terms)], ["uav_positions", "values", "whitening", "emitter"], ["terms"]
    )


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def _build_whitened_terms(sensors: tuple[str, ...]) -> ca.Function:
    """``mle_whitened_terms(uav_positions, values, whitening, emitter) -> terms`` (3 m).

    ``terms = [v; Jv[:, 0]; Jv[:, 1]]``: the standardised residuals ``v = G e`` and their
    Jacobian ``Jv = G dh/ds``, for losses applied to each standardised residual.
    """
    p, s, z, w, v, Jv, _, _, _ = _normal_sx(sensors)
    terms = ca.vertcat(v, Jv[:, 0], Jv[:, 1])
    return ca.Function(
        "mle_whitened_terms", [p, z, w, s], [ca.densify(terms)], ["uav_positions", "values", "whitening", "emitter"], ["terms"]
    )


def _taylor_indices(order: int) -> list[tuple[int, int]]:
    """Multi-indices ``(a, b)`` (a d/dx, b d/dy) in the order :func:`_build_taylor_terms` stacks them."""
    return [(n - j, j) for n in range(order + 1) for j in range(n + 1)]


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def _build_taylor_terms(sensors: tuple[str, ...]) -> ca.Function:
    """``mle_taylor_terms(uav_positions, values, whitening, emitter) -> terms``.

    ``terms`` stacks every partial derivative ``d^(a+b) c / dx^a dy^b`` of the record's cost
    ``c = e^T W e`` up to order ``TAYLOR_ORDER + 1`` (in :func:`_taylor_indices` order), then
    the Fisher information ``[F_xx, F_xy, F_yy]`` and its derivatives by x and by y.
    """
    p, s, z, w, _, _, chi2, _, F = _normal_sx(sensors)
    derivatives = [chi2]
    current = [chi2]
    for _ in range(TAYLOR_ORDER + 1):
        grads = [ca.gradient(c, s) for c in current]
        current = [g[0] for g in grads] + [grads[-1][1]]
        derivatives += current
    fim = ca.vertcat(F[0, 0], F[0, 1], F[1, 1])
    dfim = ca.jacobian(fim, s)
    terms = ca.vertcat(*derivatives, fim, dfim[:, 0], dfim[:, 1])
    return ca.Function(
        "mle_taylor_terms",
        [p, z, w, s],
        [ca.densify(terms)],
        ["uav_positions", "values", "whitening", "emitter"],
        ["terms"],
        {"cse": True},
    )



def _single_kernels(sensors: tuple[str, ...]) -> tuple[BufferedFunction, BufferedFunction]:
    """Buffered ``(covariance, taylor_terms)`` kernels of one record of ``sensors``, one pair per thread (:func:`thread_kernels`)."""
    return thread_kernels("mle", sensors, lambda: (BufferedFunction(_build_covariance(sensors)), BufferedFunction(_build_taylor_terms(sensors))))
