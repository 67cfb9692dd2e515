"""Hybrid maximum-likelihood estimation of an emitter from AOA, TDOA and SC measurements.

The estimator minimises the hybrid cost of paper eq. (22),
``J(s) = sum_k e_k(s)^T Sigma_k^-1 e_k(s)``, ``e_k = z_k - h_k(s)``, over the emitter ``s``
(eq. 23), by Gauss-Newton with Levenberg-Marquardt damping. Angle residuals (AOA bearings,
SC subtended angles) are wrapped into (-pi, pi]. As in the paper, the covariances
``Sigma_k`` are fixed: they are evaluated once, at a guess of the emitter, not at the unknown.

Two entry points share one solver core:

* :func:`hybrid_mle`, the batch estimate from a list of :class:`models.Measurement` records;
* :class:`HybridMLE`, the incremental estimator of the closed loop (``add`` a step's
  measurements, ``update`` the estimate), whose cost per update stays bounded as the number
  of stored measurements grows, while its estimate equals the batch one to a stated
  tolerance (see :class:`HybridMLE`).

Residuals and Jacobians come from the symbolic models of :mod:`models.sensors`, compiled
once per sensor combination into CasADi functions that are evaluated on all the stored
measurements of that combination in one call (columns are instances). The incremental
estimator keeps the measurements it has seen as a Taylor polynomial of their cost about a
linearisation point, with a computed bound on what that truncation does to the estimate,
and re-expands every record when the bound would be exceeded.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, NamedTuple

import casadi as ca
import numpy as np

from models._checks import MIN_RANGE, as_float, as_point, as_points
from models.measure import Measurement
from models.noise import NOISE_SIZE, NoiseModel
from models.sensors import ANGLE_KINDS, measurement_blocks, value_kinds

from ._kernel import BufferedFunction

__all__ = [
    "LOSSES",
    "EmitterEstimate",
    "HybridMLE",
    "fisher_information",
    "hybrid_mle",
]

logger = logging.getLogger(__name__)

LOSSES = ("l2", "huber", "cauchy")

# det(F) at or below this fraction of trace(F)^2 counts as singular information (an error
# ellipse with an axis ratio above 1e7), as in models.objective.
SINGULAR_RATIO = 1e-14

# Order of the Taylor summary of the incremental estimator (the cost of the summarised
# measurements is kept as a cubic in the offset from the linearisation point); the next
# order is kept too, to bound the truncation error.
TAYLOR_ORDER = 3

_EPS = np.finfo(float).eps


# --------------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class EmitterEstimate:
    """Result of one maximum-likelihood solve.

    Attributes
    ----------
    position : (2,) ndarray, m
        The estimate; on failure, the initial guess (the previous estimate). Never NaN.
    covariance : (2, 2) ndarray, m^2
        Inverse of the Fisher information ``sum_k J_k^T Sigma_k^-1 J_k`` at ``position``
        (with a robust loss, of the IRLS-weighted information). Filled with ``inf`` when the
        information is singular or not finite; never NaN.
    success : bool
        Whether the solve converged to a point with regular information.
    iterations : int
        Gauss-Newton / Levenberg-Marquardt iterations taken (rejected trial steps count).
    cost : float
        The cost of eq. (22) at ``position`` (a chi-square-like number, dimensionless; with
        a robust loss the sum of the per-measurement losses).
    message : str
        Why the solve stopped.
    """

    position: np.ndarray
    covariance: np.ndarray
    success: bool
    iterations: int
    cost: float
    message: str

    def __post_init__(self) -> None:
        for name, shape in (("position", (2,)), ("covariance", (2, 2))):
            arr = np.array(getattr(self, name), dtype=float)
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "success", bool(self.success))
        object.__setattr__(self, "iterations", int(self.iterations))
        object.__setattr__(self, "cost", float(self.cost))


# --------------------------------------------------------------------------- compiled kernels
#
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


@lru_cache(maxsize=None)
def _build_covariance(sensors: tuple[str, ...]) -> ca.Function:
    """``mle_covariance(uav_positions, covariance_at, noise) -> covariance`` (m*m, column major)."""
    K = len(sensors)
    p = ca.SX.sym("uav_positions", 2 * K)
    c = ca.SX.sym("covariance_at", 2)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    blocks = measurement_blocks(ca.reshape(p, K, 2), c, noise, sensors)
    cov = ca.diagcat(*[b.cov for b in blocks])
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


@lru_cache(maxsize=None)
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


@lru_cache(maxsize=None)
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


@lru_cache(maxsize=None)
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


# --------------------------------------------------------------------------- input checks


def _check_noise(noise) -> NoiseModel:
    if not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    return noise


def _check_measurements(measurements) -> list[Measurement]:
    if isinstance(measurements, Measurement):
        raise TypeError("measurements must be a sequence of Measurement records, got a single Measurement")
    if not isinstance(measurements, Sequence) and not isinstance(measurements, np.ndarray):
        try:
            measurements = list(measurements)
        except TypeError as exc:
            raise TypeError(
                f"measurements must be a sequence of Measurement records, got {type(measurements).__name__}"
            ) from exc
    measurements = list(measurements)
    if not measurements:
        raise ValueError("measurements must hold at least one Measurement, got an empty sequence")
    for k, item in enumerate(measurements):
        if not isinstance(item, Measurement):
            raise TypeError(f"measurements[{k}] must be a models.Measurement, got {type(item).__name__}")
    return measurements


def _check_loss(loss, loss_scale) -> tuple[str, float]:
    if not isinstance(loss, str) or loss.lower() not in LOSSES:
        raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
    return loss.lower(), as_float("loss_scale", loss_scale, positive=True)


def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)


def _covariance_points(covariance_at, n: int, default: np.ndarray) -> np.ndarray:
    """``covariance_at`` as an (n, 2) array of per-measurement points."""
    if covariance_at is None:
        return np.tile(default, (n, 1))
    try:
        arr = np.asarray(covariance_at, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"covariance_at must be a (2,) point or an ({n}, 2) array, got {covariance_at!r}") from exc
    if arr.shape == (2,):
        return np.tile(as_point("covariance_at", arr), (n, 1))
    return as_points("covariance_at", arr, rows=n)


# --------------------------------------------------------------------------- measurement store


class _Group:
    """The stored measurements of one sensor combination, one column per record."""

    def __init__(self, sensors: tuple[str, ...]):
        self.sensors = sensors
        self.K = len(sensors)
        self.m = len(value_kinds(sensors))
        self.n = 0
        self._P = np.empty((2 * self.K, 8))
        self._Z = np.empty((self.m, 8))
        self._G = np.empty((self.m * self.m, 8))

    def append(self, p: np.ndarray, z: np.ndarray, w: np.ndarray) -> None:
        if self.n == self._P.shape[1]:
            grow = lambda a: np.concatenate([a, np.empty_like(a)], axis=1)  # noqa: E731
            self._P, self._Z, self._G = grow(self._P), grow(self._Z), grow(self._G)
        self._P[:, self.n] = p
        self._Z[:, self.n] = z
        self._G[:, self.n] = w
        self.n += 1

    def columns(self, start: int = 0, stop: int | None = None):
        stop = self.n if stop is None else stop
        return self._P[:, start:stop], self._Z[:, start:stop], self._G[:, start:stop]

    def min_range(self, start: int, stop: int, point: np.ndarray) -> float:
        P = self._P[:, start:stop]
        if P.shape[1] == 0:
            return math.inf
        return float(np.hypot(P[: self.K] - point[0], P[self.K :] - point[1]).min())


def _flat_positions(measurement: Measurement) -> np.ndarray:
    return np.asarray(measurement.uav_positions, dtype=float).T.ravel()


def _whitening_for(
    measurements: Sequence[Measurement], points: np.ndarray, noise: NoiseModel, *, name: str, offset: int = 0
) -> list[np.ndarray]:
    """Whitening matrix ``chol(Sigma_k)^-1`` (m*m, column major) of each record, ``Sigma_k`` at ``points[k]``."""
    by_kind: dict[tuple[str, ...], list[int]] = {}
    for k, meas in enumerate(measurements):
        by_kind.setdefault(meas.sensors, []).append(k)
    out: list[np.ndarray | None] = [None] * len(measurements)
    nvec = noise.as_vector()
    for sensors, idx in by_kind.items():
        P = np.stack([_flat_positions(measurements[k]) for k in idx], axis=1)
        C = points[idx].T
        K = len(sensors)
        ranges = np.hypot(P[:K] - C[0], P[K:] - C[1])
        if np.any(ranges < MIN_RANGE):
            col, = np.flatnonzero(ranges.min(axis=0) < MIN_RANGE)[:1]
            k = idx[col]
            raise ValueError(
                f"{name} point {points[k].tolist()} coincides with a UAV of measurements[{k + offset}]: "
                f"the noise covariance there is singular"
            )
        m = len(value_kinds(sensors))
        cov = np.array(_build_covariance(sensors)(P, C, nvec)).T.reshape(-1, m, m)
        try:
            chol = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError as exc:
            raise ValueError(f"{name}: the noise covariance of a measurement is not positive definite") from exc
        eye = np.broadcast_to(np.eye(m), cov.shape)
        G = np.linalg.solve(chol, eye)
        for col, k in enumerate(idx):
            out[k] = G[col].T.ravel()
    return out  # type: ignore[return-value]


# --------------------------------------------------------------------------- losses


def _loss_weights(chi2: np.ndarray, loss: str, scale: float) -> tuple[np.ndarray, float]:
    """IRLS weights ``rho'(v^2)`` and total loss ``sum rho(v^2)`` of standardised residuals, ``chi2 = v^2``."""
    if loss == "l2":
        return np.ones_like(chi2), float(chi2.sum())
    d = np.sqrt(np.maximum(chi2, 0.0))
    if loss == "huber":
        inside = d <= scale
        weights = np.where(inside, 1.0, scale / np.maximum(d, scale))
        rho = np.where(inside, chi2, 2 * scale * d - scale**2)
        return weights, float(rho.sum())
    ratio = chi2 / scale**2
    return 1.0 / (1.0 + ratio), float(scale**2 * np.log1p(ratio).sum())


# --------------------------------------------------------------------------- solver core


class _Normal(NamedTuple):
    """Cost and normal equations at a point: ``cost(s + d) ~ cost - 2 b.d + d.F d``."""

    cost: float
    b: np.ndarray
    F: np.ndarray


def _fim_from(terms: np.ndarray) -> np.ndarray:
    return np.array([[terms[0], terms[1]], [terms[1], terms[2]]])


def _is_regular(F: np.ndarray) -> bool:
    if not np.all(np.isfinite(F)):
        return False
    tr = F[0, 0] + F[1, 1]
    det = F[0, 0] * F[1, 1] - F[0, 1] * F[1, 0]
    return bool(tr > 0 and det > SINGULAR_RATIO * tr * tr)


def _covariance_of(F: np.ndarray | None) -> np.ndarray:
    if F is None or not _is_regular(F):
        return np.full((2, 2), np.inf)
    cov = np.linalg.inv(F)
    return 0.5 * (cov + cov.T)


class _Solve(NamedTuple):
    position: np.ndarray
    normal: _Normal | None
    success: bool
    iterations: int
    message: str


# Below this Mahalanobis length the Gauss-Newton step is taken without a cost check: near
# the optimum the cost change of a step (its square) drowns in the round-off of the
# residuals (a TDOA range difference of 20 km ranges is known to ~1e-11 m), while the step
# itself, computed from the gradient, is still accurate to ~1e-10 sigma.
TRUSTED_STEP = 1e-3


def _gauss_newton(evaluate: Callable[[np.ndarray], _Normal | None], s0: np.ndarray, max_iter: int, xtol: float) -> _Solve:
    """Levenberg-Marquardt on ``evaluate`` from ``s0``.

    Converged when the Gauss-Newton step is below ``xtol`` in the metric of the information
    (the step relative to the estimate's standard deviation), below a few ulps of the
    position, or when steps shorter than ``TRUSTED_STEP`` stop shrinking (the round-off
    floor). Longer steps must decrease the cost, with Levenberg-Marquardt damping if not.
    """
    s = np.array(s0, dtype=float)
    cur = evaluate(s)
    if cur is None:
        return _Solve(s, None, False, 0, "cost or Jacobian not finite at the initial guess")
    lam = 0.0
    last_trusted = math.inf
    it = 0
    while it < max_iter:
        it += 1
        F, b = cur.F, cur.b
        if not _is_regular(F):
            return _Solve(s, cur, False, it, "singular Fisher information: the measurements do not fix the emitter")
        step = np.linalg.solve(F, b)
        if not np.all(np.isfinite(step)):
            return _Solve(s, cur, False, it, "non-finite Gauss-Newton step")
        mahal = math.sqrt(max(float(step @ F @ step), 0.0))
        step_norm = float(np.hypot(*step))
        if mahal <= xtol or step_norm <= 8 * _EPS * (1.0 + float(np.hypot(*s))):
            return _Solve(s + step, cur, True, it, "converged: step below tolerance")
        if mahal <= TRUSTED_STEP:
            if step_norm >= 0.5 * last_trusted:
                return _Solve(s + step, cur, True, it, "converged: step at the round-off floor")
            trial = evaluate(s + step)
            if trial is None:
                return _Solve(s, cur, False, it, "cost or Jacobian not finite near the optimum")
            s, cur, last_trusted, lam = s + step, trial, step_norm, 0.0
            continue
        last_trusted = math.inf
        if lam > 0.0:
            step = np.linalg.solve(F + lam * np.diag(np.diag(F)), b)
        trial = evaluate(s + step)
        if trial is not None and trial.cost <= cur.cost:
            s, cur = s + step, trial
            lam = 0.0 if lam < 1e-6 else lam / 10.0
        else:
            lam = max(10.0 * lam, 1e-4)
            if lam > 1e16:
                return _Solve(s, cur, False, it, "no step decreases the cost")
    return _Solve(s, cur, False, it, f"no convergence in max_iter={max_iter} iterations")


def _finish(res: _Solve, s0: np.ndarray, eval0: _Normal | None) -> EmitterEstimate:
    """Turn a solve into an estimate; a failure returns the initial guess, never NaN."""
    if res.success and res.normal is not None and np.all(np.isfinite(res.position)) and _is_regular(res.normal.F):
        return EmitterEstimate(res.position, _covariance_of(res.normal.F), True, res.iterations, res.normal.cost, res.message)
    message = res.message if not res.success else "singular Fisher information at the estimate"
    F0 = eval0.F if eval0 is not None else None
    cost0 = eval0.cost if eval0 is not None and math.isfinite(eval0.cost) else math.inf
    return EmitterEstimate(s0, _covariance_of(F0), False, res.iterations, cost0, message)


# --------------------------------------------------------------------------- exact evaluation


def _make_exact_evaluator(groups: Sequence[tuple[_Group, int, int]], loss: str, scale: float):
    """Cost and normal equations of the records ``group[start:stop]``, each evaluated exactly."""
    groups = [g for g in groups if g[2] > g[1]]

    def evaluate(s: np.ndarray) -> _Normal | None:
        tot = np.zeros(6)
        for group, start, stop in groups:
            P, Z, G = group.columns(start, stop)
            if loss == "l2":
                T = np.array(_build_normal_terms(group.sensors)(P, Z, G, s))
                if not np.all(np.isfinite(T)):
                    return None
                tot += T.sum(axis=1)
                continue
            m = group.m
            T = np.array(_build_whitened_terms(group.sensors)(P, Z, G, s))
            if not np.all(np.isfinite(T)):
                return None
            v, j0, j1 = T[:m], T[m : 2 * m], T[2 * m :]
            weights, rho = _loss_weights(v * v, loss, scale)
            wv = weights * v
            tot += [rho, np.sum(wv * j0), np.sum(wv * j1), np.sum(weights * j0 * j0), np.sum(weights * j0 * j1), np.sum(weights * j1 * j1)]
        return _Normal(float(tot[0]), tot[1:3], _fim_from(tot[3:6]))

    return evaluate


# --------------------------------------------------------------------------- public functions


def _groups_of(measurements: Sequence[Measurement], whitening: Sequence[np.ndarray]) -> list[tuple[_Group, int, int]]:
    groups: dict[tuple[str, ...], _Group] = {}
    for meas, w in zip(measurements, whitening):
        group = groups.get(meas.sensors)
        if group is None:
            group = groups[meas.sensors] = _Group(meas.sensors)
        group.append(_flat_positions(meas), meas.values, w)
    return [(g, 0, g.n) for g in groups.values()]


def hybrid_mle(
    measurements: Sequence[Measurement],
    initial_guess,
    noise: NoiseModel,
    *,
    covariance_at=None,
    loss: str = "l2",
    loss_scale: float = 3.0,
    max_iter: int = 50,
    xtol: float = 1e-9,
) -> EmitterEstimate:
    """Hybrid maximum-likelihood estimate of one emitter from all of a team's measurements.

    Parameters
    ----------
    measurements : sequence of models.Measurement
        Every step's measurements (any mix of sensor combinations), at least one record.
    initial_guess : (2,) array, m
        Starting point of the iterations (warm start), and the point where the noise
        covariances are evaluated unless ``covariance_at`` says otherwise.
    noise : models.NoiseModel
    covariance_at : None, (2,) or (n, 2) array, m, optional
        Where each record's covariance ``Sigma_k`` is evaluated: one point for all, or one
        per record. ``None`` (default) means ``initial_guess``.
    loss : {"l2", "huber", "cauchy"}
        ``"l2"`` is the maximum-likelihood cost of eq. (22). The robust losses replace
        ``v^2`` by ``rho(v^2)`` for every standardised residual ``v`` (the entries of
        ``chol(Sigma_k)^-1 e_k``, independent N(0, 1) under the model), by iteratively
        reweighted least squares, to bound the pull of outliers: Huber
        ``rho = v^2`` for ``|v| <= c``, ``2 c |v| - c^2`` beyond; Cauchy
        ``rho = c^2 log(1 + v^2 / c^2)``.
    loss_scale : float
        ``c``, where the robust loss departs from ``v^2``, in units of the standardised
        residual (sigma), default 3.
    max_iter : int
        Most iterations (trial steps included); 0 returns the initial guess unsolved.
    xtol : float
        Convergence threshold on the step ``sqrt(ds^T F ds)``, i.e. the step length relative
        to the standard deviation of the estimate.

    Returns
    -------
    EmitterEstimate
        On failure (no convergence, non-finite cost, singular information) ``success`` is
        False and ``position`` is ``initial_guess``.

    Raises
    ------
    ValueError, TypeError
        On bad input, naming the argument.

    Notes
    -----
    Paper eqs. (22)-(23): ``min_s sum_k e_k^T Sigma_k^-1 e_k`` with ``Sigma_k`` fixed at a
    guess. The returned covariance is the inverse of the Fisher information
    ``sum_k J_k^T Sigma_k^-1 J_k`` at the estimate, the CRLB the estimate attains at high SNR.

    Examples
    --------
    >>> import numpy as np
    >>> from models import NoiseModel, predict, Measurement
    >>> noise = NoiseModel(sigma_aoa=1e-5, sigma_tdoa=1e-3, sigma_sc=1e-7)
    >>> P = np.array([[0.0, 0.0], [5e3, 0.0], [0.0, 5e3]])
    >>> z, _, _ = predict(P, ("AOA", "AOA", "AOA"), [2e4, 1e4], noise)
    >>> est = hybrid_mle([Measurement(P, ("AOA", "AOA", "AOA"), z)], [1.8e4, 1.2e4], noise)
    >>> bool(est.success), np.allclose(est.position, [2e4, 1e4])
    (True, True)
    """
    measurements = _check_measurements(measurements)
    s0 = as_point("initial_guess", initial_guess)
    noise = _check_noise(noise)
    loss, loss_scale = _check_loss(loss, loss_scale)
    max_iter = _check_int("max_iter", max_iter, 0)
    xtol = as_float("xtol", xtol, positive=True)
    points = _covariance_points(covariance_at, len(measurements), s0)
    name = "initial_guess" if covariance_at is None else "covariance_at"
    whitening = _whitening_for(measurements, points, noise, name=name)
    evaluate = _make_exact_evaluator(_groups_of(measurements, whitening), loss, loss_scale)
    est = _run(evaluate, s0, max_iter, xtol)
    if not est.success:
        logger.warning("hybrid MLE failed (%s); returning the initial guess %s", est.message, s0.tolist())
    return est


def _run(evaluate, s0: np.ndarray, max_iter: int, xtol: float) -> EmitterEstimate:
    eval0: list[_Normal | None] = []

    def first_recorded(s):
        out = evaluate(s)
        if not eval0:
            eval0.append(out)
        return out

    res = _gauss_newton(first_recorded, s0, max_iter, xtol)
    return _finish(res, s0, eval0[0] if eval0 else None)


def fisher_information(measurements: Sequence[Measurement], emitter, noise: NoiseModel, *, covariance_at=None) -> np.ndarray:
    """Summed Fisher information ``sum_k J_k^T Sigma_k^-1 J_k`` of a set of measurement records.

    Parameters
    ----------
    measurements : sequence of models.Measurement
        Only the UAV positions and sensors of each record are used, not its values.
    emitter : (2,) array, m
        Where the Jacobians ``J_k = d h_k / d s`` are evaluated.
    noise : models.NoiseModel
    covariance_at : None, (2,) or (n, 2) array, m, optional
        Where the covariances are evaluated; ``None`` (default) means ``emitter``, which
        makes the inverse of the result the CRLB of an unbiased estimate.

    Returns
    -------
    (2, 2) ndarray, 1/m^2

    Notes
    -----
    Paper eq. (9) summed over steps; the information the estimator of eqs. (22)-(23) uses
    for its covariance. The residuals do not enter, so the measured values are irrelevant.
    """
    measurements = _check_measurements(measurements)
    s = as_point("emitter", emitter)
    noise = _check_noise(noise)
    points = _covariance_points(covariance_at, len(measurements), s)
    whitening = _whitening_for(measurements, points, noise, name="emitter" if covariance_at is None else "covariance_at")
    total = np.zeros(3)
    for group, start, stop in _groups_of(measurements, whitening):
        P, Z, G = group.columns(start, stop)
        K = group.K
        if np.any(np.hypot(P[:K] - s[0], P[K:] - s[1]) < MIN_RANGE):
            raise ValueError(f"emitter {s.tolist()} coincides with a UAV of the measurements")
        total += np.array(_build_normal_terms(group.sensors)(P, Z, G, s))[3:6].sum(axis=1)
    return _fim_from(total)


# --------------------------------------------------------------------------- incremental


_TAYLOR = _taylor_indices(TAYLOR_ORDER + 1)
_N_DERIV = len(_TAYLOR)


_THREAD = threading.local()


def _single_kernels(sensors: tuple[str, ...]) -> tuple[BufferedFunction, BufferedFunction]:
    """Buffered ``(covariance, taylor_terms)`` kernels of one record of ``sensors``.

    One pair per thread: a kernel's buffers must not be shared between threads.
    """
    cache = getattr(_THREAD, "kernels", None)
    if cache is None:
        cache = _THREAD.kernels = {}
    kernels = cache.get(sensors)
    if kernels is None:
        kernels = cache[sensors] = (BufferedFunction(_build_covariance(sensors)), BufferedFunction(_build_taylor_terms(sensors)))
    return kernels


class _TaylorSummary:
    """Measurement records folded into a Taylor polynomial of their cost about ``point``.

    ``coeffs[a, b]`` is the summed partial derivative ``d^(a+b) c / dx^a dy^b`` at ``point``
    of the records' costs ``c_k = e_k^T W_k e_k``, up to order ``TAYLOR_ORDER + 1``; the
    polynomial uses the orders up to ``TAYLOR_ORDER``, the last order only bounds the
    truncation error. ``fim`` and ``dfim`` are the summed Fisher information and its
    gradient, for the information at a nearby point to first order.
    """

    def __init__(self, point: np.ndarray):
        self.point = np.array(point, dtype=float)
        n = TAYLOR_ORDER + 2
        self.coeffs = np.zeros((n, n))
        self.fim = np.zeros(3)
        self.dfim = np.zeros((3, 2))
        self.min_range = math.inf
        self.count = 0
        self._scaled: tuple[np.ndarray, ...] | None = None

    def fold(self, terms: np.ndarray, min_range: float) -> None:
        """Add records, given their ``mle_taylor_terms`` at :attr:`point` (one column each)."""
        tot = terms.sum(axis=1) if terms.ndim == 2 else terms
        for i, (a, b) in enumerate(_TAYLOR):
            self.coeffs[a, b] += tot[i]
        self.fim += tot[_N_DERIV : _N_DERIV + 3]
        self.dfim[:, 0] += tot[_N_DERIV + 3 : _N_DERIV + 6]
        self.dfim[:, 1] += tot[_N_DERIV + 6 : _N_DERIV + 9]
        self.min_range = min(self.min_range, min_range)
        self.count += terms.shape[1] if terms.ndim == 2 else 1
        self._scaled = None

    def _matrices(self) -> tuple[np.ndarray, ...]:
        """Coefficient matrices ``M`` with ``value = X @ M @ Y``, ``X = [1, dx, dx^2, ...]``."""
        if self._scaled is None:
            n = TAYLOR_ORDER + 2
            a = np.arange(n)[:, None]
            b = np.arange(n)[None, :]
            fact = np.array([math.factorial(i) for i in range(n)], dtype=float)
            inv = 1.0 / (fact[:, None] * fact[None, :])
            C = self.coeffs
            shift_x = np.zeros_like(C)
            shift_x[:-1, :] = C[1:, :]  # shift_x[a, b] = C[a+1, b]
            shift_y = np.zeros_like(C)
            shift_y[:, :-1] = C[:, 1:]
            order = TAYLOR_ORDER
            self._scaled = (
                np.where(a + b <= order, C * inv, 0.0),
                np.where(a + b + 1 <= order, shift_x * inv, 0.0),
                np.where(a + b + 1 <= order, shift_y * inv, 0.0),
                np.where(a + b + 1 == order + 1, shift_x * inv, 0.0),
                np.where(a + b + 1 == order + 1, shift_y * inv, 0.0),
            )
        return self._scaled

    @staticmethod
    def _powers(delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = TAYLOR_ORDER + 2
        return np.power(delta[0], np.arange(n)), np.power(delta[1], np.arange(n))

    def normal(self, s: np.ndarray) -> _Normal:
        """Cost and normal equations of the summarised records at ``s``."""
        d = s - self.point
        X, Y = self._powers(d)
        cost_m, gx_m, gy_m, _, _ = self._matrices()
        grad = np.array([X @ gx_m @ Y, X @ gy_m @ Y])
        return _Normal(float(X @ cost_m @ Y), -0.5 * grad, _fim_from(self.fim + self.dfim @ d))

    def gradient_error(self, s: np.ndarray) -> np.ndarray:
        """Leading term of ``grad(exact cost) - grad(summary)`` at ``s``: the next Taylor order."""
        X, Y = self._powers(s - self.point)
        _, _, _, ex, ey = self._matrices()
        return np.array([X @ ex @ Y, X @ ey @ Y])


class HybridMLE:
    """Incremental hybrid maximum-likelihood estimator of one team's emitter.

    ``add`` stores a step's measurements, with the noise covariance evaluated (once, for
    good) at the estimate current when it arrives; ``update`` re-solves eq. (23) over all the
    stored measurements, warm-started from the last estimate. On failure the previous
    estimate is kept and the result says ``success=False``.

    Parameters
    ----------
    noise : models.NoiseModel
    initial_guess : (2,) array, m
        The first estimate (the pre-mission guess).
    loss, loss_scale, max_iter, xtol
        As in :func:`hybrid_mle`.
    rtol : float
        Bound on the error the Taylor summary may add to the estimate, relative to the
        estimate's standard deviation ``sqrt(trace(covariance))`` (default 1e-9).

    Attributes
    ----------
    relinearizations : int
        How many times every record was re-expanded about a new estimate.

    Notes
    -----
    Paper eqs. (22)-(23), solved each step over all the records so far. The estimate equals
    that of :func:`hybrid_mle` over :attr:`measurements` with ``covariance_at =``
    :attr:`covariance_points`, to a bound set by ``rtol``.

    To keep the per-update cost bounded, every record is folded, when it arrives, into a
    Taylor summary of the total cost about a linearisation point ``s_lin``: the summed
    partial derivatives, up to third order, of ``sum_k e_k^T Sigma_k^-1 e_k``, plus the
    summed Fisher information and its gradient. An update then costs one compiled
    evaluation of the new record and a few Gauss-Newton iterations on a cubic polynomial,
    whatever the number of records. The fourth-order derivatives are summed too; after
    each solve they give the leading error ``F^-1 g_4(s - s_lin)`` that the truncation adds
    to the estimate. When that error exceeds ``rtol * sqrt(trace(F^-1))``, or the estimate
    is further from ``s_lin`` than 5 % of the closest UAV range of any record, every record
    is re-expanded about the new estimate (one pass over all records, grouped by sensor
    combination into contiguous arrays, one compiled call per group) and the solve is
    repeated; if the estimate jumped far, the re-solve evaluates every record exactly. The
    truncation error grows as ``|s - s_lin|^3``, so re-expansions become rare as the
    estimate settles, and their amortised cost stays bounded. With a robust loss the IRLS
    weights depend on the estimate, so no summary is kept and every update evaluates all
    records (cost proportional to their number).

    Examples
    --------
    >>> import numpy as np
    >>> from models import NoiseModel, measure
    >>> noise = NoiseModel(sigma_aoa=1e-5, sigma_tdoa=1e-3, sigma_sc=1e-7)
    >>> rng = np.random.default_rng(0)
    >>> mle = HybridMLE(noise, initial_guess=[1.5e3, -1e3])
    >>> for k in range(50):
    ...     P = np.array([[2e4, 0.0], [0.0, 2e4], [-2e4, 0.0]]) + 30.0 * k
    ...     mle.add(measure(P, ("SC", "SC", "AOA"), [0.0, 0.0], noise, rng))
    ...     est = mle.update()
    >>> bool(est.success), bool(np.hypot(*est.position) < 5 * np.sqrt(np.trace(est.covariance)))
    (True, True)
    """

    def __init__(
        self,
        noise: NoiseModel,
        initial_guess,
        *,
        loss: str = "l2",
        loss_scale: float = 3.0,
        max_iter: int = 50,
        xtol: float = 1e-9,
        rtol: float = 1e-9,
    ):
        self.noise = _check_noise(noise)
        self._noise_vector = noise.as_vector()
        self._position = as_point("initial_guess", initial_guess)
        self.loss, self.loss_scale = _check_loss(loss, loss_scale)
        self.max_iter = _check_int("max_iter", max_iter, 0)
        self.xtol = as_float("xtol", xtol, positive=True)
        self.rtol = as_float("rtol", rtol, positive=True)
        self._groups: dict[tuple[str, ...], _Group] = {}
        self._folded: dict[tuple[str, ...], int] = {}
        # Records live only in the groups' column arrays; the order of arrival is kept as
        # references to the group keys, so memory per step is a few numbers, not an object.
        self._order: list[tuple[str, ...]] = []
        self._points = np.empty((64, 2))
        self._summary: _TaylorSummary | None = None
        self._estimate = EmitterEstimate(self._position, np.full((2, 2), np.inf), False, 0, math.inf, "no update yet")
        self.relinearizations = 0

    # ------------------------------------------------------------------ public

    def __len__(self) -> int:
        return len(self._order)

    @property
    def estimate(self) -> EmitterEstimate:
        """The result of the last :meth:`update` (before any, the initial guess, unsolved)."""
        return self._estimate

    @property
    def position(self) -> np.ndarray:
        """(2,) ndarray, m: the current estimate (the initial guess before a successful update)."""
        return self._position.copy()

    @property
    def measurements(self) -> list[Measurement]:
        """The stored records, in the order they were added (rebuilt from the stored columns)."""
        rows = {key: 0 for key in self._groups}
        out = []
        for key in self._order:
            group = self._groups[key]
            k = rows[key]
            rows[key] = k + 1
            P, Z, _ = group.columns(k, k + 1)
            out.append(Measurement(P[:, 0].reshape(2, group.K).T, key, Z[:, 0]))
        return out

    @property
    def covariance_points(self) -> np.ndarray:
        """``(n, 2)`` where each record's noise covariance was evaluated, m."""
        return self._points[: len(self._order)].copy()

    def add(self, measurement: Measurement, covariance_at=None) -> None:
        """Store one step's measurements.

        Parameters
        ----------
        measurement : models.Measurement
        covariance_at : (2,) array, m, optional
            Where to evaluate the record's noise covariance; default the current estimate.
        """
        if not isinstance(measurement, Measurement):
            raise TypeError(f"measurement must be a models.Measurement, got {type(measurement).__name__}")
        if covariance_at is None:
            point, name = self._position.copy(), "the current estimate"
        else:
            point, name = as_point("covariance_at", covariance_at), "covariance_at"
        sensors = measurement.sensors
        p = _flat_positions(measurement)
        K = len(sensors)
        if np.hypot(p[:K] - point[0], p[K:] - point[1]).min() < MIN_RANGE:
            raise ValueError(
                f"{name} {point.tolist()} coincides with a UAV of the measurement: the noise covariance there is singular"
            )
        m = measurement.values.shape[0]
        cov = _single_kernels(sensors)[0](p, point, self._noise_vector)[0].ravel(order="F").reshape(m, m)
        try:
            G = np.linalg.inv(np.linalg.cholesky(cov))
        except np.linalg.LinAlgError as exc:
            raise ValueError(f"the noise covariance of the measurement at {name} is not positive definite") from exc
        group = self._groups.get(sensors)
        if group is None:
            group = self._groups[sensors] = _Group(sensors)
            self._folded[sensors] = 0
        group.append(p, measurement.values, G.T.ravel())
        n = len(self._order)
        if n == self._points.shape[0]:
            self._points = np.concatenate([self._points, np.empty_like(self._points)])
        self._points[n] = point
        self._order.append(sensors)

    def update(self) -> EmitterEstimate:
        """Re-estimate the emitter from all stored records, warm-started from the last estimate.

        Returns
        -------
        EmitterEstimate
            On failure ``success`` is False and ``position`` is the previous estimate.
        """
        s0 = self._position.copy()
        if not self._order:
            est = EmitterEstimate(s0, np.full((2, 2), np.inf), False, 0, math.inf, "no measurements")
        elif self.loss != "l2":
            est = _run(self._exact_evaluator(), s0, self.max_iter, self.xtol)
        else:
            if self._summary is None:
                self._summary = _TaylorSummary(s0)
            self._fold_new()
            est = self._solve_summarised(s0)
        if est.success:
            self._position = est.position.copy()
        else:
            logger.warning("hybrid MLE update failed (%s); keeping the estimate %s", est.message, s0.tolist())
        self._estimate = est
        return est

    # ------------------------------------------------------------------ internals

    def _exact_evaluator(self):
        return _make_exact_evaluator([(g, 0, g.n) for g in self._groups.values()], self.loss, self.loss_scale)

    def _fold_new(self) -> None:
        """Fold the records not yet in the summary, expanded about its point."""
        summary = self._summary
        for key, group in self._groups.items():
            start, stop = self._folded[key], group.n
            if stop <= start:
                continue
            P, Z, G = group.columns(start, stop)
            if stop - start == 1:
                terms = _single_kernels(key)[1](P[:, 0], Z[:, 0], G[:, 0], summary.point)[0].ravel(order="F")
            else:
                terms = np.array(_build_taylor_terms(key)(P, Z, G, summary.point))
            summary.fold(terms, group.min_range(start, stop, summary.point))
            self._folded[key] = stop

    def _relinearize(self, point: np.ndarray) -> None:
        self.relinearizations += 1
        logger.debug("re-expanding %d records about %s", len(self._order), point.tolist())
        self._summary = _TaylorSummary(point)
        for key in self._folded:
            self._folded[key] = 0
        self._fold_new()

    def _summarised_evaluator(self):
        summary = self._summary

        def evaluate(s: np.ndarray) -> _Normal | None:
            out = summary.normal(s)
            if not (math.isfinite(out.cost) and np.all(np.isfinite(out.b)) and np.all(np.isfinite(out.F))):
                return None
            return out

        return evaluate

    def _within_reach(self, s: np.ndarray) -> bool:
        return bool(np.hypot(*(s - self._summary.point)) <= 0.05 * self._summary.min_range)

    def _summary_valid(self, s: np.ndarray, covariance: np.ndarray) -> bool:
        """Whether the summary's truncation moves the estimate by less than ``rtol`` sigma."""
        summary = self._summary
        if np.array_equal(s, summary.point):
            return True
        if not self._within_reach(s) or not np.all(np.isfinite(covariance)):
            return False
        error = 2.0 * float(np.hypot(*(covariance @ summary.gradient_error(s))))
        return error <= self.rtol * math.sqrt(max(covariance[0, 0] + covariance[1, 1], 0.0))

    def _solve_summarised(self, s0: np.ndarray) -> EmitterEstimate:
        start = s0
        for _ in range(3):
            est = _run(self._summarised_evaluator(), start, self.max_iter, self.xtol)
            if not est.success and not _is_regular(self._summary.normal(start).F):
                return est  # the records do not fix the emitter; an exact solve would agree
            if not est.success or not self._within_reach(est.position):
                break
            if self._summary_valid(est.position, np.asarray(est.covariance)):
                return est
            self._relinearize(est.position)
            start = est.position
        # The summary is no guide here (the estimate jumped far, or the model failed): solve
        # on all records exactly, then re-expand about the answer.
        est = _run(self._exact_evaluator(), s0, self.max_iter, self.xtol)
        if est.success:
            self._relinearize(est.position)
        return est
