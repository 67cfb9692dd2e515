"""Noisy measurements simulated from the same symbolic models as the FIM."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ._checks import COMPILED_CACHE_SIZE, as_points, as_sensors
from ._inputs import team_inputs
from .noise import NOISE_SIZE, NoiseModel
from .sensors import ANGLE_KINDS, measurement_blocks, value_kinds


def wrap_angle(x):
    """Wrap angles into (-pi, pi]."""
    if x is None:
        raise TypeError("x must be an angle or an array of angles (rad), got None")
    return np.pi - np.mod(np.pi - np.asarray(x, dtype=float), 2 * np.pi)


@lru_cache(maxsize=COMPILED_CACHE_SIZE)
def build_measurement_model(sensors: tuple[str, ...]) -> ca.Function:
    """Compiled ``measurement_model(uav_positions, emitter, noise) -> (values, covariance, jacobian)``.

    ``values`` stacks the blocks in the order AOA, TDOA, SC; ``covariance`` is their
    block-diagonal covariance; ``jacobian`` is ``d values / d emitter``.
    """
    K = len(sensors)
    P = ca.SX.sym("uav_positions", K, 2)
    s = ca.SX.sym("emitter", 2)
    noise = ca.SX.sym("noise", NOISE_SIZE)
    blocks = measurement_blocks(P, s, noise, sensors)
    h = ca.vertcat(*[b.h for b in blocks])
    cov = ca.diagcat(*[b.cov for b in blocks])
    return ca.Function(
        "measurement_model",
        [P, s, noise],
        [h, cov, ca.jacobian(h, s)],
        ["uav_positions", "emitter", "noise"],
        ["values", "covariance", "jacobian"],
    )


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Measurement:
    """One step's noisy measurements of one team, as the estimator consumes them.

    Attributes
    ----------
    uav_positions : (K, 2) ndarray, m
        Where the reporting UAVs were (read-only).
    sensors : tuple of str
        The kind each of those UAVs reported.
    values : (m,) ndarray
        Stacked AOA bearings (rad), TDOA range differences to the first TDOA UAV (m) and SC
        subtended angles (rad), in that order; angles wrapped into (-pi, pi].
    """

    uav_positions: np.ndarray
    sensors: tuple[str, ...]
    values: np.ndarray

    def __post_init__(self) -> None:
        P = as_points("uav_positions", self.uav_positions)
        kinds = as_sensors(self.sensors, P.shape[0])
        try:
            values = np.atleast_1d(np.array(self.values, dtype=float))
        except (TypeError, ValueError) as exc:
            raise TypeError(f"values must be an array of numbers, got {type(self.values).__name__} {self.values!r}") from exc
        if values.shape != (len(value_kinds(kinds)),):
            raise ValueError(f"values must have shape ({len(value_kinds(kinds))},) for sensors {kinds}, got {values.shape}")
        if not np.all(np.isfinite(values)):
            raise ValueError(f"values must be finite, got {values.tolist()}")
        object.__setattr__(self, "uav_positions", _readonly(P))
        object.__setattr__(self, "sensors", kinds)
        object.__setattr__(self, "values", _readonly(values))

    @classmethod
    def _checked(cls, uav_positions: np.ndarray, sensors: tuple[str, ...], values: np.ndarray) -> "Measurement":
        """A measurement from inputs the caller has already checked: finite ``(K, 2)`` float positions, a
        tuple of kinds that measure, finite values of their shape (the closed loop's own, at every step).
        The same object as the constructor's, without its checks."""
        out = object.__new__(cls)
        object.__setattr__(out, "uav_positions", _readonly(uav_positions))
        object.__setattr__(out, "sensors", sensors)
        object.__setattr__(out, "values", _readonly(values))
        return out

    @property
    def kinds(self) -> tuple[str, ...]:
        """The sensor kind of each entry of :attr:`values`."""
        return value_kinds(self.sensors)

    @property
    def angle_mask(self) -> np.ndarray:
        """True where :attr:`values` is an angle (its residuals must be wrapped)."""
        return np.array([k in ANGLE_KINDS for k in self.kinds], dtype=bool)


def predict(uav_positions, sensors, emitter, noise: NoiseModel):
    """Noise-free values, covariance and Jacobian of one step's measurements at ``emitter``.

    Returns
    -------
    values : (m,) ndarray
    covariance : (m, m) ndarray
    jacobian : (m, 2) ndarray
    """
    P, s, kinds, noise_vector = team_inputs(uav_positions, sensors, emitter, noise)
    h, cov, jac = build_measurement_model(kinds)(P, s, noise_vector)
    return np.array(h).ravel(), np.array(cov), np.array(jac)


def measure(uav_positions, sensors, emitter, noise: NoiseModel, rng: np.random.Generator) -> Measurement:
    """Simulate one step's noisy measurements of a team.

    The noise is Gaussian with the model covariance at the true ``emitter``: independent for
    AOA, correlated through the shared reference for TDOA (eq. 15) and through shared timing
    noise for SC (TAES 2012 eq. 17).

    Parameters
    ----------
    uav_positions : (K, 2) array, m
    sensors : sequence of {"AOA", "TDOA", "SC"}, length K
    emitter : (2,) array, m
        The true emitter location.
    noise : NoiseModel
    rng : numpy.random.Generator

    Returns
    -------
    Measurement
    """
    if not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    values, cov, _ = predict(uav_positions, sensors, emitter, noise)
    chol = np.linalg.cholesky(cov)
    noisy = values + chol @ rng.standard_normal(values.shape[0])
    kinds = as_sensors(sensors, len(sensors))
    mask = np.array([k in ANGLE_KINDS for k in value_kinds(kinds)], dtype=bool)
    noisy[mask] = wrap_angle(noisy[mask])
    return Measurement(np.asarray(uav_positions, dtype=float), kinds, noisy)
