"""The module paths of uavplan before its sub-packages, kept working.

``from planner.myopic import MyopicPlanner`` and the like still import: each old path is an
alias, in :data:`sys.modules`, of the module that holds those names now. New code should
import from the new paths (or from :mod:`planner` itself).
"""

from __future__ import annotations

import importlib
import sys

MOVED = {
    "events": "planner.scenario.events",
    "_structure": "planner.scenario.layout",
    "kinematics": "planner.steering.kinematics",
    "myopic": "planner.steering.myopic",
    "horizon": "planner.steering.horizon",
    "simulation": "planner.closed_loop",
    "results_io": "planner.results",
    "export": "planner.results.export",
    "comparison": "planner.studies.comparison",
    "montecarlo": "planner.studies.montecarlo",
}
"""Old module name (under ``planner``) -> the module that holds its names now."""


def install(package) -> None:
    """Register every old path of :data:`MOVED` under ``package`` (attributes already there stay)."""
    for old, new in MOVED.items():
        module = importlib.import_module(new)
        sys.modules.setdefault(f"{package.__name__}.{old}", module)
        if not hasattr(package, old):
            setattr(package, old, module)
