"""Noise levels of the three passive sensor kinds."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._checks import as_float, as_sigma


@dataclass(frozen=True)
class NoiseModel:
    """Measurement noise of AOA, TDOA and scan-based sensors.

    Every variance grows with range as ``sigma**2 * r**gamma`` (paper eqs. 12, 15, 18).

    Parameters
    ----------
    sigma_aoa : float
        AOA bearing noise standard deviation at unit range, rad.
    sigma_tdoa : float
        TDOA range-difference noise standard deviation at unit range, m.
    sigma_sc : float
        Scan-based timing noise standard deviation at unit range, s.
    gamma : float
        Power-loss exponent, ``0 <= gamma < 2``.
    scan_rate : float
        Angular rate of the emitter's scanning beam, rad/s (``omega``).

    The three sigmas and the scan rate must lie in :data:`models._checks.SIGMA_RANGE`
    (1e-30 to 1e30): outside it the information over- or underflows.

    Examples
    --------
    >>> NoiseModel(sigma_aoa=2 * math.pi * 1e-5 / 180, sigma_tdoa=0.0015, sigma_sc=1e-7).gamma
    0.8
    """

    sigma_aoa: float
    sigma_tdoa: float
    sigma_sc: float
    gamma: float = 0.8
    scan_rate: float = math.pi

    def __post_init__(self) -> None:
        for field in ("sigma_aoa", "sigma_tdoa", "sigma_sc", "scan_rate"):
            object.__setattr__(self, field, as_sigma(field, getattr(self, field)))
        gamma = as_float("gamma", self.gamma)
        if not 0.0 <= gamma < 2.0:
            raise ValueError(f"gamma must satisfy 0 <= gamma < 2, got {gamma}")
        object.__setattr__(self, "gamma", gamma)

    def as_vector(self) -> np.ndarray:
        """The parameter vector the symbolic models take: ``[sigma_aoa, sigma_tdoa, sigma_sc, gamma, scan_rate]``."""
        return np.array([self.sigma_aoa, self.sigma_tdoa, self.sigma_sc, self.gamma, self.scan_rate])

    def scaled(self, factor: float) -> "NoiseModel":
        """The same model with every sigma multiplied by ``factor``."""
        factor = as_float("factor", factor, positive=True)
        return NoiseModel(
            sigma_aoa=self.sigma_aoa * factor,
            sigma_tdoa=self.sigma_tdoa * factor,
            sigma_sc=self.sigma_sc * factor,
            gamma=self.gamma,
            scan_rate=self.scan_rate,
        )


# Index of each parameter in NoiseModel.as_vector(), for the symbolic models.
NOISE_SIZE = 5
SIGMA_AOA, SIGMA_TDOA, SIGMA_SC, GAMMA, SCAN_RATE = range(NOISE_SIZE)
