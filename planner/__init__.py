"""Numeric planning algorithms of uavplan: scenario, steering, allocation, estimation, closed loop.

The layers, each importing only those before it::

    models -> scenario -> steering | estimation | allocation -> results
           -> closed_loop -> plotting -> studies -> cli

>>> from planner import load_scenario, simulate          # doctest: +SKIP
>>> result = simulate(load_scenario("examples/scenarios/fig1a_sc_sc.toml"), steps=500)  # doctest: +SKIP
"""

import sys

from . import _legacy
from .allocation import TABLE_I, NoPermissibleCombination, allocate, permissible_combinations
from .closed_loop import simulate
from .estimation import LOSSES, EmitterEstimate, HybridMLE, fisher_information, hybrid_mle
from .results import SimulationResult
from .scenario import NoFlyZone, Scenario, ScenarioError, Team, Threat, dump_scenario_toml, load_scenario, scenario_from_dict, scenario_to_dict
from .steering import HorizonPlan, MyopicPlan, MyopicPlanner, RecedingHorizonPlanner
from .steering.safety import SafetyLayer
from .studies import MonteCarloSummary, montecarlo

__all__ = [
    "Team",
    "Threat",
    "NoFlyZone",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "scenario_from_dict",
    "scenario_to_dict",
    "dump_scenario_toml",
    "simulate",
    "SimulationResult",
    "allocate",
    "NoPermissibleCombination",
    "permissible_combinations",
    "TABLE_I",
    "hybrid_mle",
    "HybridMLE",
    "EmitterEstimate",
    "fisher_information",
    "LOSSES",
    "MyopicPlanner",
    "MyopicPlan",
    "RecedingHorizonPlanner",
    "HorizonPlan",
    "SafetyLayer",
    "montecarlo",
    "MonteCarloSummary",
]

_legacy.install(sys.modules[__name__])
