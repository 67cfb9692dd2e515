"""The incremental hybrid MLE of the closed loop: bounded cost per update, batch accuracy."""

from __future__ import annotations

import logging
import math

import numpy as np

from models._checks import MIN_RANGE, as_float, as_point
from models.measure import Measurement
from models.noise import NoiseModel

from .estimate import EmitterEstimate, _check_int, _check_loss, _check_noise
from .kernels import _build_taylor_terms, _single_kernels
from .solver import _finite, _flat_positions, _Group, _is_regular, _make_exact_evaluator, _Normal, _run
from .taylor import _TaylorSummary

logger = logging.getLogger(__name__)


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
            if not (math.isfinite(out.cost) and _finite(out.b) and _finite(out.F)):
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
        if not self._within_reach(s) or not _finite(covariance):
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

