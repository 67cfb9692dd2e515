"""The result of an emitter estimate, and the checks of the estimators' inputs."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from models._checks import as_float, as_point, as_points
from models.measure import Measurement
from models.noise import NoiseModel

from .losses import LOSSES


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

