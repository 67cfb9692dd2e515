"""The closed loop of the paper, as named stages (:mod:`planner.closed_loop.stages`).

:func:`simulate` runs it; :class:`~planner.results.SimulationResult` is what it returns.
"""

from ..results import SimulationResult
from .simulate import MODES, simulate

__all__ = ["MODES", "SimulationResult", "simulate"]
