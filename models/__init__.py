"""Symbolic sensor models of uavplan: hybrid Fisher information, steering objective, measurements.

Pure CasADi and numpy; never imports :mod:`planner`.
"""

from .fim import build_fim, hybrid_fim
from .measure import Measurement, build_measurement_model, measure, predict, wrap_angle
from .noise import NoiseModel
from .objective import build_log_objective, log_objective, log_objective_gradient

SENSOR_KINDS = ("AOA", "TDOA", "SC")

__all__ = [
    "NoiseModel",
    "hybrid_fim",
    "log_objective",
    "log_objective_gradient",
    "measure",
    "Measurement",
    "predict",
    "wrap_angle",
    "build_fim",
    "build_log_objective",
    "build_measurement_model",
    "SENSOR_KINDS",
]
