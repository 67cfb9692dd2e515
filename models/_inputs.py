"""Validation of the arguments every team model function takes (positions, sensors, emitter, noise)."""

from __future__ import annotations

from ._checks import as_point, as_points, as_sensors, check_ranges
from .noise import NoiseModel


def team_inputs(uav_positions, sensors, emitter, noise):
    """Validate the common arguments of one team's model functions.

    Returns ``(P (K, 2), s (2,), kinds, noise_vector (5,))``; raises naming the argument.
    """
    if not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a NoiseModel, got {type(noise).__name__}")
    P = as_points("uav_positions", uav_positions)
    s = as_point("emitter", emitter)
    kinds = as_sensors(sensors, P.shape[0])
    check_ranges(P, s)
    return P, s, kinds, noise.as_vector()
