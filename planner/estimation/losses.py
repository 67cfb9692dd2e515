"""Robust losses of the hybrid MLE: how much a standardised residual may pull the estimate.

``"l2"`` is the paper's maximum likelihood (eq. 22). ``"huber"`` and ``"cauchy"`` replace
``v^2`` by ``rho(v^2)`` for every standardised residual ``v``, solved by iteratively
reweighted least squares (:func:`loss_weights` gives the weights ``rho'(v^2)``).
"""

from __future__ import annotations

import numpy as np

LOSSES = ("l2", "huber", "cauchy")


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

