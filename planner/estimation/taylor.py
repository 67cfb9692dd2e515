"""The Taylor summary that keeps the incremental estimator's cost per update bounded."""

from __future__ import annotations

import math

import numpy as np

from .kernels import TAYLOR_ORDER, _taylor_indices
from .solver import _fim_from, _Normal

_TAYLOR = _taylor_indices(TAYLOR_ORDER + 1)
_N_DERIV = len(_TAYLOR)

# Constants of _TaylorSummary._matrices and _powers, for orders a, b = 0 .. TAYLOR_ORDER + 1.
_EXPONENTS = np.arange(TAYLOR_ORDER + 2)
_FACTORIALS = np.array([math.factorial(i) for i in range(TAYLOR_ORDER + 2)], dtype=float)
_INV_FACTORIALS = 1.0 / (_FACTORIALS[:, None] * _FACTORIALS[None, :])
_ORDER_SUM = _EXPONENTS[:, None] + _EXPONENTS[None, :]
_KEPT = _ORDER_SUM <= TAYLOR_ORDER  # the polynomial's terms
_KEPT_SHIFTED = _ORDER_SUM + 1 <= TAYLOR_ORDER  # its gradient's
_NEXT_SHIFTED = _ORDER_SUM + 1 == TAYLOR_ORDER + 1  # the gradient's next order (the truncation error)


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
            C = self.coeffs
            shift_x = np.zeros_like(C)
            shift_x[:-1, :] = C[1:, :]  # shift_x[a, b] = C[a+1, b]
            shift_y = np.zeros_like(C)
            shift_y[:, :-1] = C[:, 1:]
            sx, sy = shift_x * _INV_FACTORIALS, shift_y * _INV_FACTORIALS
            self._scaled = (
                np.where(_KEPT, C * _INV_FACTORIALS, 0.0),
                np.where(_KEPT_SHIFTED, sx, 0.0),
                np.where(_KEPT_SHIFTED, sy, 0.0),
                np.where(_NEXT_SHIFTED, sx, 0.0),
                np.where(_NEXT_SHIFTED, sy, 0.0),
            )
        return self._scaled

    @staticmethod
    def _powers(delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # A trial point absurdly far from the expansion point (scenarios at the loader's
        # limits) overflows to inf / NaN: the callers check finiteness and reject it.
        with np.errstate(over="ignore", invalid="ignore"):
            return np.power(delta[0], _EXPONENTS), np.power(delta[1], _EXPONENTS)

    def normal(self, s: np.ndarray) -> _Normal:
        """Cost and normal equations of the summarised records at ``s``."""
        d = s - self.point
        cost_m, gx_m, gy_m, _, _ = self._matrices()
        with np.errstate(over="ignore", invalid="ignore"):  # see _powers
            X, Y = np.power(d[0], _EXPONENTS), np.power(d[1], _EXPONENTS)
            grad = np.array([X @ gx_m @ Y, X @ gy_m @ Y])
            return _Normal(float(X @ cost_m @ Y), -0.5 * grad, _fim_from(self.fim + self.dfim @ d))

    def gradient_error(self, s: np.ndarray) -> np.ndarray:
        """Leading term of ``grad(exact cost) - grad(summary)`` at ``s``: the next Taylor order."""
        X, Y = self._powers(s - self.point)
        _, _, _, ex, ey = self._matrices()
        with np.errstate(over="ignore", invalid="ignore"):  # see _powers
            return np.array([X @ ex @ Y, X @ ey @ Y])

