"""Batch hybrid maximum likelihood (paper eqs. 22-23) and the summed Fisher information of records."""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np

from models._checks import MIN_RANGE, as_float, as_point
from models.measure import Measurement
from models.noise import NoiseModel

from .estimate import EmitterEstimate, _check_int, _check_loss, _check_measurements, _check_noise, _covariance_points
from .kernels import _build_normal_terms
from .solver import _fim_from, _groups_of, _make_exact_evaluator, _run, _whitening_for

logger = logging.getLogger(__name__)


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

