"""A run's result and its files: the arrays a closed-loop run produced, saved and loaded exactly.

* :class:`SimulationResult` (:mod:`planner.results.simulation_result`): typed arrays,
  metadata and the scenario;
* :mod:`planner.results.files`: ``result.npz`` + ``result.json``, or one ``.npz``;
* :mod:`planner.results.export`: the executed paths as missions (QGroundControl WPL,
  GeoJSON).
"""

from .files import (
    FORMAT,
    FORMAT_VERSION,
    RESULT_ARRAYS,
    RESULT_JSON,
    ResultFileError,
    from_json_value,
    result_summary,
    to_json_value,
    versions,
)
from .simulation_result import SimulationResult, load_result, load_result_file, save_result, save_result_file

__all__ = [
    "SimulationResult",
    "ResultFileError",
    "RESULT_ARRAYS",
    "RESULT_JSON",
    "FORMAT",
    "FORMAT_VERSION",
    "save_result",
    "load_result",
    "save_result_file",
    "load_result_file",
    "result_summary",
    "versions",
    "to_json_value",
    "from_json_value",
]
