"""The solver core both estimators share: stored records, Levenberg-Marquardt, exact evaluation.

Records of one sensor combination are kept as columns of arrays (:class:`_Group`), so that
one compiled call (:mod:`planner.estimation.kernels`) evaluates all of them; the cost and
normal equations of eq. (22) at a point are a :class:`_Normal`; :func:`_gauss_newton`
minimises them (eq. 23).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Callable, NamedTuple

import numpy as np

from models._checks import MIN_RANGE
from models.measure import Measurement
from models.noise import NoiseModel
from models.sensors import value_kinds

from .estimate import EmitterEstimate
from .kernels import _build_covariance, _build_normal_terms, _build_whitened_terms
from .losses import _loss_weights

# det(F) at or below this fraction of trace(F)^2 counts as singular information (an error
# ellipse with an axis ratio above 1e7), as in models.objective.
SINGULAR_RATIO = 1e-14

_EPS = np.finfo(float).eps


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



class _Normal(NamedTuple):
    """Cost and normal equations at a point: ``cost(s + d) ~ cost - 2 b.d + d.F d``."""

    cost: float
    b: np.ndarray
    F: np.ndarray


def _fim_from(terms: np.ndarray) -> np.ndarray:
    return np.array([[terms[0], terms[1]], [terms[1], terms[2]]])


def _finite(a: np.ndarray) -> bool:
    """Whether every entry of a small array is finite (``np.all(np.isfinite(a))``, without numpy's per-call overhead)."""
    return all(map(math.isfinite, a.ravel().tolist()))


def _is_regular(F: np.ndarray) -> bool:
    # Python floats: the same IEEE double arithmetic as numpy's scalars, a tenth of the time.
    f00, f01, f10, f11 = F.ravel().tolist()
    if not (math.isfinite(f00) and math.isfinite(f01) and math.isfinite(f10) and math.isfinite(f11)):
        return False
    tr = f00 + f11
    det = f00 * f11 - f01 * f10
    return tr > 0 and det > SINGULAR_RATIO * tr * tr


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
        if not _finite(step):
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
    if res.success and res.normal is not None and _finite(res.position) and _is_regular(res.normal.F):
        return EmitterEstimate(res.position, _covariance_of(res.normal.F), True, res.iterations, res.normal.cost, res.message)
    message = res.message if not res.success else "singular Fisher information at the estimate"
    F0 = eval0.F if eval0 is not None else None
    cost0 = eval0.cost if eval0 is not None and math.isfinite(eval0.cost) else math.inf
    return EmitterEstimate(s0, _covariance_of(F0), False, res.iterations, cost0, message)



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



def _run(evaluate, s0: np.ndarray, max_iter: int, xtol: float) -> EmitterEstimate:
    eval0: list[_Normal | None] = []

    def first_recorded(s):
        out = evaluate(s)
        if not eval0:
            eval0.append(out)
        return out

    res = _gauss_newton(first_recorded, s0, max_iter, xtol)
    return _finish(res, s0, eval0[0] if eval0 else None)

