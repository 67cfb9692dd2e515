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

from .batch import fisher_information, hybrid_mle
from .estimate import EmitterEstimate
from .incremental import HybridMLE
from .losses import LOSSES
from .solver import SINGULAR_RATIO  # noqa: F401  (kept for old imports)

__all__ = [
    "LOSSES",
    "EmitterEstimate",
    "HybridMLE",
    "fisher_information",
    "hybrid_mle",
]
